"""The anchor map follows the anchor buffer (eviction, removal) and old anchor files load.

With the shipped model on a rendered room (``hybrid_room``): after eviction or removal the map
holds exactly the buffer's anchors and equals the map a fresh localizer builds from the
surviving anchors added in the same order (compared by insertion order: ids differ); a
version-1 anchor file (before the geometric stage: no local features, no map) gets its local
features from the kept images and a rebuilt map, and is refused, the buffer unchanged, when
it kept no images.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import numpy as np
import pytest
import torch
from hybrid_room import ADD_S, LOAD_S, LOCALIZE_S, pose_errors, render_room, shipped, time_limit

from relformer_ros.localizer import persistence
from relformer_ros.localizer.anchors import BufferConfig
from relformer_ros.localizer.background import BACKGROUND_NICE
from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.localizer.persistence import AnchorFileError

OLD_FILE_FRAMES = (20, 25, 30, 35)
OLD_FILE_QUERY = 54  # of the second sequence; sees what those anchors see, from near


@pytest.fixture(scope="module")
def room():
    return render_room()


def _add(loc, room, frames) -> list[int]:
    """Add frames of the first sequence in order, checking after each add that the map holds
    exactly the buffer's anchors and nothing evicted; the ids added."""
    ids, gone = [], set()
    for i in frames:
        with time_limit(ADD_S):
            anchor, evicted = loc.add_anchor(
                room.frame(0, i)[0], room.sequences[0][i], intrinsics=room.camera
            )
        ids.append(anchor.id)
        gone |= set(evicted)
        _assert_map_follows_buffer(loc, gone)
    return ids


def _assert_map_follows_buffer(loc, gone=()) -> None:
    m = loc.anchor_map
    assert m.ids == loc.buffer.ids
    assert not set(gone) & set(m.ids)
    assert all(a in m and b in m for a, b in m.edges)


def _assert_same_map(a, b) -> None:
    """The maps of localizers ``a`` and ``b`` are the same, anchors matched by insertion order:
    the same edges (keypoint pairs exactly), the same points (NaN where NaN; 1e-9 m: the
    triangulation sums a track's views in the order of its edges)."""
    ids_a, ids_b = a.buffer.ids, b.buffer.ids
    assert len(ids_a) == len(ids_b)
    to_b = dict(zip(ids_a, ids_b, strict=True))  # increasing in both: edge keys keep their order
    ma, mb = a.anchor_map, b.anchor_map
    edges = {(to_b[i], to_b[j]): pairs for (i, j), pairs in ma.edges.items()}
    points_a = [ma.num_points(i) for i in ids_a]
    points_b = [mb.num_points(i) for i in ids_b]
    print(f"points per anchor: {points_a} (fresh: {points_b})")
    missing, extra = sorted(set(mb.edges) - set(edges)), sorted(set(edges) - set(mb.edges))
    assert not missing and not extra, (
        f"edges (fresh ids) only in the fresh map: {missing}, only in this one: {extra}"
    )
    for key, pairs in edges.items():
        np.testing.assert_array_equal(pairs, mb.edges[key])
    assert points_a == points_b
    for i in ids_a:
        for name in ("points", "sigmas"):
            x, y = getattr(ma, name)(i), getattr(mb, name)(to_b[i])
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("capacity", "frames"),
    [
        pytest.param(3, range(20, 45, 5), id="all-neighbours"),
        pytest.param(6, range(0, 50, 5), id="evicted-before-the-neighbours-are-chosen"),
        pytest.param(8, range(0, 70, 5), id="more-than-covisible-anchors"),
    ],
)
def test_eviction_leaves_the_map_of_the_surviving_anchors(room, capacity, frames):
    """evict: oldest. Capacity 3 keeps every anchor a neighbour of every other
    (covisible_anchors 5); so does capacity 6, since the anchor evicted by an add is gone
    before the add chooses its neighbours; capacity 8 does not.

    Failed on 9930ab7 with capacity 6, when the neighbours were chosen before the eviction:
    an add picked the anchor it then evicted and one survivor fewer. With capacity 8 it failed
    until the survivors' neighbours were chosen again after each eviction
    (``localizer.rematch``): the survivors (frames 35–70) missed the fresh map's edges 35–45
    and 35–50, and frames 35, 45 and 50 had fewer points (474, 709, 580 vs 627, 767, 618).
    """
    loc = shipped(LocalizerConfig(threads=2, buffer=BufferConfig(capacity=capacity)))
    ids = _add(loc, room, frames)
    assert loc.buffer.ids == ids[-capacity:]
    fresh = shipped()
    _add(fresh, room, list(frames)[-capacity:])
    _assert_same_map(loc, fresh)


