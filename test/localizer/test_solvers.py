"""Properties of the PoseLib adapter: absolute and generalized relative poses, guards, priors."""

import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from relformer_ros.geometry.triangulation import project, projection_matrix
from relformer_ros.localizer.geometric import solvers
from relformer_ros.localizer.geometric.solvers import (
    RansacBounds,
    absolute_pose,
    generalized_relative_pose,
)

CAMERA = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
ABSOLUTE = RansacBounds(4.0, 100, 2000)
RELATIVE = RansacBounds(2.0, 100, 2000)


def _pose(rotvec, centre):
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(np.asarray(rotvec, float))
    T[:3, 3] = centre
    return T


def _seen(rng, world_from_cam, n, depth=(4.0, 6.0)):
    """(pixels (n, 2), world points (n, 3)) of ``n`` points spread over the camera's image."""
    uv = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(n, 2))
    d = rng.uniform(*depth, n)
    cam = np.column_stack([(uv - [320.0, 240.0]) / 500.0 * d[:, None], d])
    return uv, cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def _errors(T_est, T_true):
    """(position error m, rotation error deg)."""
    dr = matrix_to_axis_angle(T_est[:3, :3] @ T_true[:3, :3].T)
    return np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]), np.degrees(np.linalg.norm(dr))


def _with_outliers(rng, uv, share):
    """``uv`` + 1 px noise, a ``share`` of it replaced by uniform pixels; (pixels, outlier mask)."""
    noisy = uv + rng.normal(size=uv.shape)
    out = rng.random(len(uv)) < share
    noisy[out] = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(int(out.sum()), 2))
    return noisy, out


def _rig(rng, n_anchors=3, n_points=40):
    """A query pose and anchors near it, each seeing its own points: (query world_from_cam,
    anchor poses, anchor pixels, query pixels)."""
    T_q = _pose(rng.normal(scale=0.2, size=3), rng.normal(size=3))
    anchors, anchor_uv, query_uv = [], [], []
    for _ in range(n_anchors):
        T_a = T_q @ _pose(rng.normal(scale=0.1, size=3), rng.normal(scale=0.5, size=3))
        uv_a, X = _seen(rng, T_a, n_points)
        uv_q, depth = project(projection_matrix(CAMERA.K, T_q), X)
        assert (depth > 0).all()
        anchors.append(T_a)
        anchor_uv.append(uv_a)
        query_uv.append(uv_q)
    return T_q, anchors, anchor_uv, query_uv


@pytest.mark.parametrize("seed", range(3))
def test_absolute_pose_is_exact_on_noise_free_data(seed):
    rng = np.random.default_rng(seed)
    T = _pose(rng.normal(scale=0.3, size=3), rng.normal(size=3))
    uv, X = _seen(rng, T, 200)
    est = absolute_pose(uv, X, CAMERA, ABSOLUTE)
    assert est is not None and est.inliers.all() and est.inliers.shape == (200,)
    np.testing.assert_allclose(est.world_from_cam, T, atol=1e-9)
    np.testing.assert_array_equal(est.world_from_cam[3], [0.0, 0.0, 0.0, 1.0])
    assert 1 <= est.iterations <= ABSOLUTE.max_iterations


@pytest.mark.parametrize("seed", range(5))
def test_absolute_pose_with_noise_and_outliers(seed):
    # 200 matches at depth 4–6 m (f = 500 px), 1 px noise on the inliers, 30 % of the matches
    # replaced by uniform pixels. Measured over seeds 0–4: 4.9–10.5 mm and 0.03–0.13°, every
    # outlier flagged and every inlier kept; the bounds leave a factor of about two.
    rng = np.random.default_rng(seed)
    T = _pose(rng.normal(scale=0.3, size=3), rng.normal(size=3))
    uv, X = _seen(rng, T, 200)
    noisy, out = _with_outliers(rng, uv, 0.3)
    est = absolute_pose(noisy, X, CAMERA, ABSOLUTE)
    assert est is not None
    pos, rot = _errors(est.world_from_cam, T)
    assert pos < 0.02 and rot < 0.25
    assert (~est.inliers[out]).mean() >= 0.95
    assert est.inliers[~out].mean() >= 0.95


