"""Atomic writes: a replaced file keeps its mode; the temp files a killed writer left are removed
(only this module's, next to the target, and only when their writer is gone: never one a write
under way holds locked, this process's or another's); a failed write leaves no file or fd."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys

import pytest

from relformer_ros.atomic import (
    atomic_open,
    atomic_write,
    atomic_write_text,
    check_writable,
    remove_stale_partial_directories,
    remove_stale_temp_files,
    remove_stale_temp_files_in,
    staged_directory,
)

# a child that starts an atomic write of the target and hangs in it until killed
_HANG = """
import sys, time
from relformer_ros.atomic import atomic_write
def write(f):
    f.write(b"partial")
    f.flush()
    print("writing", flush=True)
    time.sleep(60)
atomic_write(sys.argv[1], write)
"""


def _killed_writer(target) -> int:
    """Start a writer of ``target``, SIGKILL it mid-write; its pid."""
    child = subprocess.Popen([sys.executable, "-c", _HANG, str(target)], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"writing\n"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    return child.pid


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def test_a_replaced_file_keeps_its_mode_and_a_new_one_follows_the_umask(tmp_path, umask_027):
    """Results (TUM, JSON, PNG) are created as ``open()`` would; anchor files are private."""
    shared = tmp_path / "shared.txt"
    shared.write_text("old")
    shared.chmod(0o604)
    atomic_write_text(shared, "new")
    assert shared.read_text() == "new" and _mode(shared) == 0o604
    fresh = tmp_path / "fresh.txt"
    atomic_write_text(fresh, "x")
    assert _mode(fresh) == 0o640
    secret = tmp_path / "anchors.pt"
    atomic_write(secret, lambda f: f.write(b"x"), private=True)
    assert _mode(secret) == 0o600
    shared.chmod(0o644)
    atomic_write(shared, lambda f: f.write(b"y"), private=True)  # private only when new
    assert _mode(shared) == 0o644


def test_a_temp_file_is_never_created_through_a_link(tmp_path, monkeypatch):
    """A link planted at the temp name (another user guessing it) is refused, not followed."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    names = iter(["abcd1234", "efgh5678"])
    monkeypatch.setattr("relformer_ros.atomic._random_token", lambda: next(names))
    (tmp_path / f".out.txt.{os.getpid()}.abcd1234.tmp").symlink_to(victim)
    atomic_write_text(tmp_path / "out.txt", "new")
    assert victim.read_text() == "keep" and (tmp_path / "out.txt").read_text() == "new"


def test_a_killed_writer_leaves_a_temp_file_that_is_removed_after(tmp_path):
    target = tmp_path / "anchors.pt"
    target.write_text("previous")
    pid = _killed_writer(target)
    left = [p for p in tmp_path.iterdir() if p != target]
    assert len(left) == 1 and left[0].name.startswith(f".anchors.pt.{pid}.")
    assert target.read_text() == "previous"
    assert remove_stale_temp_files(target) == left
    assert sorted(tmp_path.iterdir()) == [target]


def test_only_the_targets_own_temp_names_of_dead_writers_are_removed(tmp_path):
    target = tmp_path / "anchors.pt"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        keep = [
            tmp_path / f".anchors.pt.{live.pid}.abcd1234.tmp",  # its writer still runs
            tmp_path / ".other.pt.1.abcd1234.tmp",  # another target's
            tmp_path / ".anchors.pt.abcd123.tmp",  # not tempfile's 8 characters
            tmp_path / "anchors.pt.1.abcd1234.tmp",  # not hidden
            tmp_path / ".anchors.pt.1.abcd1234.tmp.bak",
            tmp_path / ".anchorsXpt.1.abcd1234.tmp",  # the dot is literal
        ]
        for p in keep:
            p.write_text("x")
        folder = tmp_path / ".anchors.pt.1.folder00.tmp"
        folder.mkdir()
        link = tmp_path / ".anchors.pt.2.symlink0.tmp"
        link.symlink_to(keep[1])
        dead = _dead_pid()
        stale = [
            tmp_path / f".anchors.pt.{dead}.abcd_123.tmp",
            tmp_path / ".anchors.pt.zz99zz99.tmp",  # named before pids were
        ]
        for p in stale:
            p.write_text("x")
        assert sorted(remove_stale_temp_files(target)) == sorted(stale)
        assert all(p.exists() for p in keep) and folder.is_dir() and link.is_symlink()
    finally:
        live.kill()
        live.wait(timeout=10)


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=30)
    return child.pid


