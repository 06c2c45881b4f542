"""The hybrid localizer on hard and bad inputs, with the shipped model on a rendered room.

Textureless and black frames, anchors without parallax, a single anchor, collinear and
duplicated anchors, anchors that share nothing with the query, depth images: every call ends
within its time limit and raises nothing but the documented errors, and every answer is a
reason, Relformer's fused pose (with why the geometry did not verify) or a geometric pose that
is right (``hybrid_room.assert_answer``).
"""

from __future__ import annotations

import dataclasses
import signal
import time

import numpy as np
import pytest
from hybrid_room import (
    ADD_S,
    LOAD_S,
    LOCALIZE_S,
    OTHER_SEED,
    TimeLimitError,
    assert_answer,
    mahalanobis,
    pose_errors,
    render_room,
    shipped,
    time_limit,
)

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.data.synthetic.scene import SceneConfig
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig, look_at
from relformer_ros.geometry.triangulation import project, projection_matrix
from relformer_ros.localizer.geometric.depth import DepthError, check_depth, depth_problem
from relformer_ros.localizer.localizer import Localized, NotLocalized

QUERY = 41  # frame of the second sequence
BASE = (30, 35, 40, 45)  # frames of the first sequence that see what it sees


@pytest.fixture(scope="module")
def room():
    return render_room()


@pytest.fixture(scope="module")
def loc():
    """One localizer; each test replaces its anchors."""
    return shipped()


@pytest.fixture(scope="module")
def query(room):
    """(rgb, true world_from_cam) of the query frame."""
    return room.frame(1, QUERY)[0], room.sequences[1][QUERY]


def _anchors(loc, room, views) -> list[int]:
    """Replace the anchors by ``views``: (rgb, world_from_cam[, depth]) each; their ids."""
    loc.clear_anchors()
    ids = []
    for rgb, pose, *depth in views:
        with time_limit(ADD_S):
            a, evicted = loc.add_anchor(
                rgb, pose, intrinsics=room.camera, depth=depth[0] if depth else None
            )
        assert evicted == []
        ids.append(a.id)
    assert loc.anchor_map.ids == loc.buffer.ids == ids
    return ids


def _base(room):
    return [(room.frame(0, i)[0], room.sequences[0][i]) for i in BASE]


def _localize(loc, rgb, room, mode: str = "hybrid"):
    before = loc.cfg
    loc.cfg = dataclasses.replace(before, geometry=dataclasses.replace(before.geometry, mode=mode))
    try:
        with time_limit(LOCALIZE_S):
            return loc.localize(rgb, room.camera)
    finally:
        loc.cfg = before


def _describe(r, gt) -> str:
    if not r.localized:
        return f"not localized: {r.reason}"
    dist, angle = pose_errors(r.world_from_cam, gt)
    return (
        f"{r.method} {r.num_inliers}/{r.num_matches} {dist:.3f} m {angle:.2f}° {r.geometric_reason}"
    )


def test_the_time_limit_interrupts_a_long_call_and_is_disarmed_after():
    handler = signal.getsignal(signal.SIGALRM)
    start = time.perf_counter()
    with pytest.raises(TimeLimitError), time_limit(0.05):
        time.sleep(5.0)
    assert time.perf_counter() - start < 1.0
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    assert signal.getsignal(signal.SIGALRM) is handler


FLAT = {
    "grey": np.full((240, 320, 3), 128, np.uint8),
    "black": np.zeros((240, 320, 3), np.uint8),
}


def test_textureless_and_black_frames_neither_localize_geometrically_nor_break_the_map(
    loc, room, query, tmp_path
):
    """No keypoints in a flat frame: as a query it gets the fallback (hybrid) or a reason
    (geometric); as an anchor it holds no points, the real query still localizes (measured:
    absolute, 0.9 cm / 0.57°) and the anchor file round-trips it."""
    rgb, gt = query
    _anchors(loc, room, _base(room))
    for name, flat in FLAT.items():
        r = _localize(loc, flat, room)
        print(f"{name} query: {_describe(r, gt)}")
        assert_answer(r, gt)
        assert isinstance(r, Localized) and r.method == "relformer"
        assert "0 2D-3D matches" in r.geometric_reason
        r = _localize(loc, flat, room, "geometric")
        assert isinstance(r, NotLocalized) and r.reason.startswith("geometry: ")
    for flat in FLAT.values():
        with time_limit(ADD_S):
            a, _ = loc.add_anchor(flat, room.sequences[0][BASE[1]], intrinsics=room.camera)
        assert len(a.local_features) == 0
        assert loc.anchor_map.num_points(a.id) == 0 and loc.anchor_map.neighbours(a.id) == []
    r = _localize(loc, rgb, room)
    print(f"query with flat anchors: {_describe(r, gt)}")
    assert_answer(r, gt)
    assert r.localized and r.method == "absolute"
    # anchors without keypoints save and load (bed3d4e: they crashed the checksum)
    loaded = shipped()
    with time_limit(LOAD_S):
        loaded.load(loc.save(tmp_path / "flat.pt"))
    for a, b in zip(loc.anchors(), loaded.anchors(), strict=True):
        assert np.array_equal(a.local_features.keypoints, b.local_features.keypoints)
        assert np.array_equal(
            loc.anchor_map.points(a.id), loaded.anchor_map.points(b.id), equal_nan=True
        )
    assert sorted(loaded.anchor_map.edges) == sorted(loc.anchor_map.edges)


