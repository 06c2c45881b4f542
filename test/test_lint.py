"""ruff (lint and format check) over the whole repository, as part of the test suite.

So ``pytest`` alone, ``make test`` and ``colcon test`` all refuse code that is not ruff clean.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUFF = Path(sys.prefix) / "bin" / "ruff"


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=["lint", "format"])
def test_ruff_is_clean(command):
    assert RUFF.is_file(), f"{RUFF} missing: requirements.txt pins ruff, make setup installs it"
    proc = subprocess.run(
        [str(RUFF), *command, "."], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"ruff {' '.join(command)}:\n{proc.stdout}{proc.stderr}"
