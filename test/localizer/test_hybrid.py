"""The hybrid localizer with the shipped model on a rendered room: accurate verified geometric
poses, the three modes, and an anchor file that round-trips the features and the map exactly.

Anchors: every 5th frame of the room's first sequence (20, one of them with its depth image);
queries: 8 frames of the second sequence, which walks again the first one's path
(``hybrid_room``). The bounds carry a 2–3x margin over the values measured on commit 32e0a32
(each test's docstring says them).
"""

from __future__ import annotations

import contextlib
import dataclasses
import re

import numpy as np
import pytest
from hybrid_room import (
    ADD_S,
    CHI2_6DOF_999,
    FRAMES,
    LOAD_S,
    LOCALIZE_S,
    assert_spd,
    mahalanobis,
    pose_errors,
    render_room,
    shipped,
    time_limit,
)

from relformer_ros.data.synthetic.trajectory import look_at
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.localizer.localizer import Localized, NotLocalized
from relformer_ros.localizer.prior import PosePrior

ANCHOR_FRAMES = range(0, FRAMES, 5)
DEPTH_FRAME = 50  # this anchor carries its depth image
QUERY_FRAMES = (5, 17, 29, 41, 53, 65, 77, 89)
GEOMETRY_TIMINGS = {"local_features", "matching", "geometric_pose"}
RELFORMER_TIMINGS = {"relative_pose", "fusion"}


@pytest.fixture(scope="module")
def room():
    return render_room()


@pytest.fixture(scope="module")
def mapped(room):
    """A localizer holding the room's anchors (never changed by the tests: modes are set and
    restored with ``_mode``)."""
    loc = shipped()
    for i in ANCHOR_FRAMES:
        rgb, depth = room.frame(0, i)
        if i == DEPTH_FRAME:
            depth = depth.copy()
            depth[:, :80] = 0.0  # a sensor dropout: keypoints there get no depth
        with time_limit(ADD_S):
            loc.add_anchor(
                rgb,
                room.sequences[0][i],
                intrinsics=room.camera,
                depth=depth if i == DEPTH_FRAME else None,
            )
    return loc


@contextlib.contextmanager
def _mode(loc, mode: str, **settings):
    """The localizer in geometry ``mode`` with these ``LocalizerConfig`` settings, restored on
    exit."""
    before = loc.cfg
    geometry = dataclasses.replace(before.geometry, mode=mode)
    loc.cfg = dataclasses.replace(before, geometry=geometry, **settings)
    try:
        yield loc
    finally:
        loc.cfg = before


def _localize(loc, rgb, K):
    with time_limit(LOCALIZE_S):
        return loc.localize(rgb, K)


@pytest.fixture(scope="module")
def hybrid(room, mapped):
    """{query frame: (result, truth)} in the default (hybrid) mode."""
    assert mapped.cfg.geometry.mode == "hybrid"
    return {
        i: (_localize(mapped, room.frame(1, i)[0], room.camera), room.sequences[1][i])
        for i in QUERY_FRAMES
    }


def test_hybrid_localizes_most_queries_with_an_accurate_absolute_pose(hybrid):
    """Measured: 8/8 absolute (201–963 inliers), median 2.0 cm / 0.44°, worst 5.4 cm / 1.09°
    (bounds: >= 7/8 absolute, median < 4 cm / 1°, each < 20 cm / 3°)."""
    errors, methods = [], []
    for i, (r, gt) in hybrid.items():
        assert isinstance(r, Localized), getattr(r, "reason", "")
        methods.append(r.method)
        line = f"query {i}: {r.method} {r.num_inliers}/{r.num_matches}"
        if r.method == "absolute":
            errors.append(pose_errors(r.world_from_cam, gt))
            assert r.num_inliers >= r.num_matches * 0.2 and r.num_inliers >= 20
            assert not r.geometric_reason
            assert set(r.timings_ms) >= GEOMETRY_TIMINGS | RELFORMER_TIMINGS
            line += f" {errors[-1][0]:.4f} m {errors[-1][1]:.3f}°"
        print(line)
    e = np.array(errors)
    print(f"median {np.median(e[:, 0]):.4f} m / {np.median(e[:, 1]):.3f}°, worst {e.max(0)}")
    assert methods.count("absolute") >= 7
    assert np.median(e[:, 0]) < 0.04 and np.median(e[:, 1]) < 1.0
    assert np.all(e[:, 0] < 0.2) and np.all(e[:, 1] < 3.0)