def test_anchors_rotating_about_one_centre_give_no_points_and_no_wrong_pose(loc, room, query):
    """Pure rotation: no parallax, so no anchor has a map point; the answer must come from the
    fallback, a reason, or a right relative pose (measured: the fallback; the relative pose's
    inlier ratio 0.12 < 0.2)."""
    rgb, gt = query
    centre, forward = gt[:3, 3], gt[:3, 2]
    yaw = np.arctan2(forward[1], forward[0]) + np.radians(3.0)  # not the query's own view
    views = []
    for k, turn in enumerate(np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])):
        pose = look_at(centre, np.array([np.cos(yaw + turn), np.sin(yaw + turn), forward[2]]))
        views.append((room.view(pose, k)[0], pose))
    ids = _anchors(loc, room, views)
    assert all(loc.anchor_map.num_points(i) == 0 for i in ids)
    r = _localize(loc, rgb, room)
    print(f"pure rotation: {_describe(r, gt)}")
    assert_answer(r, gt)
    assert not (r.localized and r.method == "absolute")


def test_a_single_anchor_falls_back_to_relformer(loc, room, query):
    """One anchor without depth: nothing to triangulate, no second view for the relative pose
    (measured: the fallback, 23 cm / 3.1°)."""
    rgb, gt = query
    (anchor_id,) = _anchors(loc, room, _base(room)[2:3])
    assert loc.anchor_map.num_points(anchor_id) == 0
    r = _localize(loc, rgb, room)
    print(f"single anchor: {_describe(r, gt)}")
    assert_answer(r, gt)
    assert not r.localized or r.method == "relformer"


def test_collinear_anchors_along_the_optical_axis(loc, room, query):
    """Anchors ahead of and behind the query on its own optical axis (forward motion: the
    epipoles sit in the image, rays near the centre meet at small angles). Measured: 249–743
    points per anchor, absolute 0.8 cm / 0.44°."""
    rgb, gt = query
    views = []
    for k, s in enumerate([-0.6, -0.4, -0.2, 0.2, 0.4]):
        pose = gt.copy()
        pose[:3, 3] = gt[:3, 3] + s * gt[:3, 2]
        views.append((room.view(pose, 10 + k)[0], pose))
    ids = _anchors(loc, room, views)
    print(f"collinear map points: {[loc.anchor_map.num_points(i) for i in ids]}")
    r = _localize(loc, rgb, room)
    print(f"collinear: {_describe(r, gt)}")
    assert_answer(r, gt)


def test_duplicated_anchors(loc, room, query):
    """Each anchor added twice (the same image and pose; de-dup is off by default): both are
    kept and mapped, and the query localizes as well as without duplicates (measured:
    absolute 0.7 cm / 0.40°)."""
    rgb, gt = query
    ids = _anchors(loc, room, [v for v in _base(room) for _ in range(2)])
    assert len(loc.buffer) == 8 and sorted(loc.anchor_map.ids) == sorted(ids)
    r = _localize(loc, rgb, room)
    print(f"duplicated: {_describe(r, gt)}")
    assert_answer(r, gt)
    assert r.localized and r.method == "absolute"


def test_anchors_that_share_nothing_with_the_query(loc, room, query):
    """Random noise and another room's images as anchors (at poses near the query's): alone
    they cannot verify a pose; among good anchors they do not spoil it; a noise query gets no
    geometric pose. Measured: the fallback alone (0 and 6 inliers), absolute 0.9 cm / 0.57°
    among good anchors, the fallback for the noise query (5 inliers)."""
    rgb, gt = query
    noise = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    near = room.sequences[0][BASE[2]]
    other = render_room(OTHER_SEED)
    cases = {
        "noise anchor": [(noise, near)],
        "other room": [(other.frame(0, i)[0], room.sequences[0][i]) for i in BASE[1:3]],
        "noise among good": [*_base(room), (noise, near)],
    }
    for name, views in cases.items():
        _anchors(loc, room, views)
        r = _localize(loc, rgb, room)
        print(f"{name}: {_describe(r, gt)}")
        assert_answer(r, gt)
        if name != "noise among good":
            assert not r.localized or r.method == "relformer"
    assert r.localized and r.method == "absolute"  # the good anchors still verify
    r = _localize(loc, noise, room)
    print(f"noise query: {_describe(r, gt)}")
    assert not r.localized or r.method == "relformer"


