"""The anchor store's path rules (what a service request may name) and what saving and reading
an anchor file may touch: only anchor files are replaced, modes are kept, stale temp files go,
and no message quotes a file's content."""

from __future__ import annotations

import os
import pickle
import stat
import zipfile

import numpy as np
import pytest
import torch

from relformer_ros.localizer.anchor_store import (
    AnchorPathError,
    anchor_directory,
    default_anchor_directory,
    resolve_in_store,
    unwritable_reason,
)
from relformer_ros.localizer.anchors import AnchorBuffer
from relformer_ros.localizer.persistence import (
    FORMAT,
    AnchorFileError,
    is_anchor_file,
    read_anchor_file,
    save_anchors,
)
from relformer_ros.weights import default_model_path


@pytest.fixture
def store(tmp_path):
    """(the store, a folder beside it with a file in it)."""
    folder = tmp_path / "store"
    (folder / "sub").mkdir(parents=True)
    (folder / "a.pt").write_bytes(b"x")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.pt").write_bytes(b"SECRET")
    return anchor_directory(str(folder)), outside


def test_names_inside_the_store_resolve_to_its_files(store):
    folder, _ = store
    assert resolve_in_store(folder, "a.pt", must_exist=True) == folder / "a.pt"
    assert resolve_in_store(folder, str(folder / "a.pt"), must_exist=True) == folder / "a.pt"
    assert resolve_in_store(folder, "sub/new.pt", must_exist=False) == folder / "sub" / "new.pt"
    (folder / "link.pt").symlink_to(folder / "a.pt")  # a symlink that stays inside
    assert resolve_in_store(folder, "link.pt", must_exist=True) == folder / "a.pt"


ESCAPES = [
    pytest.param(lambda f, o: "../outside/secret.pt", "'..' is not allowed", id="dotdot"),
    pytest.param(lambda f, o: "sub/../../x.pt", "'..' is not allowed", id="dotdot inside"),
    pytest.param(lambda f, o: str(o / "secret.pt"), "outside the anchor directory", id="abs"),
    pytest.param(lambda f, o: "/dev/null", "outside the anchor directory", id="device"),
    pytest.param(lambda f, o: "a.pt\x00.txt", "NUL byte", id="NUL"),
    pytest.param(lambda f, o: "~/a.pt", "'~' is not expanded", id="tilde"),
    pytest.param(lambda f, o: str(f), "outside the anchor directory", id="the store itself"),
]


@pytest.mark.parametrize("must_exist", [True, False], ids=["load", "save"])
@pytest.mark.parametrize(("path", "expected"), ESCAPES)
def test_escapes_are_refused(store, path, expected, must_exist):
    folder, outside = store
    with pytest.raises(AnchorPathError, match=expected):
        resolve_in_store(folder, path(folder, outside), must_exist)


@pytest.mark.parametrize("must_exist", [True, False], ids=["load", "save"])
def test_symlinks_out_of_the_store_are_refused(store, must_exist):
    folder, outside = store
    (folder / "escape.pt").symlink_to(outside / "secret.pt")
    (folder / "door").symlink_to(outside)
    for name in ("escape.pt", "door/secret.pt", "door/new.pt"):
        with pytest.raises(AnchorPathError, match="outside the anchor directory"):
            resolve_in_store(folder, name, must_exist)


def test_special_files_folders_and_missing_folders_are_refused(store):
    folder, _ = store
    os.mkfifo(folder / "fifo.pt")
    for name in ("fifo.pt", "sub"):
        for must_exist in (True, False):
            with pytest.raises(AnchorPathError, match="is not a regular file"):
                resolve_in_store(folder, name, must_exist)
    with pytest.raises(AnchorPathError, match="folders are never created"):
        resolve_in_store(folder, "new/a.pt", must_exist=False)
    with pytest.raises(AnchorPathError, match="no such anchor file"):
        resolve_in_store(folder, "missing.pt", must_exist=True)


def test_refusals_outside_do_not_tell_whether_a_file_exists(store):
    folder, outside = store
    seen = []
    for name in ("secret.pt", "nothing.pt"):
        with pytest.raises(AnchorPathError) as refused:
            resolve_in_store(folder, str(outside / name), must_exist=True)
        seen.append(str(refused.value).replace(name, "NAME"))
    assert seen[0] == seen[1]


