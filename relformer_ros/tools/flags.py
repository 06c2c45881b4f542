"""Command-line flags that several tools share, each named after the config field it sets, with
its earlier short spelling kept (``--num-sequences`` / ``--sequences``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any


def add_render_size(
    p: argparse.ArgumentParser,
    kind: Callable[[str], Any] = int,
    sequences: str = "sequences per scene",
    defaults: tuple[int | None, int | None] = (None, None),
) -> None:
    """``--num-sequences`` (``args.sequences``) and ``--frames-per-sequence`` (``args.frames``),
    the render config's ``num_sequences`` and ``frames_per_sequence``."""
    common = {"metavar": "N", "type": kind}
    p.add_argument("--num-sequences", "--sequences", dest="sequences", default=defaults[0],
                   help=sequences, **common)  # fmt: skip
    p.add_argument("--frames-per-sequence", "--frames", dest="frames", default=defaults[1],
                   help="frames per sequence", **common)  # fmt: skip


def add_max_queries(p: argparse.ArgumentParser, default: int | None, help: str) -> None:
    """``--max-queries-per-scene`` (``args.max_queries``), EvalConfig's
    ``max_queries_per_scene``."""
    p.add_argument("--max-queries-per-scene", "--max-queries", dest="max_queries", metavar="N",
                   type=int, default=default, help=help)  # fmt: skip
