"""Which parameter names a ROS command line gives this node only through shared sections.

A bringup's shared params file often has a ``/**:`` section for every node (``use_sim_time``,
``global_frame``) beside the sections of its nodes: a name there that this node does not have
is meant for another node, not a typo. A section that names this node (``relformer_localizer:``,
``/robot1/loc:``, ``/**/relformer_localizer:``, nested ``robot1: {loc: ...}``), the only
section of its file (launch_ros writes a ``Node``'s dict parameters as a file of one ``/**``
section), and ``-p`` (for every node or ``-p loc:name:=v``) are this node's, and an unknown name
there stays an error. rcl has already applied the sections; this only tells the two kinds apart,
matching keys as rcl does (``*`` one namespace token or name, ``**`` any number of them).
"""

from __future__ import annotations

import itertools
import pathlib
import re
from collections.abc import Iterator, Sequence
from typing import Any

import yaml

PARAMS_KEY = "ros__parameters"
MAX_DEPTH = 16
"""Namespace levels followed in a params file (rcl's own parser stops far below this)."""


def _ros_args(argv: Sequence[str]) -> list[str]:
    """Every argument inside ``--ros-args ... [--]`` blocks of ``argv``, in order (a second
    ``--ros-args`` before a ``--`` goes on with the same block, as rcl reads it)."""
    out, inside = [], False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside:
            out.append(arg)
    return out


def _flag_values(argv: Sequence[str], flags: tuple[str, ...]) -> list[str]:
    args = _ros_args(argv)
    return [value for flag, value in itertools.pairwise(args) if flag in flags]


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


def key_matches(key: str, node_fqn: str) -> bool:
    """Whether a section key (``/ns/name``, ``name``, with ``*`` and ``**``) names the node of
    fully qualified name ``node_fqn``, as rcl matches them."""
    pattern = ""
    for token in (t for t in key.split("/") if t):
        if token == "**":
            pattern += "(?:/[^/]+)*"
        else:
            pattern += "/" + re.escape(token).replace(r"\*", "[^/]*")
    return re.fullmatch(pattern or "/", node_fqn) is not None


def _file_names(path: str, node_fqn: str) -> tuple[set[str], set[str]]:
    """(shared, own) names of one params file for the node; nothing if it cannot be read."""
    try:
        tree = yaml.safe_load(pathlib.Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return set(), set()  # rcl has read it already, or refused it
    sections = list(_sections(tree))
    shared, own = set(), set()
    for key, params in sections:
        if not key_matches(key, node_fqn):
            continue
        names = set(_flat_names(params))
        is_shared = "*" in key.rsplit("/", 1)[-1] and len(sections) > 1
        (shared if is_shared else own).update(names)
    return shared, own


def wildcard_only_names(argv: Sequence[str], node_fqn: str) -> set[str]:
    """Names that the params files of ``argv`` give this node only in shared sections (a key
    whose node name is a wildcard, in a file with other sections), never in one naming it nor
    with ``-p``."""
    shared, own = set(), set()
    for path in _flag_values(argv, ("--params-file",)):
        file_shared, file_own = _file_names(path, node_fqn)
        shared |= file_shared
        own |= file_own
    node_name = node_fqn.rsplit("/", 1)[-1]
    for spec in _flag_values(argv, ("-p", "--param")):
        node, _, name = spec.partition(":=")[0].rpartition(":")
        if node in ("", node_name, node_fqn, node_fqn.lstrip("/")):
            own.add(name)
    return shared - own
