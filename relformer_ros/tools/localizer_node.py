"""``relformer_localizer``: the relocalization node (``--ros-args -p name:=value ...``).

The node and its rclpy set-up live in ``relformer_ros.ros.node`` (the only rclpy code); this is
the console-script entry point. Parameters, topics and services: the README and
``config/relocalizer.yaml``.
"""

from __future__ import annotations

import sys

from relformer_ros.ros.node import run


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; ``argv`` defaults to ``sys.argv``."""
    return run(sys.argv if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