def test_few_anchors_that_see_one_wall_verify_no_wrong_pose(loc, room):
    """Four anchors 1.5 s apart, all facing one wall ~2.2 m away (a fronto-parallel plane: a
    small turn and a sideways shift look alike in a narrow field of view): a query of that
    wall must not verify a pose past the wrong-pose bounds.

    Fails on 32e0a32: both queries verify an absolute pose (319 and 431 inliers) 28 cm / 7.3°
    and 24 cm / 6.9° off, which fits the matches better than the truth does (RMS 1.20 px vs
    1.37 px): the inliers span 2.1–2.3 m of depth. Their covariance says 2.2° / 1.9° (1σ,
    d² 18.2 and 16.5); Relformer's prior was 7.2° / 8.2° off. Passes since the σ gate judges
    the covariance a pose states (widened past ``covariance_inlier_cap`` inliers).
    """
    _anchors(loc, room, [(room.frame(0, i)[0], room.sequences[0][i]) for i in (20, 25, 30, 35)])
    wrong = []
    for q in (17, 21):
        gt = room.sequences[1][q]
        r = _localize(loc, room.frame(1, q)[0], room)
        print(f"query {q} of the wall: {_describe(r, gt)}")
        try:
            assert_answer(r, gt)
        except AssertionError as e:
            wrong.append((q, str(e)))
    assert not wrong


def test_a_low_resolution_scene_publishes_no_pose_far_beyond_its_sigma(loc, tmp_path):
    """160×120 (seed 2101, 24 frames at 10 Hz): anchors the even frames, queries the odd ones
    off the stream. No published pose lies more than 5σ (6-D) from the truth.

    Fails on 34074ef: frame 7 verifies an absolute pose 0.153 m / 3.74° off with σ 1.6–2.8 cm
    / 0.5° (d² 86): one wrong map point 0.48 m from the camera (the others ~2.3 m) pinned it
    (leverage 1.96 of 2) and the fit bent to it. Passes since the covariance leaves out such a
    point (``geometry.max_point_leverage``): σ 0.10 m / 3.4°, too wide to verify at that
    depth, and the frame falls back to Relformer (0.19 m / 4.0° off, σ 0.7 m).
    """
    cfg = RenderConfig(
        width=160,
        height=120,
        num_sequences=1,
        frames_per_sequence=24,
        test_sequences=0,
        write_depth=True,
        scene=SceneConfig(texture_size=128),
        trajectory=TrajectoryConfig(fps=10.0),
    )
    render_scene(cfg, tmp_path, seed=2101)
    frames = read_seven_scenes(tmp_path, "all")
    camera = frames[0].intrinsics
    loc.clear_anchors()
    for f in frames[0::2]:
        with time_limit(ADD_S):
            loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=camera)
    assert loc.wait_for_map(LOAD_S)
    far = []
    for k, f in enumerate(frames[1::2]):
        with time_limit(LOCALIZE_S):
            r = loc.localize(read_rgb(f.image_path), camera, stream=False)
        if not r.localized:
            continue
        d2 = mahalanobis(r.world_from_cam, r.covariance, f.world_from_cam)
        print(f"frame {2 * k + 1}: {_describe(r, f.world_from_cam)} d² {d2:.1f}")
        if d2 > 25.0:
            far.append((2 * k + 1, r.method, round(d2, 1)))
    assert not far


def _map_state(loc):
    m = loc.anchor_map
    return (
        list(loc.buffer.ids),
        loc.buffer.next_id,
        m.ids,
        {k: v.copy() for k, v in m.edges.items()},
        {i: m.points(i).copy() for i in m.ids},
    )


def _assert_same_state(a, b):
    assert a[:3] == b[:3]
    assert sorted(a[3]) == sorted(b[3])
    assert all(np.array_equal(a[3][k], b[3][k]) for k in a[3])
    assert all(np.array_equal(a[4][i], b[4][i], equal_nan=True) for i in a[4])


