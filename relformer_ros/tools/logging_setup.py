"""Logging set-up for the command-line tools (library code only ever gets loggers)."""

from __future__ import annotations

import logging


def setup_logging(level: str = "INFO") -> None:
    """Log the package's records to stderr with time and level (for CLIs only)."""
    numeric = logging.getLevelName(level.upper())
    if not isinstance(numeric, int):
        raise SystemExit(f"unknown log level {level!r}")
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("relformer_ros")
    root.handlers[:] = [h for h in root.handlers if isinstance(h, logging.NullHandler)]
    root.addHandler(handler)
    root.setLevel(numeric)
