"""Where the package's data files live: the source checkout, or the installed share directory.

``config/`` (node parameters, model presets, training and render configs) sits at the root of a
source checkout (``make setup`` installs it editable) and is installed to
``<prefix>/share/relformer_ros/config`` by ``pip install .`` or ``colcon build``. Code finds it
here, never through ``__file__`` arithmetic of its own.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "relformer_ros"

_CHECKOUT = Path(__file__).resolve().parents[1]


def source_checkout() -> Path | None:
    """The repository root when the package runs from a source checkout, else None."""
    if (_CHECKOUT / "package.xml").is_file() and (_CHECKOUT / "config").is_dir():
        return _CHECKOUT
    return None


def _share_candidates() -> list[Path]:
    # This module's own install prefix first: a colcon or pip install puts the package at
    # <prefix>/lib/python3.X/site-packages/relformer_ros and its data at <prefix>/share, so a
    # stale share folder of another prefix (AMENT_PREFIX_PATH, the interpreter's) never wins.
    prefixes = []
    here = Path(__file__).resolve().parents
    if len(here) > 4:
        prefixes.append(here[4])
    prefixes += [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    return [prefix / "share" / PACKAGE for prefix in dict.fromkeys(prefixes)]


def share_dir() -> Path:
    """The folder holding ``package.xml`` and ``config/``: the checkout or the install's share."""
    checkout = source_checkout()
    if checkout is not None:
        return checkout
    candidates = _share_candidates()
    for share in candidates:
        if (share / "package.xml").is_file():
            return share
    looked = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(f"{PACKAGE}'s share directory (package.xml, config/) not in: {looked}")


def config_path(*parts: str) -> Path:
    """A file under ``config/``, e.g. ``config_path("render", "benchmark.yaml")``."""
    path = share_dir().joinpath("config", *parts)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file")
    return path


def default_cache_dir(name: str) -> Path:
    """Where a tool caches its outputs: ``data_cache/<name>`` of a checkout, else the user cache."""
    checkout = source_checkout()
    if checkout is not None:
        return checkout / "data_cache" / name
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / PACKAGE / name
