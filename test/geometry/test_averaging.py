"""Properties of candidate fusion: chordal and robust means, least-squares ray intersection."""

import math

import numpy as np
import pytest
import torch

from relformer_ros.geometry import (
    RayIntersection,
    axis_angle_to_matrix,
    chordal_mean_rotation,
    intersect_rays,
    is_rotation_matrix,
    quat_to_matrix,
    robust_mean_position,
    robust_mean_rotation,
    rotation_error_deg,
)


def _noisy_around(rng, R0, n, sigma_deg):
    noise = axis_angle_to_matrix(rng.normal(scale=math.radians(sigma_deg), size=(n, 3)))
    return R0 @ noise


def _far_from(rng, R0, n, min_deg):
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(rng.uniform(min_deg, 180.0, size=(n, 1)))
    return R0 @ axis_angle_to_matrix(axes * angles)


# -- chordal mean ---------------------------------------------------------------------------------


def test_chordal_mean_of_noisy_samples_recovers_the_centre():
    rng = np.random.default_rng(0)
    R0 = quat_to_matrix(rng.normal(size=4))
    R = chordal_mean_rotation(_noisy_around(rng, R0, 200, sigma_deg=5.0))
    assert bool(is_rotation_matrix(R, atol=1e-12))
    assert rotation_error_deg(R, R0) < 1.0


def test_chordal_mean_of_one_or_identical_rotations_is_that_rotation():
    R0 = quat_to_matrix(np.random.default_rng(1).normal(size=4))
    np.testing.assert_allclose(chordal_mean_rotation(R0[None]), R0, atol=1e-12)
    np.testing.assert_allclose(chordal_mean_rotation(np.stack([R0] * 5)), R0, atol=1e-12)


def test_chordal_mean_of_two_rotations_is_the_geodesic_midpoint():
    a = axis_angle_to_matrix(np.array([0.0, 0.0, 0.2]))
    b = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]))
    mid = axis_angle_to_matrix(np.array([0.0, 0.0, 0.6]))
    np.testing.assert_allclose(chordal_mean_rotation(np.stack([a, b])), mid, atol=1e-12)


def test_chordal_mean_weights():
    rng = np.random.default_rng(2)
    Rs = quat_to_matrix(rng.normal(size=(3, 4)))
    np.testing.assert_allclose(
        chordal_mean_rotation(Rs, weights=[0.0, 1.0, 0.0]), Rs[1], atol=1e-12
    )
    np.testing.assert_allclose(
        chordal_mean_rotation(Rs, weights=[2.0, 2.0, 2.0]), chordal_mean_rotation(Rs), atol=1e-12
    )


def test_chordal_mean_accepts_torch_and_returns_numpy():
    Rs = torch.tensor(quat_to_matrix(np.random.default_rng(3).normal(size=(4, 4))))
    assert isinstance(chordal_mean_rotation(Rs.requires_grad_()), np.ndarray)


@pytest.mark.parametrize(
    ("Rs", "weights", "match"),
    [
        (np.zeros((0, 3, 3)), None, "Rs must have shape"),
        (np.eye(3), None, "Rs must have shape"),
        (np.stack([np.eye(3)] * 2), [1.0], "weights must have shape"),
        (np.stack([np.eye(3)] * 2), [1.0, -1.0], "non-negative"),
        (np.stack([np.eye(3)] * 2), [0.0, 0.0], "positive sum"),
        (np.full((2, 3, 3), np.nan), None, "non-finite"),
    ],
)
def test_bad_rotation_inputs_raise(Rs, weights, match):
    for fn in (chordal_mean_rotation, robust_mean_rotation):
        with pytest.raises(ValueError, match=match):
            fn(Rs, weights)


# -- robust rotation mean -------------------------------------------------------------------------


def test_robust_mean_rotation_rejects_30_percent_gross_outliers():
    rng = np.random.default_rng(4)
    R0 = quat_to_matrix(rng.normal(size=4))
    Rs = np.concatenate([_noisy_around(rng, R0, 14, 2.0), _far_from(rng, R0, 6, 60.0)])
    order = rng.permutation(len(Rs))
    R, inliers = robust_mean_rotation(Rs[order])
    assert rotation_error_deg(R, R0) < 1.5
    np.testing.assert_array_equal(inliers, order < 14)
    assert rotation_error_deg(chordal_mean_rotation(Rs), R0) > rotation_error_deg(R, R0)


def test_robust_mean_rotation_is_not_captured_by_a_consistent_outlier_cluster():
    rng = np.random.default_rng(5)
    R0 = quat_to_matrix(rng.normal(size=4))
    wrong = R0 @ axis_angle_to_matrix(np.array([0.0, math.radians(90.0), 0.0]))
    Rs = np.concatenate([_noisy_around(rng, R0, 7, 2.0), _noisy_around(rng, wrong, 3, 2.0)])
    R, inliers = robust_mean_rotation(Rs)
    assert rotation_error_deg(R, R0) < 2.0
    np.testing.assert_array_equal(inliers, np.arange(10) < 7)


