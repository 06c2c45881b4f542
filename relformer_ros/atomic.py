"""Atomic file writes: temp file in the same folder, flush + fsync, rename, fsync the folder.

A crash at any point leaves either the previous file or the complete new one, never a torn
file; a failed write removes its temp file and leaves the previous file untouched. A replaced
file keeps its permission bits; a new one gets what ``open()`` would give it (0666 less the
umask), or 0600 with ``private=True`` (anchor files).

The temp file of ``path`` is named ``.<name>.<pid>.<8 random characters>.tmp`` (before pid
naming: ``.<name>.<8 random characters>.tmp``); a process killed mid-write leaves it behind, and
``remove_stale_temp_files`` removes those whose writer is no longer running. The writer holds an
exclusive ``flock`` on its temp file until the rename, and the cleaners never remove a locked
one: a write of this process, or of a process whose pid this one cannot see (another PID
namespace sharing the folder), is never taken for a stale one. Where the file system has no
``flock``, or a temp file cannot be opened to try its lock, the pid rule alone decides.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import re
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator
from typing import IO, Any

# 8 characters of _ALPHABET (tempfile's alphabet too: files of versions that used mkstemp)
_RANDOM = "[a-z0-9_]{8}"


def _temp_pattern(name: str) -> re.Pattern[str]:
    """Temp files of a target named ``name``: group 1 is the writer's pid (None before pids)."""
    return re.compile(rf"\.{re.escape(name)}\.(?:([0-9]+)\.)?{_RANDOM}\.tmp")


_ALPHABET = "abcdefghijklmnopqrstuvwxyz0123456789_"
_NAME_TRIES = 100


def _random_token() -> str:
    return "".join(secrets.choice(_ALPHABET) for _ in range(8))


