#!/usr/bin/env bash
# The test command: the whole pytest suite, ruff's lint and format check included
# (test/test_lint.py). Any failure fails the run; pytest's exit 5 (no tests collected) is a
# failure too.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
echo "[test] pytest (ruff included)"
.venv/bin/python -m pytest "$@"
