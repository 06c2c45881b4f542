"""Which parameter names a ROS command line gives this node only through wildcard sections.

A bringup's shared params file often has a ``/**:`` section for every node (``use_sim_time``,
``global_frame``): a name there that this node does not have is meant for another node, not
a typo. A name under a key that names this node (``relformer_localizer:``, ``/robot1/loc:``,
nested ``robot1: {loc: ...}``) or given with ``-p`` is this node's and stays an error when
unknown. rcl has already matched the sections to the node; this only tells the two kinds apart.
"""

from __future__ import annotations

import itertools
import pathlib
from collections.abc import Iterator, Sequence
from typing import Any

import yaml

PARAMS_KEY = "ros__parameters"
MAX_DEPTH = 16
"""Namespace levels followed in a params file (rcl's own parser stops far below this)."""


def _ros_args(argv: Sequence[str]) -> Iterator[list[str]]:
    """The ``--ros-args ... [--]`` blocks of ``argv``."""
    block: list[str] | None = None
    for arg in argv:
        if arg == "--ros-args":
            block = []
        elif arg == "--" and block is not None:
            yield block
            block = None
        elif block is not None:
            block.append(arg)
    if block is not None:
        yield block


def _flag_values(argv: Sequence[str], flags: tuple[str, ...]) -> list[str]:
    values = []
    for block in _ros_args(argv):
        values += [value for flag, value in itertools.pairwise(block) if flag in flags]
    return values


def _sections(tree: Any, prefix: str = "", depth: int = 0) -> Iterator[tuple[str, dict]]:
    """(node key, its ros__parameters) of a params file, nested namespaces joined by ``/``."""
    if not isinstance(tree, dict) or depth > MAX_DEPTH:
        return
    for key, value in tree.items():
        if key == PARAMS_KEY:
            if isinstance(value, dict):
                yield prefix, value
        elif isinstance(value, dict):
            yield from _sections(value, f"{prefix}/{str(key).strip('/')}", depth + 1)


def _flat_names(params: dict, prefix: str = "", depth: int = 0) -> Iterator[str]:
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and depth < MAX_DEPTH:
            yield from _flat_names(value, name + ".", depth + 1)
        else:
            yield name


def wildcard_only_names(argv: Sequence[str], node_fqn: str) -> set[str]:
    """Names the params files of ``argv`` give in wildcard sections (a key with ``*``) and not
    in a section naming ``node_fqn`` nor as ``-p``; a file that cannot be read counts for
    nothing (rcl has read it already, or refused it)."""
    wildcard, explicit = set(), set()
    for path in _flag_values(argv, ("--params-file",)):
        try:
            tree = yaml.safe_load(pathlib.Path(path).read_text())
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            continue
        for key, params in _sections(tree):
            names = set(_flat_names(params))
            if "*" in key:
                wildcard |= names
            elif key == node_fqn:
                explicit |= names
    for spec in _flag_values(argv, ("-p", "--param")):
        name = spec.partition(":=")[0]
        explicit.add(name.rsplit(":", 1)[-1])  # node:name:=value
    return wildcard - explicit
