#!/usr/bin/env bash
# The test command: lint + format check, then the whole pytest suite. Any failure fails
# the run; pytest's exit 5 (no tests collected) is a failure too.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
echo "[test] ruff check"
.venv/bin/ruff check .
echo "[test] ruff format --check"
.venv/bin/ruff format --check .
echo "[test] pytest"
.venv/bin/python -m pytest "$@"