def test_every_covariance_is_symmetric_positive_definite_above_its_floor(hybrid, mapped):
    """The geometric covariance adds the configured floor to a PSD Gauss–Newton covariance: its
    position block's eigenvalues are >= floor_position_m², its rotation block's >=
    floor_rotation_deg² (rad). The truth lies inside every pose's 99.9 % ellipsoid (measured:
    6-dof Mahalanobis d² 0.3–2.1, the bound 22.5: conservative here)."""
    geo = mapped.cfg.geometry
    d2 = []
    for r, gt in hybrid.values():
        assert_spd(r.covariance)
        if r.method != "relformer":
            pos = np.linalg.eigvalsh(r.covariance[:3, :3]).min()
            rot = np.linalg.eigvalsh(r.covariance[3:, 3:]).min()
            assert pos >= geo.floor_position_m**2 * (1 - 1e-9)
            assert rot >= np.radians(geo.floor_rotation_deg) ** 2 * (1 - 1e-9)
        d2.append(mahalanobis(r.world_from_cam, r.covariance, gt))
    print(f"Mahalanobis d² {np.round(d2, 1)}")
    assert max(d2) < CHI2_6DOF_999


def test_anchor_poses_off_by_their_stated_accuracy_give_no_overconfident_pose(room):
    """Every anchor's pose turned 0.5° about a random axis, and the anchors' accuracy said
    (``floor_rotation_deg`` 0.5): every query's pose, any method, holds its truth in its 95 %
    ellipsoid (measured: d² ≤ 2.1 over 7 poses, 4 absolute). The points' σ carried only the
    keypoint σ before: 8 absolute poses, 3 outside their 95 % ellipsoid (d² up to 19.9); on the
    benchmark rooms such anchors gave 12 of 58 geometric poses more than 0.5 m / 5° off."""
    from scipy.stats import chi2

    from relformer_ros.localizer.geometric.config import GeometryConfig
    from relformer_ros.localizer.localizer import LocalizerConfig

    rng = np.random.default_rng(7)
    geometry = GeometryConfig(floor_rotation_deg=0.5)
    loc = shipped(LocalizerConfig(threads=2, geometry=geometry))
    for i in ANCHOR_FRAMES:
        axis = rng.normal(size=3)
        turn = np.asarray(axis_angle_to_matrix(axis * np.radians(0.5) / np.linalg.norm(axis)))
        pose = room.sequences[0][i].copy()
        pose[:3, :3] = turn @ pose[:3, :3]
        loc.add_anchor(room.frame(0, i)[0], pose, intrinsics=room.camera)
    assert loc.wait_for_map()
    lines, d2 = [], []
    for i in QUERY_FRAMES:
        r = _localize(loc, room.frame(1, i)[0], room.camera)
        gt = room.sequences[1][i]
        if isinstance(r, Localized):
            d2.append(mahalanobis(r.world_from_cam, r.covariance, gt))
            lines.append(f"{i} {r.method} {pose_errors(r.world_from_cam, gt)} d2 {d2[-1]:.1f}")
    print("\n".join(lines))
    assert len(d2) >= 6 and max(d2) < chi2.ppf(0.95, 6), lines


