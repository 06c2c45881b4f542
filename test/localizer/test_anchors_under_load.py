"""The Localizer's anchors while frames, adds, removals and saves run at once (tiny model):
a save writes without the lock and the anchors as they were when it began, concurrent saves
to one path leave one complete file, and incremental stacks localize like a fresh load."""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from relformer_ros.localizer import persistence
from relformer_ros.localizer.anchors import AnchorError
from relformer_ros.localizer.background import BACKGROUND_NICE
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.persistence import read_anchor_file

WAIT_S = 60.0


def _fresh(tiny_model) -> Localizer:
    cfg = LocalizerConfig(top_k=3, threads=1, inference_precision="fp32")
    return Localizer(tiny_model, cfg, model_fingerprint="tiny-a")


def _map_is_consistent(loc: Localizer) -> None:
    ids = set(loc.buffer.ids)
    assert set(loc.anchor_map.ids) <= ids
    for a, b in loc.anchor_map.edges:
        assert a in ids and b in ids and a < b
        assert b in loc.anchor_map.neighbours(a) and a in loc.anchor_map.neighbours(b)


def test_frames_adds_and_removals_go_on_while_a_save_writes(
    localizer, tiny_frames, tmp_path, monkeypatch
):
    images, poses, intr = tiny_frames
    for i in range(4):
        localizer.add_anchor(images[i], poses[i], intrinsics=intr)
    writing, release = threading.Event(), threading.Event()
    write = persistence.write_record

    def held_write(f, payload):  # the real write, once the test has done its part
        writing.set()
        assert release.wait(WAIT_S)
        write(f, payload)

    monkeypatch.setattr(persistence, "write_record", held_write)
    result: list = []
    saver = threading.Thread(target=lambda: result.append(localizer.save_snapshot(tmp_path / "a")))
    saver.start()
    try:
        assert writing.wait(WAIT_S)
        # the save is in its write: none of these may wait for it
        assert localizer.localize(images[9], intr).anchor_ids
        added, _ = localizer.add_anchor(images[5], poses[5], intrinsics=intr)
        localizer.remove_anchor(1)
    finally:
        release.set()
        saver.join(WAIT_S)
    path, count = result[0]
    assert count == 4
    saved = [int(r["id"]) for r in read_anchor_file(path)["anchors"]]
    assert saved == [1, 2, 3, 4]  # as when the save began
    assert localizer.buffer.ids == [2, 3, 4, added.id]


def test_concurrent_saves_to_one_path_leave_one_complete_file(tiny_model, tiny_frames, tmp_path):
    images, poses, intr = tiny_frames
    loc = _fresh(tiny_model)
    for i in range(3):
        loc.add_anchor(images[i], poses[i], intrinsics=intr)
    path = tmp_path / "anchors.pt"
    counts, errors = [], []

    def save() -> None:
        try:
            for _ in range(3):
                counts.append(loc.save_snapshot(path)[1])
        except Exception as e:
            errors.append(e)

    savers = [threading.Thread(target=save) for _ in range(3)]
    for t in savers:
        t.start()
    for i in range(3, 8):  # anchors change while the saves run
        loc.add_anchor(images[i], poses[i], intrinsics=intr)
    for t in savers:
        t.join(WAIT_S)
    assert not errors and len(counts) == 9
    final = loc.save_snapshot(path)[1]
    assert final == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anchors.pt"]  # no temp file left
    again = _fresh(tiny_model)
    assert again.load(path) == 8
    assert again.buffer.ids == loc.buffer.ids


def test_concurrent_adds_and_removals_keep_the_map_consistent(tiny_model, tiny_frames):
    images, poses, intr = tiny_frames
    loc = _fresh(tiny_model)
    for i in range(6):
        loc.add_anchor(images[i], poses[i], intrinsics=intr)
    errors: list[BaseException] = []

    def add(indices) -> None:
        try:
            for i in indices:
                loc.add_anchor(images[i], poses[i], intrinsics=intr)
        except Exception as e:
            errors.append(e)

    adders = [threading.Thread(target=add, args=(range(k, 20, 2),)) for k in (6, 7)]
    for t in adders:
        t.start()
    for anchor_id in (1, 2, 3, 4):  # older anchors, likely neighbours of the new ones
        loc.remove_anchor(anchor_id)
    for t in adders:
        t.join(WAIT_S)
    assert not errors
    assert len(loc.buffer) == 2 + 14
    _map_is_consistent(loc)


