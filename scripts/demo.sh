#!/usr/bin/env bash
# The main job: set up if needed, then run the end-to-end demo (relformer_ros.tools.demo): the
# relformer_localizer node, fed over ROS from rosbag2 bags of an unseen synthetic room, scored.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
exec .venv/bin/python -m relformer_ros.tools.demo "$@"