def test_robust_mean_rotation_keeps_at_least_one_inlier():
    rng = np.random.default_rng(6)
    Rs = quat_to_matrix(rng.normal(size=(5, 4)))
    R, inliers = robust_mean_rotation(Rs, threshold_deg=0.0)
    assert inliers.sum() == 1
    np.testing.assert_allclose(R, Rs[inliers][0], atol=1e-12)


def test_robust_mean_rotation_with_weights_and_zero_weight_inliers():
    rng = np.random.default_rng(7)
    R0 = quat_to_matrix(rng.normal(size=4))
    Rs = _noisy_around(rng, R0, 6, 1.0)
    R, inliers = robust_mean_rotation(Rs, weights=[1, 1, 1, 0, 0, 0])
    assert inliers.all()
    np.testing.assert_allclose(R, chordal_mean_rotation(Rs[:3]), atol=1e-12)


# -- robust position mean -------------------------------------------------------------------------


def test_robust_mean_position_rejects_30_percent_gross_outliers():
    rng = np.random.default_rng(8)
    t0 = rng.normal(size=3)
    inlying = t0 + rng.normal(scale=0.05, size=(14, 3))
    directions = rng.normal(size=(6, 3))
    outlying = t0 + 5.0 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    order = rng.permutation(20)
    t, inliers = robust_mean_position(np.concatenate([inlying, outlying])[order], threshold_m=0.5)
    assert np.linalg.norm(t - t0) < 0.05
    np.testing.assert_array_equal(inliers, order < 14)
    np.testing.assert_allclose(t, inlying.mean(axis=0), atol=1e-12)


def test_robust_mean_position_keeps_at_least_one_inlier_and_accepts_weights():
    ts = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0]])
    t, inliers = robust_mean_position(ts, threshold_m=0.1)
    assert inliers.sum() == 1
    t, inliers = robust_mean_position(ts, weights=[0.0, 1.0, 0.0], threshold_m=100.0)
    assert inliers.all()
    np.testing.assert_allclose(t, ts[1])
    with pytest.raises(ValueError, match="ts must have shape"):
        robust_mean_position(np.zeros((2, 2)))


# -- ray intersection -----------------------------------------------------------------------------


def test_intersect_rays_recovers_a_known_point():
    rng = np.random.default_rng(9)
    point = rng.normal(size=3)
    origins = rng.normal(scale=3.0, size=(6, 3))
    directions = (point - origins) * rng.uniform(0.1, 5.0, size=(6, 1))  # any length
    out = intersect_rays(origins, directions)
    assert isinstance(out, RayIntersection)
    np.testing.assert_allclose(out.point, point, atol=1e-12)
    np.testing.assert_allclose(out.residuals, 0, atol=1e-12)
    assert 1 <= out.condition < 100
    p, condition = out  # tuple-style callers
    assert condition == out.condition
    np.testing.assert_array_equal(p, out.point)


def test_intersect_rays_lines_are_unbounded_in_both_directions():
    origins = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    directions = np.array([[1.0, 0, 0], [0, -1.0, 0]])  # both point away from the origin
    np.testing.assert_allclose(intersect_rays(origins, directions).point, 0, atol=1e-15)


def test_intersect_rays_least_squares_with_noise_and_weights():
    rng = np.random.default_rng(10)
    point = np.array([1.0, 2.0, 3.0])
    origins = rng.normal(scale=3.0, size=(20, 3))
    directions = point + rng.normal(scale=0.01, size=(20, 3)) - origins
    weights = rng.uniform(0.5, 1.0, size=20)
    out = intersect_rays(origins, directions, weights=weights)
    assert np.linalg.norm(out.point - point) < 0.02
    assert (out.residuals > 0).all()
    # translating every line translates the solution
    shift = np.array([0.3, -0.2, 0.1])
    moved = intersect_rays(origins + shift, directions, weights=weights)
    np.testing.assert_allclose(moved.point, out.point + shift, atol=1e-12)
    # the solution minimises the weighted squared distances: any nudge increases the cost
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    cost = weights @ out.residuals**2
    for nudge in np.concatenate([1e-3 * np.eye(3), -1e-3 * np.eye(3)]):
        q = out.point + nudge
        off = (q - origins) - np.einsum("ni,ni->n", q - origins, d)[:, None] * d
        assert weights @ np.sum(off**2, axis=1) > cost


def test_intersect_rays_condition_flags_parallel_and_single_rays():
    origins = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    parallel = np.array([[0.0, 0, 1.0]] * 3)
    assert intersect_rays(origins, parallel).condition == math.inf
    assert intersect_rays(origins[:1], parallel[:1]).condition == math.inf
    nearly = parallel + np.array([[0.0, 0, 0], [1e-4, 0, 0], [0, 1e-4, 0]])
    assert 1e6 < intersect_rays(origins, nearly).condition < math.inf
    # a ray with zero weight does not count
    crossing = np.array([[0.0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0]])
    assert intersect_rays(origins, crossing, weights=[1.0, 0.0, 1.0]).condition < 100
    assert intersect_rays(origins[:2], crossing[:2], weights=[1.0, 0.0]).condition == math.inf


def test_intersect_rays_bad_inputs_raise():
    with pytest.raises(ValueError, match="same shape"):
        intersect_rays(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="non-zero"):
        intersect_rays(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="directions must have shape"):
        intersect_rays(np.zeros((2, 3)), np.ones((2, 2)))