def test_a_focal_length_sigma_widens_the_stated_covariance_along_the_optical_axis(room, mapped):
    """Queries whose camera_info focal length is 5 % too long: the poses and what verifies stay
    as they were; ``focal_sigma_ratio`` 0.05 adds (0.05 · depth)² along each camera's optical
    axis to the stated covariance, and the truths fall inside the 95 % ellipsoid (measured: 0
    of 8 -> 8 of 8; on the real sets 7 % -> 80 %)."""
    from scipy.stats import chi2

    K = room.camera
    longer = dataclasses.replace(K, fx=K.fx * 1.05, fy=K.fy * 1.05)
    runs = {}
    for ratio in (0.0, 0.05):
        geometry = dataclasses.replace(mapped.cfg.geometry, focal_sigma_ratio=ratio)
        before = mapped.cfg
        mapped.cfg = dataclasses.replace(before, geometry=geometry)
        try:
            runs[ratio] = [_localize(mapped, room.frame(1, i)[0], longer) for i in QUERY_FRAMES]
        finally:
            mapped.cfg = before
    inside = {ratio: 0 for ratio in runs}
    for i, plain, widened in zip(QUERY_FRAMES, runs[0.0], runs[0.05], strict=True):
        assert plain.method == widened.method, i
        if plain.method != "absolute":
            continue
        np.testing.assert_allclose(widened.world_from_cam, plain.world_from_cam, atol=1e-9)
        extra = widened.covariance - plain.covariance
        w, v = np.linalg.eigh(extra[:3, :3])
        axis = plain.world_from_cam[:3, 2]
        assert w[-1] > 0 and np.allclose(w[:2], 0.0, atol=1e-9 * w[-1]), w
        assert abs(v[:, -1] @ axis) > 1 - 1e-9  # along the optical axis
        np.testing.assert_allclose(extra[3:], 0.0, atol=1e-15)  # rotations untouched
        gt = room.sequences[1][i]
        for ratio, r in ((0.0, plain), (0.05, widened)):
            inside[ratio] += mahalanobis(r.world_from_cam, r.covariance, gt) < chi2.ppf(0.95, 6)
    print(f"inside the 95 % ellipsoid: {inside}")
    assert inside[0.05] >= inside[0.0] + 4


def test_geometric_mode_gives_the_verified_poses_and_refuses_with_a_reason(room, mapped, hybrid):
    """Without the Relformer prior (nothing of it runs) the same queries verify as accurately
    (measured: the hybrid's errors, 5.4 / 2.0 / 2.1 cm); the view turned away from everything
    the anchors saw is not localized, and says why (6 inliers; no prior for a relative pose)."""
    with _mode(mapped, "geometric"):
        for i in QUERY_FRAMES[:3]:
            r = _localize(mapped, room.frame(1, i)[0], room.camera)
            assert isinstance(r, Localized) and r.method in ("absolute", "relative")
            assert not RELFORMER_TIMINGS & set(r.timings_ms)
            assert r.candidates.shape == (0, 4, 4) and r.position_method == "none"
            dist, angle = pose_errors(r.world_from_cam, hybrid[i][1])
            print(f"query {i}: geometric {r.method} {dist:.4f} m {angle:.3f}°")
            assert dist < 0.2 and angle < 3.0
            assert_spd(r.covariance)
        gt = room.sequences[1][QUERY_FRAMES[3]]
        away = look_at(gt[:3, 3], -gt[:3, 2])
        r = _localize(mapped, room.view(away, 0)[0], room.camera)
    print(f"turned away: {getattr(r, 'reason', r)}")
    assert isinstance(r, NotLocalized)
    assert r.reason.startswith("geometry: absolute: ") and "; relative: " in r.reason
    assert "relformer" not in r.reason
    assert r.anchor_ids and r.timings_ms["total"] > 0