@pytest.mark.parametrize(
    ("frames", "removed"),
    [
        pytest.param((20, 25, 30, 35, 40), 30, id="all-neighbours"),
        pytest.param((0, 5, 10, 15, 20, 25, 30), 15, id="more-than-covisible-anchors"),
    ],
)
def test_removal_leaves_the_map_of_the_remaining_anchors(room, frames, removed):
    """Failed on 32e0a32 with 7 anchors (removing frame 15), as eviction did: the edge 5–30,
    which frame 30's anchor did not pick while frame 15's was there, was never made (points
    816 and 480 vs 815 and 486 of a fresh build); the later anchors now choose again."""
    loc = shipped()
    ids = dict(zip(frames, _add(loc, room, frames), strict=True))
    with time_limit(ADD_S):
        loc.remove_anchor(ids[removed])
    _assert_map_follows_buffer(loc, {ids[removed]})
    fresh = shipped()
    _add(fresh, room, [f for f in frames if f != removed])
    _assert_same_map(loc, fresh)


def test_without_wait_an_add_is_matched_to_its_neighbours_on_the_map_thread(room):
    """``wait=False`` (the node's ``add_anchor``) returns after the commit: the anchor is in
    the buffer and the map, with no edges yet, while its matching to the neighbours chosen at
    the commit runs on the map thread (at a lower CPU priority) with the frames' lock free;
    the edges and points then equal those of ``wait=True``."""
    loc, ref = shipped(), shipped()
    _add(loc, room, (20, 25, 30))
    _add(ref, room, (20, 25, 30))
    match = loc.anchor_map.verified_matches
    started, release, seen = threading.Event(), threading.Event(), []

    def held(a, b):
        got = loc._lock.acquire(timeout=ADD_S)  # what a frame takes first
        if got:
            loc._lock.release()
        nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        seen.append((threading.current_thread().name, got, nice))
        started.set()
        assert release.wait(ADD_S)
        return match(a, b)

    loc.anchor_map.verified_matches = held
    rgb, pose = room.frame(0, 35)[0], room.sequences[0][35]
    with time_limit(ADD_S):
        added, _ = loc.add_anchor(rgb, pose, intrinsics=room.camera, wait=False)
    assert started.wait(ADD_S)
    assert added.id in loc.buffer.ids and added.id in loc.anchor_map
    assert loc.anchor_map.neighbours(added.id) == []  # returned before its matches
    release.set()
    assert loc.wait_for_map(ADD_S)
    assert len(seen) == 3
    nice = min(os.getpriority(os.PRIO_PROCESS, 0) + BACKGROUND_NICE, 19)  # frames come first
    assert all(name.startswith("relformer-map") and got for name, got, _ in seen)
    assert [n for _, _, n in seen] == [nice] * 3
    _add(ref, room, (35,))
    assert loc.anchor_map.neighbours(added.id) == [1, 2, 3]
    _assert_same_map(loc, ref)