BAD_DEPTHS = {
    "square": np.ones((240, 240), np.float32),
    "uint16 millimetres": np.ones((240, 320), np.uint16),
    "one-dimensional": np.ones(320, np.float32),
}


def test_a_depth_image_of_the_colour_view_rescaled_is_taken_and_a_crop_is_not():
    """The node's rule (``intrinsics.same_view``): 1e-3 of the aspect ratio refused a 640x427
    depth of a 1536x1024 colour image."""
    assert check_depth(np.ones((427, 640)), (1024, 1536, 3)).shape == (427, 640)
    with pytest.raises(DepthError, match="depth is 640x476, the image 640x480"):
        check_depth(np.ones((476, 640)), (480, 640, 3))
    with pytest.raises(DepthError, match="depth 4x4 is too small"):  # "a view" within a pixel
        check_depth(np.ones((4, 4)), (480, 640, 3))


def test_a_depth_image_mostly_outside_the_range_is_named():
    """Half the readings inside the range passes; 60 % beyond it is named with its median;
    readings a thousand times too far are called millimetres only when they would fit."""
    depth = np.full((60, 80), 2.0, np.float32)
    depth[:, :40] = 0.0  # no reading: not counted
    assert depth_problem(depth, (0.1, 20.0)) == ""
    depth[:, 40:64] = 30.0
    assert depth_problem(depth, (0.1, 20.0)) == (
        "60% of the depth readings lie outside geometry.depth_range_m [0.1, 20] m (median 30 m)"
    )
    assert depth_problem(np.full((60, 80), 1500.0, np.float32), (0.1, 20.0)).endswith(
        "(median 1500 m): millimetres given as metres? (32FC1 is metres, 16UC1 millimetres)"
    )
    assert "millimetres" not in depth_problem(np.full((60, 80), 50000.0, np.float32), (0.1, 20))
    assert "no reading" in depth_problem(np.zeros((60, 80), np.float32), (0.1, 20.0))


def test_a_bad_depth_image_is_refused_and_changes_nothing(loc, room):
    """Wrong aspect ratio, integer millimetres, not an image: DepthError, buffer and map as
    they were (ids, next id, edges, points)."""
    _anchors(loc, room, _base(room)[1:3])
    before = _map_state(loc)
    rgb, pose = room.frame(0, BASE[0])[0], room.sequences[0][BASE[0]]
    for name, depth in BAD_DEPTHS.items():
        with time_limit(ADD_S), pytest.raises(DepthError):
            loc.add_anchor(rgb, pose, intrinsics=room.camera, depth=depth)
        _assert_same_state(before, _map_state(loc))
        print(f"{name}: refused")


def test_a_depth_anchor_takes_its_keypoints_points_from_its_depth(loc, room, query):
    """A lone anchor with depth: each keypoint whose depth pixel reads within range gets that
    point (on its ray, at that z), exactly where the reading is valid; a half-resolution
    depth image of the same aspect is read at the scaled pixel; the query then localizes
    from the 2D–3D matches of one anchor."""
    rgb, gt = query
    i = BASE[2]
    image, depth = room.frame(0, i)
    depth = depth.copy()
    depth[:, :80] = 0.0  # a dropout
    depth[:40] = 25.0  # beyond depth_range_m
    pose = room.sequences[0][i]
    near, far = loc.cfg.geometry.depth_range_m
    for scale in (1, 2):
        d = depth[::scale, ::scale]
        (anchor_id,) = _anchors(loc, room, [(image, pose, d)])
        anchor = loc.buffer.get(anchor_id)
        kp = anchor.local_features.keypoints.astype(np.float64)
        z = d[(kp[:, 1] // scale).astype(int), (kp[:, 0] // scale).astype(int)].astype(np.float64)
        valid = (z >= near) & (z <= far)
        points = loc.anchor_map.points(anchor_id)
        assert 0 < valid.sum() < len(kp)
        assert loc.anchor_map.num_points(anchor_id) == valid.sum()
        assert np.array_equal(np.isfinite(points[:, 0]), valid)
        assert np.array_equal(points, anchor.depth_points, equal_nan=True)
        sigmas = loc.anchor_map.sigmas(anchor_id)
        assert np.array_equal(np.isfinite(sigmas), valid) and np.all(sigmas[valid] > 0)
        P = projection_matrix(anchor.local_features.camera.K, pose)
        uv, zz = project(P, points[valid])
        np.testing.assert_allclose(uv, kp[valid], atol=1e-6)
        np.testing.assert_allclose(zz, z[valid], rtol=1e-9)
    r = _localize(loc, rgb, room)
    print(f"one depth anchor: {_describe(r, gt)}")
    assert_answer(r, gt)