def test_the_sigma_gate_judges_the_covariance_the_pose_states(room, mapped, hybrid):
    """The position σ the gate compares with the scene depth is the one the pose reports
    (scaled, widened past ``covariance_inlier_cap`` inliers, floored), not the narrower
    Gauss–Newton σ before those: a gate set below it refuses the same frame and names that σ."""
    cap = mapped.cfg.geometry.covariance_inlier_cap
    many = [i for i, (r, _) in hybrid.items() if r.method == "absolute" and r.num_inliers > cap]
    assert many, "no query verified on more inliers than the cap"
    i = many[0]
    stated = float(np.sqrt(np.max(np.linalg.eigvalsh(hybrid[i][0].covariance[:3, :3]))))
    before = mapped.cfg
    strict = dataclasses.replace(before.geometry, max_sigma_depth_ratio=1e-6)
    mapped.cfg = dataclasses.replace(before, geometry=strict)
    try:
        r = _localize(mapped, room.frame(1, i)[0], room.camera)
    finally:
        mapped.cfg = before
    # refused by geometry: Relformer's pose, or not localized when its fallback fails too
    reason = r.geometric_reason if isinstance(r, Localized) else r.reason
    print(f"query {i}: {hybrid[i][0].num_inliers} inliers, stated σ {stated:.4f} m; {reason}")
    assert getattr(r, "method", "relformer") == "relformer"
    gated = re.search(r"position σ ([0-9.]+) m", reason)
    assert gated is not None
    assert float(gated.group(1)) == pytest.approx(stated, abs=6e-4)


def test_a_second_pose_among_the_outliers_refuses_a_pose_it_rivals(room, mapped, hybrid):
    """The stage searches a second pose among the matches a verified absolute pose leaves:
    with ``max_rival_share`` at the default 0.5 the room's frames verify (no repeated
    pattern); set so low that any second pose rivals, the same frame is refused as ambiguous,
    naming the rival's inliers; 0 turns the search off."""
    i = next(i for i, (r, _) in hybrid.items() if r.method == "absolute")
    before = mapped.cfg
    seen = {}
    for share in (0.01, 0.0):
        geometry = dataclasses.replace(before.geometry, max_rival_share=share)
        mapped.cfg = dataclasses.replace(before, geometry=geometry)
        try:
            seen[share] = _localize(mapped, room.frame(1, i)[0], room.camera)
        finally:
            mapped.cfg = before
    low = seen[0.01]
    reason = low.geometric_reason if isinstance(low, Localized) else low.reason
    print(f"query {i}: {hybrid[i][0].num_inliers} inliers; share 0.01: {reason}")
    assert getattr(low, "method", "relformer") == "relformer"
    rival = re.search(r"ambiguous: a second pose fits (\d+) of the other matches", reason)
    assert rival is not None and int(rival.group(1)) >= 4
    off = seen[0.0]
    assert off.method == "absolute" and off.num_inliers == hybrid[i][0].num_inliers
    np.testing.assert_allclose(off.world_from_cam, hybrid[i][0].world_from_cam, atol=1e-9)


def test_relformer_mode_gives_the_fused_pose_and_runs_no_geometry(room, mapped, hybrid):
    """Relformer mode without the swapped pass is the fusion the hybrid ran as its prior for a
    frame that verified: the same candidates, or the same refusal (measured: query 5's
    candidates disagree, which the hybrid's absolute pose did not need)."""
    localized = 0
    assert all(hybrid[i][0].method == "absolute" for i in QUERY_FRAMES[:3])
    with _mode(mapped, "relformer", symmetric=False):
        for i in QUERY_FRAMES[:3]:
            r = _localize(mapped, room.frame(1, i)[0], room.camera)
            prior = hybrid[i][0]
            assert r.anchor_ids == prior.anchor_ids
            if len(prior.candidates) == 0:  # the hybrid's fusion did not fuse either
                assert isinstance(r, NotLocalized) and r.reason.startswith("relformer: ")
                print(f"query {i}: {r.reason}")
                continue
            localized += 1
            assert isinstance(r, Localized) and r.method == "relformer"
            assert r.num_inliers == r.num_matches == 0 and r.geometric_reason == ""
            assert set(r.timings_ms) >= RELFORMER_TIMINGS
            assert not (GEOMETRY_TIMINGS | {"relative_geometry"}) & set(r.timings_ms)
            assert_spd(r.covariance)
            np.testing.assert_array_equal(r.candidates, prior.candidates)
            assert r.position_method == prior.position_method
    assert localized >= 2


