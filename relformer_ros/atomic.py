"""Atomic file writes: temp file in the same folder, flush + fsync, rename, fsync the folder.

A crash at any point leaves either the previous file or the complete new one, never a torn
file; a failed write removes its temp file and leaves the previous file untouched.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Callable, Iterator
from typing import IO, Any


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temp file for writing that replaces ``path`` when the block exits cleanly."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open writes only ('wb' or 'w'), got {mode!r}")
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> None:
    """Call ``write(f)`` on a binary temp file, then atomically move it to ``path``."""
    with atomic_open(path, "wb") as f:
        write(f)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Atomically replace ``path`` with ``text`` (UTF-8)."""
    atomic_write(path, lambda f: f.write(text.encode()))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` atomically."""
    import torch

    atomic_write(path, lambda f: torch.save(obj, f))


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a directory so a rename in it is durable (no-op where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def staged_directory(path: str | os.PathLike) -> Iterator[pathlib.Path]:
    """A folder to fill, named like ``path`` inside a hidden sibling folder (not created yet:
    writers such as rosbags refuse an existing one and name their files after it), renamed to
    ``path`` when the block exits cleanly; on an error it is removed, so ``path`` never holds a
    partial result.

    Raises:
        FileExistsError: ``path`` exists already (nothing is replaced).
    """
    import shutil
    import uuid

    path = pathlib.Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already")
    path.parent.mkdir(parents=True, exist_ok=True)
    holder = path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.partial"
    holder.mkdir()
    stage = holder / path.name
    try:
        yield stage
        for f in stage.rglob("*"):
            if f.is_file():
                with open(f, "rb") as handle:
                    os.fsync(handle.fileno())
        fsync_dir(stage)
        os.rename(stage, path)
    finally:
        shutil.rmtree(holder, ignore_errors=True)
    fsync_dir(path.parent)