def test_a_failed_recompute_is_counted_and_redone_by_the_next_change(room):
    """The map thread's recompute after an add raises (injected once, as an out-of-memory
    would): the failure is counted, the change lock released, and the next change recomputes
    the points the failed one left undone, so the map ends as without the failure."""
    loc, ref = shipped(), shipped()
    ids = _add(loc, room, (20, 25, 30))
    _add(ref, room, (20, 25, 30))
    recompute = loc.anchor_map.recompute
    failures = [MemoryError("injected")]

    def fails_once(pending):
        if failures:
            raise failures.pop()
        recompute(pending)

    loc.anchor_map.recompute = fails_once
    rgb, pose = room.frame(0, 35)[0], room.sequences[0][35]
    with time_limit(ADD_S):
        added, _ = loc.add_anchor(rgb, pose, intrinsics=room.camera, wait=False)
    assert loc.wait_for_map(ADD_S)  # released although the recompute raised
    assert loc.map_failures == 1
    assert loc.anchor_map.num_points(added.id) == 0  # its points were never triangulated
    _add(ref, room, (35,))
    assert ref.anchor_map.num_points(ref.buffer.ids[-1]) > 0
    with time_limit(ADD_S):
        loc.remove_anchor(ids[0], wait=False)
    assert loc.wait_for_map(ADD_S) and loc.map_failures == 1
    ref.remove_anchor(ref.buffer.ids[0])
    _assert_same_map(loc, ref)


def _as_version_1(path, out):
    """Rewrite an anchor file of today's version as a version-1 file (``torch.save``, with a
    checksum field): no map, no local features or depth points per anchor."""
    payload = persistence.read_anchor_file(path)
    assert payload["format_version"] == persistence.FORMAT_VERSION
    del payload["map"]
    for record in payload["anchors"]:
        del record["local_features"], record["depth_points"]
    payload["format_version"] = 1
    payload["checksum"] = persistence.payload_digest(payload)
    torch.save(payload, out)
    return out


@pytest.fixture(scope="module")
def old_anchors(room):
    """A localizer with four anchors (their images kept, the default)."""
    loc = shipped()
    _add(loc, room, OLD_FILE_FRAMES)
    return loc


def _state(loc):
    m = loc.anchor_map
    return (
        loc.buffer.ids,
        loc.buffer.next_id,
        m.ids,
        {k: v.tobytes() for k, v in m.edges.items()},
        {i: m.points(i).tobytes() for i in m.ids},
        [a.local_features for a in loc.anchors()],
    )


def test_a_version_1_file_gets_features_from_its_kept_images_and_a_map(room, old_anchors, tmp_path):
    """Measured: 299–488 points per anchor (611–772 from the 320×240 originals: the kept
    image is the 224×224 model input), 6 edges; the query verifies an absolute pose 2.1 cm /
    1.5° off. (Frame 29, 1.6 m from what it sees, verified 11.9 cm / 4.2° off until the σ gate
    judged the covariance a pose states; its stated σ, 8.2 cm, is now above the gate's 5 % of
    the scene depth.)"""
    v1 = _as_version_1(old_anchors.save(tmp_path / "v3.pt"), tmp_path / "v1.pt")
    loc = shipped()
    with time_limit(LOAD_S):
        assert loc.load(v1) == len(OLD_FILE_FRAMES)
    assert loc.buffer.ids == old_anchors.buffer.ids
    _assert_map_follows_buffer(loc)
    assert loc.geometric.map is loc.anchor_map
    for a in loc.anchors():
        # extracted from the kept model-input image, seen by the model's canonical camera
        assert a.local_features.backend == "orb" and a.depth_points is None
        assert a.local_features.camera == loc.preprocess.canonical
        assert len(a.local_features) > 100
        assert loc.anchor_map.view(a.id).features is a.local_features
    points = [loc.anchor_map.num_points(i) for i in loc.buffer.ids]
    print(f"version-1 file: points per anchor {points}, {len(loc.anchor_map.edges)} edges")
    assert all(n > 50 for n in points) and len(loc.anchor_map.edges) >= 3
    gt = room.sequences[1][OLD_FILE_QUERY]
    with time_limit(LOCALIZE_S):
        r = loc.localize(room.frame(1, OLD_FILE_QUERY)[0], room.camera)
    assert r.localized, r.reason
    print(f"query after loading it: {r.method} {pose_errors(r.world_from_cam, gt)}")
    assert r.method == "absolute"
    # saved again it is a file of today's version that loads the same map back exactly
    again = shipped()
    with time_limit(LOAD_S):
        again.load(loc.save(tmp_path / "upgraded.pt"))
    assert _state(again)[:5] == _state(loc)[:5]