def test_a_frame_that_does_not_verify_falls_back_to_both_pair_orders(room, mapped, hybrid):
    """The hybrid runs the swapped pass of symmetric inference only where Relformer's pose is
    the answer: with verification out of reach (min_inliers above any match count) a query
    gets relformer mode's symmetric fusion, while the same query's verified pose rested on the
    forward pass alone (its candidates are not the symmetric ones)."""
    with _mode(mapped, "relformer"):
        for i in QUERY_FRAMES:  # the first query whose symmetric candidates agree
            image = room.frame(1, i)[0]
            both = _localize(mapped, image, room.camera)
            if isinstance(both, Localized):
                break
    print(f"query {i}")
    before = mapped.cfg
    geometry = dataclasses.replace(before.geometry, min_inliers=10**6)
    mapped.cfg = dataclasses.replace(before, geometry=geometry)
    try:
        fallback = _localize(mapped, image, room.camera)
    finally:
        mapped.cfg = before
    verified = hybrid[i][0]
    assert isinstance(both, Localized) and isinstance(fallback, Localized)
    assert fallback.method == "relformer" and "< 1000000" in fallback.geometric_reason
    assert fallback.anchor_ids == both.anchor_ids == verified.anchor_ids
    np.testing.assert_allclose(fallback.candidates, both.candidates, atol=1e-9)
    np.testing.assert_allclose(fallback.world_from_cam, both.world_from_cam, atol=1e-9)
    assert verified.method == "absolute"
    assert np.abs(verified.candidates - both.candidates).max() > 1e-4


def test_one_thread_gives_the_two_threads_answer(room, mapped, hybrid):
    """``parallel_geometry: false`` runs the worker's part on the calling thread, in turn: the
    same arithmetic, so the same pose, covariance and method."""
    for i in QUERY_FRAMES[:2]:
        with _mode(mapped, "hybrid", parallel_geometry=False):
            r = _localize(mapped, room.frame(1, i)[0], room.camera)
        two = hybrid[i][0]
        assert r.method == two.method and r.num_inliers == two.num_inliers
        np.testing.assert_array_equal(r.world_from_cam, two.world_from_cam)
        np.testing.assert_array_equal(r.covariance, two.covariance)
        assert {"local_features", "matching", "geometric_wait"} <= set(r.timings_ms)
        # on one thread the stages are disjoint: each millisecond is booked once
        stages = sum(v for k, v in r.timings_ms.items() if k != "total")
        assert stages <= r.timings_ms["total"] + 1e-6
        assert r.timings_ms["backbone"] < r.timings_ms["total"] - r.timings_ms["local_features"]


def test_an_anchor_file_round_trips_features_depth_and_map_bit_exactly(room, mapped, tmp_path):
    path = mapped.save(tmp_path / "anchors.pt")
    loaded = shipped()
    with time_limit(LOAD_S):
        assert loaded.load(path) == len(mapped.buffer)
    before, after = list(mapped.anchors()), list(loaded.anchors())
    assert [a.id for a in after] == [a.id for a in before]
    assert loaded.buffer.next_id == mapped.buffer.next_id
    with_depth = 0
    for a, b in zip(before, after, strict=True):
        fa, fb = a.local_features, b.local_features
        assert fb.backend == fa.backend and fb.camera == fa.camera
        for name in ("keypoints", "descriptors"):
            x, y = getattr(fa, name), getattr(fb, name)
            assert y.dtype == x.dtype and np.array_equal(x, y)
        if a.depth_points is None:
            assert b.depth_points is None
        else:
            with_depth += 1
            assert np.isnan(a.depth_points).any()  # keypoints without depth stay NaN
            assert np.array_equal(a.depth_points, b.depth_points, equal_nan=True)
    assert with_depth == 1
    m, n = mapped.anchor_map, loaded.anchor_map
    assert loaded.geometric.map is n and m.ids == n.ids
    assert sorted(m.edges) == sorted(n.edges) and len(m.edges) > 0
    for key, pairs in m.edges.items():
        assert n.edges[key].dtype == pairs.dtype and np.array_equal(n.edges[key], pairs)
    for i in m.ids:
        assert np.array_equal(m.points(i), n.points(i), equal_nan=True)
        assert np.array_equal(m.sigmas(i), n.sigmas(i), equal_nan=True)
        assert n.view(i).features is loaded.buffer.get(i).local_features
    # the same answer, bit for bit
    rgb = room.frame(1, QUERY_FRAMES[1])[0]
    r1, r2 = _localize(mapped, rgb, room.camera), _localize(loaded, rgb, room.camera)
    assert r2.method == r1.method == "absolute" and r2.num_inliers == r1.num_inliers
    assert np.array_equal(r1.world_from_cam, r2.world_from_cam)
    assert np.array_equal(r1.covariance, r2.covariance)