def test_check_writable_leaves_nothing_and_says_why(tmp_path):
    check_writable(tmp_path / "a.pt")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError):
        check_writable(tmp_path / "missing" / "a.pt")
    if os.geteuid() != 0:  # root writes into a read-only folder
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(PermissionError):
            check_writable(locked / "a.pt")


def test_a_folder_sweep_removes_dead_writers_temp_files_of_every_target(tmp_path):
    dead = _dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        stale = [tmp_path / f".a.pt.{dead}.abcd1234.tmp", tmp_path / f".b.pt.{dead}.x_y_z_00.tmp"]
        keep = [
            tmp_path / f".c.pt.{live.pid}.abcd1234.tmp",  # its writer still runs
            tmp_path / ".d.pt.abcd1234.tmp",  # no pid: only a sweep of its own target takes it
            tmp_path / "notes.tmp",
        ]
        for p in stale + keep:
            p.write_text("x")
        assert sorted(remove_stale_temp_files_in(tmp_path)) == sorted(stale)
        assert all(p.exists() for p in keep)
    finally:
        live.kill()
        live.wait(timeout=10)


def test_a_write_under_way_in_this_process_survives_a_sweep(tmp_path):
    """A managed node's configure sweeps its store while one of its own saves may be writing."""
    target = tmp_path / "anchors.pt"
    with atomic_open(target) as f:
        f.write(b"partial")
        (temp,) = [p for p in tmp_path.iterdir()]
        assert str(os.getpid()) in temp.name
        assert remove_stale_temp_files_in(tmp_path) == []
        assert remove_stale_temp_files(target) == []
        f.write(b" and the rest")
    assert target.read_bytes() == b"partial and the rest"
    assert sorted(tmp_path.iterdir()) == [target]


# a writer whose pid this process cannot see (another PID namespace sharing the folder): a child
# that locks a temp file named after a dead pid, as atomic_open does, and holds it
_LOCKED = """
import fcntl, sys, time
f = open(sys.argv[1], "wb")
fcntl.flock(f.fileno(), fcntl.LOCK_EX)
print("locked", flush=True)
time.sleep(60)
"""


