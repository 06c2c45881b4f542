"""Check the venv against requirements.txt and constraints.txt: exit 1 listing every mismatch.

Usage: ``python scripts/check_pins.py [FILE ...]`` (default: both files of the repository).

Run by scripts/setup.sh after installing, so a pin pip could not honour (or an old package left
in place by a failed install) stops setup instead of passing silently.
"""

from __future__ import annotations

import importlib.metadata as md
import sys
from pathlib import Path

from lock_requirements import canonical, read_requirements
from packaging.version import InvalidVersion, Version

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    files = [Path(f) for f in (sys.argv[1:] if argv is None else argv)] or [
        ROOT / "requirements.txt",
        ROOT / "constraints.txt",
    ]
    installed: dict[str, str] = {}
    problems = []
    for dist in md.distributions():
        name = dist.metadata["Name"] if dist.metadata is not None else None
        if not name:  # a half-written install: a dist-info folder without METADATA
            problems.append(f"a package without metadata at {getattr(dist, '_path', '?')}")
            continue
        key = canonical(name)
        if key in installed and installed[key] != dist.version:
            problems.append(f"{name} is installed twice ({installed[key]} and {dist.version})")
        installed[key] = dist.version
    for file in files:
        if not file.is_file():
            problems.append(f"{file}: no such requirements file")
            continue
        for req in read_requirements(file):
            have = installed.get(canonical(req.name))
            if have is None:
                problems.append(f"{file.name}: {req.name} is not installed")
                continue
            try:
                ok = req.specifier.contains(Version(have), prereleases=True)
            except InvalidVersion:
                ok = False
            if not ok:
                problems.append(f"{file.name}: {req.name} {have} installed, {req.specifier} pinned")
    for p in problems:
        print(f"[setup] error: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