def test_a_version_2_file_loads_the_same_anchors_and_map(old_anchors, tmp_path):
    """Version 2 (``torch.save`` with a checksum field) is read as it was written."""
    payload = persistence.read_anchor_file(old_anchors.save(tmp_path / "v3.pt"))
    payload["format_version"] = 2
    payload["checksum"] = persistence.payload_digest(payload)
    torch.save(payload, tmp_path / "v2.pt")
    loc = shipped()
    with time_limit(LOAD_S):
        assert loc.load(tmp_path / "v2.pt") == len(OLD_FILE_FRAMES)
    assert _state(loc)[:5] == _state(old_anchors)[:5]
    payload["checksum"] = "0" * 64
    torch.save(payload, tmp_path / "edited.pt")
    with pytest.raises(AnchorFileError, match="checksum mismatch"):
        loc.load(tmp_path / "edited.pt")
    # a version number that does not belong to its container
    payload["format_version"] = persistence.FORMAT_VERSION
    payload["checksum"] = persistence.payload_digest(payload)
    torch.save(payload, tmp_path / "mislabelled.pt")
    with pytest.raises(AnchorFileError, match="wrong container"):
        loc.load(tmp_path / "mislabelled.pt")


def test_a_version_1_file_without_images_is_refused_and_the_buffer_kept(
    room, old_anchors, tmp_path
):
    bare = shipped(LocalizerConfig(threads=2, keep_images=False))
    _add(bare, room, OLD_FILE_FRAMES[:2])
    v1 = _as_version_1(bare.save(tmp_path / "v3.pt"), tmp_path / "v1.pt")
    before = _state(old_anchors)
    with time_limit(LOAD_S), pytest.raises(AnchorFileError, match="kept no image"):
        old_anchors.load(v1)
    after = _state(old_anchors)
    assert after[:5] == before[:5]
    assert all(x is y for x, y in zip(after[5], before[5], strict=True))


def test_a_depth_map_loaded_under_another_feature_backend_is_refused_and_the_buffer_kept(
    room, old_anchors, tmp_path
):
    """Depth anchors carry the depth of their keypoints only (the depth image is not kept):
    re-extracting another backend's features would drop it, and a save would make that
    permanent. A SIFT localizer refuses such an ORB file, naming the backend to load it with."""
    orb = shipped()
    for i in OLD_FILE_FRAMES[:2]:
        rgb, depth = room.frame(0, i)
        orb.add_anchor(rgb, room.sequences[0][i], intrinsics=room.camera, depth=depth)
    assert all(a.depth_points is not None for a in orb.anchors())
    path = orb.save(tmp_path / "depth.pt")
    cfg = LocalizerConfig(threads=2)
    sift = shipped(
        dataclasses.replace(cfg, geometry=dataclasses.replace(cfg.geometry, features="sift"))
    )
    _add(sift, room, OLD_FILE_FRAMES[2:])
    before = _state(sift)
    with pytest.raises(AnchorFileError, match="depth for its orb keypoints") as refused:
        sift.load(path)
    assert "load it with geometry.features: orb" in str(refused.value)
    after = _state(sift)
    assert after[:5] == before[:5]
    assert all(x is y for x, y in zip(after[5], before[5], strict=True))
    # without depth, the same anchors are re-extracted with SIFT
    bare = old_anchors.save(tmp_path / "orb.pt")
    notes: list[str] = []
    assert sift.load(bare, notes=notes) == len(OLD_FILE_FRAMES)
    assert {a.local_features.backend for a in sift.anchors()} == {"sift"}
    note = notes[-1]  # the node's load_anchors answer says it (a log line only)
    assert note.startswith(
        f"sift features re-extracted from the kept 224x224 images of {len(OLD_FILE_FRAMES)}"
    )
    assert "coarser" in note