def test_the_default_store_is_per_user(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert default_anchor_directory() == tmp_path / "data" / "relformer_ros" / "anchors"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")  # the XDG spec: absolute only
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    expected = tmp_path / "home" / ".local" / "share" / "relformer_ros" / "anchors"
    assert default_anchor_directory() == expected
    assert anchor_directory("") == expected


def _buffer() -> AnchorBuffer:
    return AnchorBuffer("map")


def test_save_never_replaces_a_file_that_is_not_an_anchor_file(tmp_path):
    foreign = tmp_path / "notes.txt"
    foreign.write_bytes(b"SECRET notes")
    foreign.chmod(0o640)
    with pytest.raises(AnchorFileError, match=r"is not a relformer_ros\.anchors file; refusing"):
        save_anchors(foreign, _buffer(), "fp")
    assert foreign.read_bytes() == b"SECRET notes"
    assert stat.S_IMODE(foreign.stat().st_mode) == 0o640
    assert "refusing" in unwritable_reason(foreign)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_a_file_put_over_a_saved_one_is_checked_again(tmp_path):
    """A save over the file this process saved skips reading its header only while it is
    the same file, unchanged: one moved over it, or rewritten in place, is refused."""
    path = save_anchors(tmp_path / "a.pt", _buffer(), "fp")
    save_anchors(path, _buffer(), "fp")  # its own file: replaced
    other = tmp_path / "other.bin"
    other.write_bytes(b"SECRET " * 100)
    os.replace(other, path)
    with pytest.raises(AnchorFileError, match="refusing"):
        save_anchors(path, _buffer(), "fp")
    assert path.read_bytes() == b"SECRET " * 100
    path.unlink()
    path = save_anchors(path, _buffer(), "fp")
    size = path.stat().st_size
    with open(path, "r+b") as f:  # the same inode and size, other bytes
        f.write(b"X" * size)
    os.utime(path, ns=(0, path.stat().st_mtime_ns + 1))  # a later edit, whatever the clock
    with pytest.raises(AnchorFileError, match="refusing"):
        save_anchors(path, _buffer(), "fp")
    assert path.read_bytes() == b"X" * size


def test_saving_over_an_anchor_file_keeps_its_mode_and_removes_stale_temps(tmp_path):
    old_umask = os.umask(0o022)
    try:
        path = save_anchors(tmp_path / "a.pt", _buffer(), "fp")
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600  # a new anchor file is private
    path.chmod(0o644)
    stale = tmp_path / ".a.pt.zz99zz99.tmp"  # a killed save's, named before pids were
    stale.write_bytes(b"partial")
    assert unwritable_reason(path) == ""
    save_anchors(path, _buffer(), "fp")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert sorted(tmp_path.iterdir()) == [path]
    assert read_anchor_file(path)["anchors"] == []


def _torch_file(path, payload):
    torch.save(payload, path)
    return path


def test_only_anchor_files_are_recognised_without_loading_their_tensors(tmp_path):
    good = save_anchors(tmp_path / "a.pt", _buffer(), "fp")
    assert is_anchor_file(good)
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    foreign = [
        _torch_file(tmp_path / "other.pt", {"format": "other", "anchors": [torch.zeros(3)]}),
        _torch_file(tmp_path / "list.pt", [FORMAT]),
        _torch_file(tmp_path / "tensor.pt", torch.zeros(2)),
        tmp_path / "cut.pt",
        default_model_path(),
    ]
    assert [is_anchor_file(p) for p in foreign] == [False] * len(foreign)


def test_recognising_a_file_runs_nothing_it_names(tmp_path):
    """A pickle that would call os.system when loaded: the check builds inert stand-ins."""
    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "evil.pt"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps({"format": FORMAT, "x": Exploit()}))
    assert is_anchor_file(path)  # tagged as one: the checksum check of a load refuses it later
    assert not marker.exists()
    with pytest.raises(AnchorFileError):
        read_anchor_file(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    "content",
    [b"SECRET-CONTENT", b"PK\x03\x04SECRET", b"\x80\x02SECRET", np.arange(9, dtype=np.uint8)],
    ids=["text", "zip magic", "pickle magic", "bytes"],
)
def test_read_errors_quote_no_content(tmp_path, content):
    path = tmp_path / "x.pt"
    path.write_bytes(bytes(content))
    with pytest.raises(AnchorFileError) as refused:
        read_anchor_file(path)
    message = str(refused.value)
    assert message == f"{path}: unreadable (truncated or not an anchor file)"


def test_read_refuses_special_files_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.pt"
    os.mkfifo(fifo)
    with pytest.raises(AnchorFileError, match="not a regular file"):
        read_anchor_file(fifo)
    with pytest.raises(AnchorFileError, match="not a regular file"):
        read_anchor_file("/dev/null")


def test_the_writability_check_creates_nothing(tmp_path):
    """A save_on_shutdown check at start-up must not leave folders behind (they would not be
    the store's private ones): a missing folder is fine below one that takes new entries."""
    path = tmp_path / "not" / "yet" / "anchors.pt"
    assert unwritable_reason(path) == ""
    assert list(tmp_path.iterdir()) == []
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where a folder should be")
    assert unwritable_reason(blocker / "sub" / "a.pt") == f"{blocker} is not a folder"
    assert unwritable_reason(blocker / "a.pt") == f"{blocker} is not a folder"