def test_a_pose_prior_restricts_the_anchors_until_a_geometric_fix_releases_it(room, mapped):
    """A prior far from every anchor: nothing is searched, the frame is not localized and says
    so. A prior at the query's true place: only anchors within it are retrieved, the frame
    verifies geometrically and the prior is released (the next frame searches all anchors)."""
    i = QUERY_FRAMES[0]
    rgb, truth = room.frame(1, i)[0], room.sequences[1][i]
    anchor_positions = mapped.buffer.world_from_anchor[:, :3, 3]
    far = anchor_positions.max(0) + 50.0
    mapped.set_prior(PosePrior(far, np.eye(3) * 0.25, radius_m=2.0, gate_sigmas=3.0))
    try:
        assert mapped.prior_state().endswith(f"0 of {len(mapped.buffer)} anchors within it")
        refused = _localize(mapped, rgb, room.camera)
        assert isinstance(refused, NotLocalized)
        assert "no anchor within the initial pose prior" in refused.reason
        # admits the nearer half of the anchors (this room is small: all lie within 3 m)
        half = float(np.median(np.linalg.norm(anchor_positions - truth[:3, 3], axis=1)))
        near = PosePrior(truth[:3, 3], np.zeros((3, 3)), radius_m=half / 2, gate_sigmas=2.0)
        mapped.set_prior(near)
        admitted = set(mapped.buffer.stacked_ids[near.consistent(anchor_positions)].tolist())
        assert 0 < len(admitted) < len(mapped.buffer)
        fixed = _localize(mapped, rgb, room.camera)
        assert isinstance(fixed, Localized) and fixed.method == "absolute"
        assert set(fixed.anchor_ids) <= admitted
        assert mapped.prior_state().startswith(f"released by the absolute fix at {fixed.stamp_ns}")
        assert mapped._prior is None
    finally:
        mapped.set_prior(None)


def test_a_query_off_the_stream_neither_releases_the_prior_nor_starts_a_track(room, mapped):
    """``stream=False`` (the node's localize service): the same verified pose, but the prior
    stays and no tracking prior is kept; the stream's next frame then releases it."""
    i = QUERY_FRAMES[0]
    rgb, truth = room.frame(1, i)[0], room.sequences[1][i]
    prior = PosePrior(truth[:3, 3], np.eye(3) * 0.25, radius_m=3.0, gate_sigmas=3.0)
    mapped.set_prior(prior)
    try:
        before = mapped.prior_state()
        with time_limit(LOCALIZE_S):
            side = mapped.localize(rgb, room.camera, 10**9, stream=False)
        assert isinstance(side, Localized) and side.method == "absolute"
        assert mapped.prior_state() == before and mapped._fix is None
        with time_limit(LOCALIZE_S):
            fixed = mapped.localize(rgb, room.camera, 10**9)
        np.testing.assert_array_equal(fixed.world_from_cam, side.world_from_cam)
        assert mapped.prior_state().startswith("released by the absolute fix")
        assert mapped._fix is not None  # a stamped stream frame starts a track
    finally:
        mapped.set_prior(None)
        mapped._fix = None  # the module's other tests localize untracked