def _make_temp(path: pathlib.Path, private: bool = False) -> tuple[int, str]:
    """Create the temp file of ``path`` (exclusively, never through a link): its fd and name.
    Its mode is 0600 if ``private``, else 0666 less the umask (the kernel applies it)."""
    flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    mode = 0o600 if private else 0o666
    for _ in range(_NAME_TRIES):
        tmp = str(path.parent / f".{path.name}.{os.getpid()}.{_random_token()}.tmp")
        try:
            return os.open(tmp, flags, mode), tmp
        except FileExistsError:  # taken (by a file or a link, never followed): another name
            continue
    raise FileExistsError(f"no free temp file name for {path} in {_NAME_TRIES} tries")


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "wb", private: bool = False
) -> Iterator[IO[Any]]:
    """Open a temp file for writing that replaces ``path`` when the block exits cleanly; a new
    ``path`` is created 0600 if ``private`` (else as ``open()`` would)."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open writes only ('wb' or 'w'), got {mode!r}")
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _locked_temp(path, private)
    try:
        f = os.fdopen(fd, mode)
    except BaseException:
        os.close(fd)
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    with f:  # open, and so locked, until after the rename
        try:
            _keep_mode(f.fileno(), path)
            yield f
            f.flush()
            os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            pathlib.Path(tmp).unlink(missing_ok=True)
            raise
    fsync_dir(path.parent)


def _locked_temp(path: pathlib.Path, private: bool) -> tuple[int, str]:
    """A new temp file for ``path`` holding the writer's lock (unlocked where the file system
    has no ``flock``: the pid rule remains)."""
    return _locked_new(lambda: _make_temp(path, private), f"a temp file for {path}")


def _locked_new(make: Callable[[], tuple[Any, Any]], what: str, tries: int = 3) -> tuple[Any, Any]:
    """``make()``'s new (fd or None, name), its lock taken on the fd. A cleaner may take it in
    the instant between its creation and the lock: then a new one is made (``tries`` at most).
    Where there is no fd or no ``flock`` it is returned unlocked."""
    for _ in range(tries):
        fd, name = make()
        if fd is None:
            return fd, name
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # a cleaner holds it, about to remove it
            os.close(fd)
            continue
        except OSError:
            return fd, name
        if os.fstat(fd).st_nlink > 0:  # still ours, not removed before the lock
            return fd, name
        os.close(fd)
    raise OSError(f"could not create {what}: removed as soon as made {tries} times")


def _keep_mode(fd: int, path: pathlib.Path) -> None:
    """Give the temp file ``fd`` the permission bits of the file it will replace, if any."""
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        return
    os.fchmod(fd, mode)


def atomic_write(
    path: str | os.PathLike, write: Callable[[IO[bytes]], None], private: bool = False
) -> None:
    """Call ``write(f)`` on a binary temp file, then atomically move it to ``path`` (a new
    file 0600 if ``private``)."""
    with atomic_open(path, "wb", private) as f:
        write(f)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Atomically replace ``path`` with ``text`` (UTF-8)."""
    atomic_write(path, lambda f: f.write(text.encode()))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` atomically."""
    import torch

    atomic_write(path, lambda f: torch.save(obj, f))


def check_writable(path: str | os.PathLike) -> None:
    """Raise OSError unless an atomic write of ``path`` could start now (its folder exists and
    takes a new file): a temp file is created there and removed at once."""
    path = pathlib.Path(path)
    fd, tmp = _make_temp(path)
    os.close(fd)
    os.unlink(tmp)


def uncreatable_reason(folder: str | os.PathLike) -> str:
    """Why ``folder`` (or the missing folders down to it) cannot be written or created now (''
    when it can): the nearest path that exists at or above it must be a folder that takes new
    entries. Nothing is created."""
    folder = pathlib.Path(folder)
    for above in (folder, *folder.parents):
        if not os.path.lexists(above):
            continue
        if not above.is_dir():
            return f"{above} is not a folder"
        if not os.access(above, os.W_OK | os.X_OK):
            return f"the folder {above} cannot be written (permission denied)"
        return ""
    return f"no folder above {folder} exists"


def output_problem(path: str | os.PathLike, *, folder: bool) -> str:
    """Why a run could not write its output ``path``, a folder (``folder``) or a file, when it
    ends ('' when it could): checked before the work, so that hours of it are not lost to a
    typo. Nothing is created."""
    path = pathlib.Path(path)
    if os.path.lexists(path) and path.is_dir() != folder:
        wanted, found = ("folder", "file") if folder else ("file", "folder")
        return f"{path} is a {found}, not a {wanted}"
    return uncreatable_reason(path if folder else path.parent)


def _pid_running(pid: int) -> bool:
    if pid == os.getpid():
        return False  # callers clean up only when none of their own writes is under way
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temp_files(path: str | os.PathLike) -> list[pathlib.Path]:
    """Remove the temp files of ``path`` that a killed writer left beside it; the removed paths.

    Only regular files whose name is this module's temp name for ``path`` are touched, and of
    those only ones whose writer (the pid in the name) is not running or is this process, and
    that no write holds locked (a write under way); unreadable folders are skipped.
    """
    path = pathlib.Path(path)
    return _remove_stale(path.parent, _temp_pattern(path.name))


_ANY_TARGET = re.compile(rf"\..+\.([0-9]+)\.{_RANDOM}\.tmp")


def remove_stale_temp_files_in(folder: str | os.PathLike) -> list[pathlib.Path]:
    """``remove_stale_temp_files`` for every target in ``folder`` at once: the pid-named temp
    files (of any target name) whose writer is not running or is this process."""
    return _remove_stale(pathlib.Path(folder), _ANY_TARGET)


def _remove_stale(
    folder: pathlib.Path,
    pattern: re.Pattern[str],
    remove: Callable[[os.DirEntry[str]], bool] | None = None,
) -> list[pathlib.Path]:
    """The entries of ``folder`` named by ``pattern`` (group 1: the writer's pid, if any) whose
    writer is gone, removed by ``remove`` (default: ``_remove_unlocked``); the removed paths."""
    remove = _remove_unlocked if remove is None else remove
    removed: list[pathlib.Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        found = pattern.fullmatch(entry.name)
        if found is None or (found.group(1) and _pid_running(int(found.group(1)))):
            continue
        if remove(entry):
            removed.append(pathlib.Path(entry.path))
    return removed


def _remove_unlocked(entry: os.DirEntry[str]) -> bool:
    """Remove the regular file ``entry`` unless a write holds its lock; whether it was removed.
    Where the lock cannot be tried (no ``flock`` on the file system, a file this process may
    not open), the caller's pid rule alone decides."""
    try:
        if not entry.is_file(follow_symlinks=False):
            return False
    except OSError:
        return False
    fd = _open_to_lock(entry.path)
    try:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.unlink(entry.path)  # under the lock, if any: no writer can take it meanwhile
    except BlockingIOError:  # a write under way holds it
        return False
    except OSError:  # no flock here: the pid rule stands (or the file is gone already)
        return _unlink(entry.path)
    finally:
        if fd is not None:
            os.close(fd)
    return True


def _open_to_lock(path: str) -> int | None:
    """A descriptor of ``path`` to try its lock on (NFS's emulated flock wants one open for
    writing), or None when it cannot be opened."""
    flags = os.O_NOFOLLOW | os.O_NONBLOCK
    for mode in (os.O_RDWR, os.O_WRONLY, os.O_RDONLY):
        try:
            return os.open(path, mode | flags)
        except OSError:
            continue
    return None


def _unlink(path: str) -> bool:
    try:
        os.unlink(path)
    except OSError:
        return False
    return True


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

    The sibling is ``.<name>.<pid>.<12 hex digits>.partial``, locked (``flock``) while the block
    runs. A process killed inside the block leaves it behind: the next staged write in the same
    folder removes those (``remove_stale_partial_directories``).

    Raises:
        FileExistsError: ``path`` exists already (nothing is replaced).
    """
    path = pathlib.Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already")
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partial_directories(path.parent)
    holder, lock = _locked_holder(path)
    try:
        stage = holder / path.name
        yield stage
        for f in stage.rglob("*"):
            if f.is_file():
                with open(f, "rb") as handle:
                    os.fsync(handle.fileno())
        fsync_dir(stage)
        os.rename(stage, path)
    finally:
        shutil.rmtree(holder, ignore_errors=True)
        if lock is not None:
            os.close(lock)
    fsync_dir(path.parent)


# pid-named staging folders; before pids: .<name>.<12 hex digits>.partial
_PARTIAL = re.compile(r"\..+?\.(?:([0-9]+)\.)?[0-9a-f]{12}\.partial")


def remove_stale_partial_directories(folder: str | os.PathLike) -> list[pathlib.Path]:
    """Remove the staging folders of ``staged_directory`` in ``folder`` whose writer was killed;
    the removed paths. Only real folders (not links) with its name are touched, and of those
    only ones whose writer (the pid in the name) is not running or is this process, and that no
    write holds locked; an unreadable ``folder`` is skipped."""
    return _remove_stale(pathlib.Path(folder), _PARTIAL, _remove_unlocked_dir)


def _remove_unlocked_dir(entry: os.DirEntry[str]) -> bool:
    """Remove the folder ``entry`` and what it holds unless a write holds its lock."""
    try:
        if not entry.is_dir(follow_symlinks=False):
            return False
    except OSError:
        return False
    fd = _open_to_lock_dir(entry.path)
    try:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:  # a write under way holds it
        os.close(fd)
        return False
    except OSError:  # no flock here: the pid rule stands
        pass
    try:
        shutil.rmtree(entry.path)
    except OSError:
        return False
    finally:
        if fd is not None:
            os.close(fd)
    return True


def _open_to_lock_dir(path: str) -> int | None:
    try:
        return os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None


def _locked_holder(path: pathlib.Path) -> tuple[pathlib.Path, int | None]:
    """A new staging folder for ``path`` and the fd holding its lock (None where it cannot be
    opened to lock)."""

    def make() -> tuple[int | None, pathlib.Path]:
        holder = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.partial"
        holder.mkdir()
        return _open_to_lock_dir(str(holder)), holder

    fd, holder = _locked_new(make, f"a staging folder for {path}")
    return holder, fd
