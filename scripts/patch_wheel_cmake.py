"""Rewrite the build-machine include paths baked into the ROS 2 wheels' CMake exports.

The message wheels are built in a manylinux container whose Python lives in
/opt/python/cp311-cp311; their exported CMake targets name that include directory (and
numpy's), which does not exist here. Building another interface package against them
(relformer_interfaces) fails at configure time until the paths name this Python's.
Idempotent: a second run finds nothing to rewrite.
"""

import pathlib
import sys
import sysconfig

import numpy

BUILD_PREFIX = "/opt/python/cp311-cp311"


def main(venv: str) -> int:
    replacements = {
        f"{BUILD_PREFIX}/include/python3.11": sysconfig.get_paths()["include"],
        f"{BUILD_PREFIX}/lib/python3.11/site-packages/numpy/_core/include": numpy.get_include(),
    }
    changed = 0
    for path in pathlib.Path(venv, "share").glob("*/cmake/*.cmake"):
        text = path.read_text()
        if BUILD_PREFIX not in text:
            continue
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f"[setup] rewrote include paths in {changed} CMake export file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
