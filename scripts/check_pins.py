"""Check the venv against requirements.txt and constraints.txt: exit 1 listing every mismatch.

Usage: ``python scripts/check_pins.py [FILE ...]`` (default: both files of the repository).

Run by scripts/setup.sh after installing, so a pin pip could not honour (or an old package left
in place by a failed install) stops setup instead of passing silently.
"""

from __future__ import annotations

import importlib.metadata as md
import re
import sys
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(path: Path) -> list[Requirement]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            out.append(Requirement(line))
    return out


def main(argv: list[str] | None = None) -> int:
    files = [Path(f) for f in (sys.argv[1:] if argv is None else argv)] or [
        ROOT / "requirements.txt",
        ROOT / "constraints.txt",
    ]
    installed = {canonical(d.metadata["Name"]): d.version for d in md.distributions()}
    problems = []
    for file in files:
        for req in pins(file):
            have = installed.get(canonical(req.name))
            if have is None:
                problems.append(f"{file.name}: {req.name} is not installed")
            elif not req.specifier.contains(Version(have), prereleases=True):
                problems.append(f"{file.name}: {req.name} {have} installed, {req.specifier} pinned")
    for p in problems:
        print(f"[setup] error: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