def test_a_locked_temp_file_of_an_unknown_pid_is_kept(tmp_path):
    temp = tmp_path / f".anchors.pt.{_dead_pid()}.abcd1234.tmp"
    child = subprocess.Popen([sys.executable, "-c", _LOCKED, str(temp)], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"locked\n"
        assert remove_stale_temp_files_in(tmp_path) == []
        assert temp.exists()
    finally:
        child.kill()
        child.wait(timeout=10)
    assert remove_stale_temp_files_in(tmp_path) == [temp]  # its writer gone: stale


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_a_write_that_cannot_keep_the_mode_fails_without_leaking(tmp_path, monkeypatch):
    """Some mounts (CIFS, FAT) refuse fchmod: the write fails, leaving no temp file or fd."""
    target = tmp_path / "shared.txt"
    target.write_text("old")

    def refuse(fd, mode):
        raise PermissionError("fchmod not permitted on this mount")

    monkeypatch.setattr(os, "fchmod", refuse)
    before = _open_fds()
    for _ in range(3):
        with pytest.raises(PermissionError):
            atomic_write_text(target, "new")
    assert _open_fds() == before
    assert sorted(tmp_path.iterdir()) == [target] and target.read_text() == "old"


def test_without_flock_the_pid_rule_alone_decides(tmp_path, monkeypatch):
    """A file system without flock (ENOLCK, as some network mounts answer): writes go on
    unlocked and a dead writer's temp file is still removed, a live writer's kept."""
    import errno
    import fcntl

    def no_flock(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    target = tmp_path / "anchors.pt"
    atomic_write_text(target, "written without a lock")
    assert target.read_text() == "written without a lock"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        dead = tmp_path / f".anchors.pt.{_dead_pid()}.abcd1234.tmp"
        alive = tmp_path / f".anchors.pt.{live.pid}.abcd1234.tmp"
        for p in (dead, alive):
            p.write_text("partial")
        assert remove_stale_temp_files_in(tmp_path) == [dead]
        assert alive.exists()
    finally:
        live.kill()
        live.wait(timeout=10)


# a child that fills a staged folder and hangs in it until killed
_HANG_STAGED = """
import sys, time
from relformer_ros.atomic import staged_directory
with staged_directory(sys.argv[1]) as stage:
    stage.mkdir()
    (stage / "part.db3").write_bytes(b"x" * 1000)
    print("writing", flush=True)
    time.sleep(60)
"""


def _staged_writer(target) -> subprocess.Popen:
    child = subprocess.Popen(
        [sys.executable, "-c", _HANG_STAGED, str(target)], stdout=subprocess.PIPE
    )
    assert child.stdout.readline() == b"writing\n"
    return child


def _partials(folder) -> list:
    return sorted(p for p in folder.iterdir() if p.name.endswith(".partial"))


def test_a_killed_staged_write_is_swept_by_the_next_one_in_the_folder(tmp_path):
    """A bag write SIGKILLed mid-way leaves its hidden folder; the next write there removes it
    (of another name too), never one whose writer runs, and leaves no bag at the killed path."""
    live = _staged_writer(tmp_path / "running_bag")
    try:
        killed = _staged_writer(tmp_path / "first_bag")
        killed.send_signal(signal.SIGKILL)
        killed.wait(timeout=10)
        (left, running) = sorted(_partials(tmp_path), key=lambda p: "running" in p.name)
        assert left.name.startswith(f".first_bag.{killed.pid}.")
        with staged_directory(tmp_path / "second_bag") as stage:
            stage.mkdir()
            (stage / "data").write_text("complete")
            assert not left.exists() and running.exists()
        assert (tmp_path / "second_bag" / "data").read_text() == "complete"
        assert not (tmp_path / "first_bag").exists()
        assert _partials(tmp_path) == [running]
    finally:
        live.kill()
        live.wait(timeout=10)
    assert remove_stale_partial_directories(tmp_path) == [running]


def test_a_sweep_keeps_staged_folders_under_way_and_what_is_not_one(tmp_path):
    """This process's own write under way (locked), a locked folder of an unknown pid, a link
    or a file with the name, and look-alike names are all kept."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious").write_text("keep")
    dead = _dead_pid()
    keep = [
        tmp_path / f".bag.{dead}.0123456789ab.partial.bak",
        tmp_path / f".bag.{dead}.0123456789a.partial",  # 11 digits
        tmp_path / f"bag.{dead}.0123456789ab.partial",  # not hidden
    ]
    for p in keep:
        p.mkdir()
    link = tmp_path / f".link.{dead}.0123456789ab.partial"
    link.symlink_to(outside)
    plain = tmp_path / f".file.{dead}.0123456789ab.partial"
    plain.write_text("x")
    locked = tmp_path / f".other.{dead}.ba9876543210.partial"
    locked.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", _LOCKED_DIR, str(locked)], stdout=subprocess.PIPE
    )
    try:
        assert holder.stdout.readline() == b"locked\n"
        with staged_directory(tmp_path / "mine") as stage:
            stage.mkdir()
            assert remove_stale_partial_directories(tmp_path) == []
        assert locked.exists() and link.is_symlink() and plain.exists()
        assert all(p.is_dir() for p in keep) and (outside / "precious").exists()
    finally:
        holder.kill()
        holder.wait(timeout=10)
    assert remove_stale_partial_directories(tmp_path) == [locked]


_LOCKED_DIR = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDONLY | os.O_DIRECTORY)
fcntl.flock(fd, fcntl.LOCK_EX)
print("locked", flush=True)
time.sleep(60)
"""