def test_a_pose_prior_must_be_finite_and_positive():
    with pytest.raises(ValueError, match="3 finite numbers"):
        PosePrior(np.array([0.0, np.nan, 0.0]), np.eye(3), 1.0, 3.0)
    with pytest.raises(ValueError, match="positive semi-definite"):
        PosePrior(np.zeros(3), -np.eye(3), 1.0, 3.0)
    with pytest.raises(ValueError, match="positive"):
        PosePrior(np.zeros(3), np.eye(3), 0.0, 3.0)
    prior = PosePrior(np.zeros(3), np.zeros((3, 3)), radius_m=1.0, gate_sigmas=2.0)
    assert prior.consistent(np.array([[1.9, 0, 0], [2.1, 0, 0]])).tolist() == [True, False]


def test_the_gross_error_gate_catches_a_confident_prior_that_geometry_contradicts(
    room, mapped, hybrid, monkeypatch
):
    """A planted prior turned 60° in yaw with a 2° / 5 cm σ: the absolute pose verifies on its
    own evidence but not against it, so the frame is refused (``conflict: refuse``) or gets the
    prior with a covariance that covers the geometric pose (``inflate``), never the planted
    prior at its own tight σ."""
    i = QUERY_FRAMES[1]
    rgb, truth = room.frame(1, i)[0], hybrid[i][1]
    real = mapped._relformer

    def planted(*args):
        fused, forward = real(*args)
        assert not isinstance(fused, str)
        turn = np.asarray(axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(60.0)])))
        pose = fused.world_from_cam.copy()
        pose[:3, :3] = turn @ pose[:3, :3]
        cov = np.diag([0.05**2] * 3 + [np.radians(2.0) ** 2] * 3)
        planted = dataclasses.replace(
            fused, world_from_cam=pose, covariance=cov, gate_covariance=cov
        )
        return planted, forward

    monkeypatch.setattr(mapped, "_relformer", planted)
    before = mapped.cfg
    try:
        for conflict in ("refuse", "inflate"):
            geo = dataclasses.replace(before.geometry, conflict=conflict)
            mapped.cfg = dataclasses.replace(before, geometry=geo)
            r = _localize(mapped, rgb, room.camera)
            print(f"{conflict}: {getattr(r, 'reason', '')} {getattr(r, 'geometric_reason', '')}")
            if conflict == "refuse":
                assert isinstance(r, NotLocalized)
                assert r.reason.startswith("geometry and Relformer disagree")
                assert "from the Relformer prior" in r.reason
            else:
                assert isinstance(r, Localized) and r.method == "relformer"
                assert "from the Relformer prior" in r.geometric_reason
                # the truth (next to the geometric pose) is inside the stated 99.9 % ellipsoid
                assert mahalanobis(r.world_from_cam, r.covariance, truth) < CHI2_6DOF_999
    finally:
        mapped.cfg = before


def test_the_generalized_relative_pose_runs_only_when_asked(room, mapped):
    """A view turned away from the anchors has too few 2D-3D inliers: by default (off) the
    relative pose is not tried and the reason says so; with ``relative_pose`` the stage goes on
    to it (here it stops there: Relformer's candidates disagree, so there is no prior to check
    a relative pose against) and verifies no wrong pose."""
    gt = room.sequences[1][QUERY_FRAMES[3]]
    image = room.view(look_at(gt[:3, 3], -gt[:3, 2]), 0)[0]

    def why(r) -> str:
        return r.reason if isinstance(r, NotLocalized) else r.geometric_reason

    assert mapped.cfg.geometry.relative_pose is False
    off = _localize(mapped, image, room.camera)
    assert "relative: off (geometry.relative_pose)" in why(off), why(off)
    assert "relative_geometry" not in off.timings_ms
    before = mapped.cfg
    mapped.cfg = dataclasses.replace(
        before, geometry=dataclasses.replace(before.geometry, relative_pose=True)
    )
    try:
        on = _localize(mapped, image, room.camera)
    finally:
        mapped.cfg = before
    print(f"relative off: {why(off)}\nrelative on: {why(on)}")
    assert "relative: off" not in why(on) and "; relative: no Relformer prior" in why(on)
    assert not (isinstance(on, Localized) and on.method == "relative")
