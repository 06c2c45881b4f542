"""The anchor store: the one folder whose regular files service requests may save and load.

A path in a ``save_anchors`` / ``load_anchors`` request comes from anyone on the ROS graph, so
it is trusted only once it names a regular file (or, for a save, a new file) inside the store:
a relative name is taken inside it; an absolute path must lie inside it; the path is resolved
(symlinks and all) and must still lie inside it; ``..``, ``~`` (never expanded), NUL bytes,
missing folders on the way (never created) and devices, FIFOs, sockets or folders are refused.
The messages name the rule, never what lies outside the store (whether a file exists there, or
any of its content).
"""

from __future__ import annotations

import os
import pathlib
import stat

from relformer_ros.atomic import check_writable, uncreatable_reason
from relformer_ros.localizer.persistence import AnchorFileError, check_replaceable

STORE_NAME = ("relformer_ros", "anchors")


class AnchorPathError(AnchorFileError):
    """A requested anchor path is not a file the anchor store may touch; the message says why."""


def default_anchor_directory() -> pathlib.Path:
    """``$XDG_DATA_HOME/relformer_ros/anchors`` (``~/.local/share/...`` without it)."""
    base = os.environ.get("XDG_DATA_HOME", "")
    root = pathlib.Path(base) if os.path.isabs(base) else pathlib.Path.home() / ".local" / "share"
    return root.joinpath(*STORE_NAME)


def anchor_directory(setting: str) -> pathlib.Path:
    """The store of the ``anchor_directory`` setting (operator's: ``~`` expanded; empty: the
    per-user default), absolute and resolved."""
    folder = pathlib.Path(setting).expanduser() if setting else default_anchor_directory()
    return pathlib.Path(os.path.realpath(folder))


def ensure_directory(folder: pathlib.Path) -> None:
    """Create the store (private to this user) if missing; AnchorFileError if impossible."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        raise AnchorFileError(
            f"cannot create the anchor directory {folder}: {e.strerror or e}"
        ) from None


def resolve_in_store(folder: pathlib.Path, requested: str, must_exist: bool) -> pathlib.Path:
    """The real path of ``requested`` inside the store ``folder`` (see the module docstring).

    must_exist: a load (the file must be there); else a save (a new name is fine, an existing
    entry must be a regular file).
    Raises AnchorPathError naming the rule that refused it.
    """
    _check_text(requested)
    given = pathlib.PurePath(requested)
    if ".." in given.parts:
        raise AnchorPathError(f"path {requested!r}: '..' is not allowed")
    candidate = given if given.is_absolute() else folder / given
    real = pathlib.Path(os.path.realpath(candidate))
    if not real.is_relative_to(folder) or real == folder:
        raise AnchorPathError(
            f"path {requested!r} is outside the anchor directory {folder} (anchor_directory)"
        )
    _check_entry(real, requested, must_exist)
    return real


def _check_text(requested: str) -> None:
    if "\x00" in requested:
        raise AnchorPathError("path contains a NUL byte")
    if requested.startswith("~"):
        raise AnchorPathError(
            f"path {requested!r}: '~' is not expanded; give a name inside the anchor directory"
        )


def _check_entry(real: pathlib.Path, requested: str, must_exist: bool) -> None:
    try:
        mode = os.lstat(real).st_mode
    except FileNotFoundError:
        if must_exist:
            raise AnchorPathError(f"path {requested!r}: no such anchor file") from None
        if not real.parent.is_dir():
            raise AnchorPathError(
                f"path {requested!r}: its folder does not exist (folders are never created)"
            ) from None
        return
    except OSError as e:
        raise AnchorPathError(f"path {requested!r}: cannot be checked: {e.strerror}") from None
    if not stat.S_ISREG(mode):
        raise AnchorPathError(f"path {requested!r} is not a regular file")


def unwritable_reason(path: pathlib.Path) -> str:
    """Why saving anchors to the operator's ``path`` would fail now ('' if it would not).
    Nothing is created: a missing folder is fine when the nearest one that exists above it
    takes new entries (the save creates the rest)."""
    if not path.parent.is_dir():
        return uncreatable_reason(path.parent)
    try:
        check_writable(path)
        check_replaceable(path)
    except OSError as e:
        return e.strerror or str(e)
    except AnchorFileError as e:
        return str(e)
    return ""