def test_absolute_pose_needs_four_matches():
    rng = np.random.default_rng(10)
    T = _pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    uv, X = _seen(rng, T, 10)
    for n in range(4):
        assert absolute_pose(uv[:n], X[:n], CAMERA, ABSOLUTE) is None
    assert absolute_pose(uv, X[:9], CAMERA, ABSOLUTE) is None  # mismatched lengths
    assert absolute_pose(uv[:4], X[:4], CAMERA, ABSOLUTE) is not None


def test_absolute_pose_takes_the_prior_as_a_hypothesis():
    # With a single RANSAC iteration every run misses (measured: 0 of 10 within 3 cm); a prior
    # 1 mm / 0.06° off the truth is scored as a hypothesis and refined, so every run recovers
    # the pose (measured: at most 15.6 mm / 0.15° off).
    one = RansacBounds(4.0, 1, 1)
    hit, hit_prior = 0, 0
    for seed in range(10):
        rng = np.random.default_rng(20 + seed)
        T = _pose(rng.normal(scale=0.3, size=3), rng.normal(size=3))
        uv, X = _seen(rng, T, 200)
        noisy, _ = _with_outliers(rng, uv, 0.3)
        est = absolute_pose(noisy, X, CAMERA, one)
        hit += est is not None and _errors(est.world_from_cam, T)[0] < 0.03
        prior = T @ _pose([1e-3, 0.0, 0.0], [5e-3, 0.0, 0.0])
        est = absolute_pose(noisy, X, CAMERA, one, prior_world_from_cam=prior)
        assert est is not None
        pos, rot = _errors(est.world_from_cam, T)
        assert pos < 0.03 and rot < 0.3
        hit_prior += 1
    assert hit < hit_prior


@pytest.mark.parametrize("seed", range(3))
def test_generalized_relative_pose_is_exact_on_noise_free_data(seed):
    rng = np.random.default_rng(30 + seed)
    T_q, anchors, anchor_uv, query_uv = _rig(rng)
    est = generalized_relative_pose(anchors, [CAMERA] * 3, anchor_uv, query_uv, CAMERA, RELATIVE)
    assert est is not None and est.inliers.shape == (120,) and est.inliers.all()
    np.testing.assert_allclose(est.world_from_cam, T_q, atol=1e-9)


def test_generalized_relative_pose_with_noise_and_a_prior():
    # 1 px noise, 40 % outliers per set, 3 sets of 40 (seed 40). A 1-iteration RANSAC alone
    # ends 3.7 m off; with the prior (1 mm / 0.06° off) taken as a hypothesis it ends 11 mm /
    # 0.12° off. The full RANSAC without a prior: 14 mm / 0.19°.
    rng = np.random.default_rng(40)
    T_q, anchors, anchor_uv, query_uv = _rig(rng)
    noisy = [_with_outliers(rng, q, 0.4)[0] for q in query_uv]
    prior = T_q @ _pose([1e-3, 0.0, 0.0], [5e-3, 0.0, 0.0])
    cams, one = [CAMERA] * 3, RansacBounds(2.0, 1, 1)
    alone = generalized_relative_pose(anchors, cams, anchor_uv, noisy, CAMERA, one)
    assert alone is None or _errors(alone.world_from_cam, T_q)[0] > 0.1
    est = generalized_relative_pose(
        anchors, cams, anchor_uv, noisy, CAMERA, one, prior_world_from_cam=prior
    )
    assert est is not None
    pos, rot = _errors(est.world_from_cam, T_q)
    assert pos < 0.025 and rot < 0.25
    est = generalized_relative_pose(anchors, cams, anchor_uv, noisy, CAMERA, RELATIVE)
    assert est is not None
    pos, rot = _errors(est.world_from_cam, T_q)
    assert pos < 0.05 and rot < 0.5