@pytest.mark.parametrize("seed", [0, 1])
def test_after_random_adds_and_removals_frames_localize_as_after_a_fresh_load(
    tiny_model, tiny_frames, tmp_path, seed
):
    images, poses, intr = tiny_frames
    rng = np.random.default_rng(seed)
    loc = _fresh(tiny_model)
    for _ in range(14):
        if len(loc.buffer) > 2 and rng.random() < 0.3:
            loc.remove_anchor(int(rng.choice(loc.buffer.ids)))
        else:
            i = int(rng.integers(0, len(images) - 5))
            loc.add_anchor(images[i], poses[i], intrinsics=intr)
    fresh = _fresh(tiny_model)
    fresh.load(loc.save(tmp_path / "a.pt"))
    _map_is_consistent(loc)
    for q in range(len(images) - 5, len(images)):
        r1, r2 = loc.localize(images[q], intr), fresh.localize(images[q], intr)
        assert r1.localized == r2.localized and r1.anchor_ids == r2.anchor_ids
        if r1.localized:
            np.testing.assert_array_equal(r1.world_from_cam, r2.world_from_cam)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_without_wait_a_change_returns_before_its_map_points_and_the_next_waits(
    tiny_model, tiny_frames, tmp_path
):
    """``wait=False`` (the node's services) returns after the commit: the anchor is in the
    buffer while its points are still being triangulated on the map thread; the next change
    and a save wait for them, and the map ends as with ``wait=True``."""
    images, poses, intr = tiny_frames
    loc, ref = _fresh(tiny_model), _fresh(tiny_model)
    for i in range(3):
        loc.add_anchor(images[i], poses[i], intrinsics=intr)
        ref.add_anchor(images[i], poses[i], intrinsics=intr)
    recompute = loc.anchor_map.recompute
    started, release, threads = threading.Event(), threading.Event(), []

    def held(pending):
        threads.append(threading.current_thread().name)
        started.set()
        assert release.wait(WAIT_S)
        recompute(pending)

    loc.anchor_map.recompute = held
    added, _ = loc.add_anchor(images[4], poses[4], intrinsics=intr, wait=False)
    assert started.wait(WAIT_S)
    assert added.id in loc.buffer.ids  # returned while the points are held
    assert not loc.wait_for_map(timeout_s=0.1)
    done: list[int] = []
    remover = threading.Thread(target=lambda: done.append(loc.remove_anchor(2, wait=False).id))
    remover.start()
    remover.join(0.2)
    assert done == []  # the removal waits for the add's points
    release.set()
    remover.join(WAIT_S)
    assert done == [2]
    assert loc.wait_for_map(WAIT_S)
    assert threads and all(name.startswith("relformer-map") for name in threads)
    ref.add_anchor(images[4], poses[4], intrinsics=intr)
    ref.remove_anchor(2)
    assert loc.buffer.ids == ref.buffer.ids
    for i in ref.anchor_map.ids:
        np.testing.assert_array_equal(loc.anchor_map.points(i), ref.anchor_map.points(i))
    assert loc.save_snapshot(tmp_path / "a.pt")[1] == 3


def test_a_refused_change_leaves_the_next_one_free(localizer, tiny_frames):
    """A removal of an unknown id raises inside the commit: the change lock is released, so
    the next add, a wait and a save do not block."""
    images, poses, intr = tiny_frames
    localizer.add_anchor(images[0], poses[0], intrinsics=intr)
    for wait in (True, False):
        with pytest.raises(AnchorError):
            localizer.remove_anchor(999, wait=wait)
        assert localizer.wait_for_map(timeout_s=WAIT_S / 10)
    added, _ = localizer.add_anchor(images[1], poses[1], intrinsics=intr, wait=False)
    assert localizer.wait_for_map(WAIT_S)
    assert localizer.buffer.ids == [1, added.id]


def test_a_save_writes_on_a_thread_of_lower_priority(localizer, tmp_path, monkeypatch):
    """The file is written by a background thread whose nice value is above the caller's, so
    on a busy CPU the frames keep their share (docs/performance.md, services under load)."""
    seen = []
    write = persistence.write_record

    def recorded(f, payload):
        seen.append((threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0)))
        write(f, payload)

    monkeypatch.setattr(persistence, "write_record", recorded)
    caller = os.getpriority(os.PRIO_PROCESS, 0)
    localizer.save_snapshot(tmp_path / "a.pt")
    ((tid, nice),) = seen
    assert tid != threading.get_native_id()
    assert nice == min(caller + BACKGROUND_NICE, 19)
    assert os.getpriority(os.PRIO_PROCESS, 0) == caller  # the caller's own is untouched


def test_an_added_or_removed_anchor_triangulates_without_the_frames_lock(localizer, tiny_frames):
    """The map points an add or a removal changes (tens of ms with two-hop tracks) are
    recomputed after the commit, with the lock that frames take free, and before the call
    returns."""
    images, poses, intr = tiny_frames
    for i in range(3):
        localizer.add_anchor(images[i], poses[i], intrinsics=intr)
    recompute = localizer.anchor_map.recompute
    free: list[bool] = []

    def probe(pending):
        def take():  # what a frame does first
            got = localizer._lock.acquire(timeout=WAIT_S / 10)
            free.append(got)
            if got:
                localizer._lock.release()

        t = threading.Thread(target=take)
        t.start()
        t.join()
        recompute(pending)

    localizer.anchor_map.recompute = probe
    added, _ = localizer.add_anchor(images[4], poses[4], intrinsics=intr)
    localizer.remove_anchor(2)
    assert free == [True, True]
    _map_is_consistent(localizer)
    assert localizer.anchor_map.points(added.id).shape == (len(added.local_features), 3)