def test_generalized_relative_pose_drops_small_sets(monkeypatch):
    rng = np.random.default_rng(50)
    T_q, anchors, anchor_uv, query_uv = _rig(rng)
    anchor_uv[1], query_uv[1] = anchor_uv[1][:4], query_uv[1][:4]  # dropped: < 5 matches
    est = generalized_relative_pose(anchors, [CAMERA] * 3, anchor_uv, query_uv, CAMERA, RELATIVE)
    assert est is not None and est.inliers.shape == (80,)  # the kept sets' masks, in order
    np.testing.assert_allclose(est.world_from_cam, T_q, atol=1e-9)

    # PoseLib never returns on a single set or on sets of < 5: the adapter must not call it
    def hang(*args, **kwargs):
        raise AssertionError("PoseLib called on a set it would loop on")

    monkeypatch.setattr(solvers.poselib, "estimate_generalized_relative_pose", hang)
    cams = [CAMERA] * 3
    assert (
        generalized_relative_pose(
            anchors[:1], cams[:1], anchor_uv[:1], query_uv[:1], CAMERA, RELATIVE
        )
        is None
    )
    small = [q[:4] for q in query_uv]
    assert generalized_relative_pose(anchors, cams, anchor_uv, small, CAMERA, RELATIVE) is None
    one_big = [query_uv[0], query_uv[1], query_uv[2][:4]]  # set 1 is already < 5
    assert generalized_relative_pose(anchors, cams, anchor_uv, one_big, CAMERA, RELATIVE) is None
    assert generalized_relative_pose([], [], [], [], CAMERA, RELATIVE) is None


@pytest.mark.parametrize("seed", range(3))
def test_rival_inliers_finds_a_second_pose_of_the_needed_share_and_not_a_weaker_one(
    seed, monkeypatch
):
    """Matches made by two poses 10° apart (a repeated pattern's two readings): among the
    outliers of the stronger pose (120 inliers) RANSAC finds the other (70 of them); pure
    noise gives no rival of half the inliers; too few matches to reach ``needed`` give 0, and
    the bounded RANSAC runs no more iterations than it needs."""
    rng = np.random.default_rng(seed)
    T = _pose(rng.normal(scale=0.3, size=3), rng.normal(size=3))
    other = T @ _pose([0.0, np.radians(10.0), 0.0], [0.3, 0.0, 0.0])
    uv_a, X_a = _seen(rng, T, 120)
    uv_b, X_b = _seen(rng, other, 70)
    uv = np.concatenate([uv_a, uv_b]) + rng.normal(scale=0.5, size=(190, 2))
    X = np.concatenate([X_a, X_b])
    first = absolute_pose(uv, X, CAMERA, ABSOLUTE)
    assert first is not None and first.inliers[:120].all() and first.inliers.sum() < 125
    rest = ~first.inliers
    needed = 60  # half the first pose's inliers
    assert solvers.rival_inliers(uv[rest], X[rest], CAMERA, ABSOLUTE, needed) >= 65
    noise = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(int(rest.sum()), 2))
    assert solvers.rival_inliers(noise, X[rest], CAMERA, ABSOLUTE, needed) < needed
    few = np.flatnonzero(rest)[: needed - 1]
    assert solvers.rival_inliers(uv[few], X[few], CAMERA, ABSOLUTE, needed) == 0
    seen = []
    absolute = solvers.absolute_pose

    def counted(*args):
        est = absolute(*args)
        seen.append(args[3].max_iterations)
        return est

    monkeypatch.setattr(solvers, "absolute_pose", counted)  # the real one, its bounds seen
    solvers.rival_inliers(noise, X[rest], CAMERA, ABSOLUTE, needed)
    # 60 of ~70 matches: a handful of P3P samples find such a pose with 99 % probability
    assert seen == [int(np.ceil(np.log(0.01) / np.log1p(-((needed / rest.sum()) ** 3))))]
    assert seen[0] < 10


def test_a_rival_that_needs_every_match_runs_one_sample_without_a_warning():
    """needed == N: log1p(-1) divided by zero (a RuntimeWarning in every node's log) before
    the clip made it one iteration."""
    import warnings

    rng = np.random.default_rng(5)
    uv, X = _seen(rng, _pose(rng.normal(scale=0.3, size=3), rng.normal(size=3)), 12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert solvers.rival_inliers(uv, X, CAMERA, ABSOLUTE, 12) >= 0
