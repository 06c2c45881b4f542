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
    project_to_so3,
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


def test_chordal_mean_takes_torch_and_returns_differentiable_torch():
    Rs = quat_to_matrix(np.random.default_rng(3).normal(size=(4, 4)))
    out = chordal_mean_rotation(torch.tensor(Rs, requires_grad=True))
    assert isinstance(out, torch.Tensor)
    assert out.requires_grad
    np.testing.assert_allclose(out.detach().numpy(), chordal_mean_rotation(Rs), atol=1e-12)


def test_chordal_mean_gradient_is_finite_for_one_or_identical_rotations():
    # sum_i w_i R_i = c R has three equal singular values; autograd through an SVD gives NaN
    R0 = quat_to_matrix(np.random.default_rng(12).normal(size=4))
    for Rs in (R0[None], np.stack([R0] * 3)):
        Rs = torch.tensor(Rs, requires_grad=True)
        chordal_mean_rotation(Rs)[0, 1].backward()
        assert torch.isfinite(Rs.grad).all()
        assert Rs.grad.abs().max() > 0


def _svd_projection(M: torch.Tensor) -> torch.Tensor:
    # The textbook projection, differentiated by autograd through torch.linalg.svd.
    U, _, Vh = torch.linalg.svd(M)
    det = torch.linalg.det(U @ Vh).detach()
    ones = torch.ones_like(det)
    return (U * torch.stack((ones, ones, det), -1)[..., None, :]) @ Vh


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_nearest_rotation_gradient_matches_autograd_through_the_svd(sign):
    # generic matrices (distinct singular values), with and without a reflection to undo
    M = np.random.default_rng(22).normal(size=(4, 3, 3))
    M[:, 0] *= sign * np.sign(np.linalg.det(M))[:, None]
    assert (sign * np.linalg.det(M) > 0).all()
    M = torch.tensor(M, requires_grad=True)
    assert torch.autograd.gradcheck(project_to_so3, (M,))
    probe = torch.from_numpy(np.random.default_rng(23).normal(size=(4, 3, 3)))
    ours = torch.autograd.grad((project_to_so3(M) * probe).sum(), M)[0]
    reference = torch.autograd.grad((_svd_projection(M) * probe).sum(), M)[0]
    np.testing.assert_allclose(ours.numpy(), reference.numpy(), atol=1e-10)
    np.testing.assert_allclose(
        project_to_so3(M).detach().numpy(), _svd_projection(M).detach().numpy(), atol=1e-14
    )


def test_chordal_mean_keeps_the_rotation_dtype_and_follows_torch_weights():
    Rs = quat_to_matrix(np.random.default_rng(13).normal(size=(3, 4))).astype(np.float32)
    assert chordal_mean_rotation(Rs, [1.0, 2.0, 3.0]).dtype == np.float32
    out = chordal_mean_rotation(Rs, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    assert isinstance(out, torch.Tensor)
    assert out.dtype == torch.float32


def test_chordal_mean_is_batched_with_broadcast_weights():
    rng = np.random.default_rng(14)
    Rs = quat_to_matrix(rng.normal(size=(2, 3, 4, 4)))
    w = rng.uniform(0.1, 1.0, size=4)
    out = chordal_mean_rotation(Rs, w)
    assert out.shape == (2, 3, 3, 3)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(out[i, j], chordal_mean_rotation(Rs[i, j], w), atol=1e-12)
    with pytest.raises(ValueError, match="batch dimensions do not broadcast"):
        chordal_mean_rotation(Rs, rng.uniform(size=(4, 4)))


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


def test_robust_mean_rotation_in_torch_matches_numpy_and_differentiates_only_inliers():
    rng = np.random.default_rng(15)
    R0 = quat_to_matrix(rng.normal(size=4))
    Rs = np.concatenate([_noisy_around(rng, R0, 5, 2.0), _far_from(rng, R0, 2, 60.0)])
    w = rng.uniform(0.5, 1.0, size=7)
    R_np, inliers_np = robust_mean_rotation(Rs, w)
    Rs_t = torch.tensor(Rs, requires_grad=True)
    w_t = torch.tensor(w, requires_grad=True)
    R_t, inliers_t = robust_mean_rotation(Rs_t, w_t)
    assert inliers_t.dtype == torch.bool
    np.testing.assert_array_equal(inliers_t.numpy(), inliers_np)
    np.testing.assert_array_equal(R_t.detach().numpy(), R_np)  # the same numpy solve
    (R_t * torch.from_numpy(rng.normal(size=(3, 3)))).sum().backward()
    outliers = ~inliers_np
    assert outliers.sum() == 2
    assert (Rs_t.grad[torch.from_numpy(outliers)] == 0).all()
    assert (w_t.grad[torch.from_numpy(outliers)] == 0).all()
    assert (Rs_t.grad[torch.from_numpy(inliers_np)].abs().amax(dim=(-1, -2)) > 0).all()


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


def test_robust_mean_position_in_torch_is_the_weighted_mean_of_the_inliers():
    ts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [5.0, 5.0, 5.0]])
    w = torch.tensor([1.0, 2.0, 1.0, 1.0], dtype=torch.float64, requires_grad=True)
    ts_t = torch.tensor(ts, requires_grad=True)
    t, inliers = robust_mean_position(ts_t, w)
    np.testing.assert_array_equal(inliers.numpy(), [True, True, True, False])
    np.testing.assert_allclose(t.detach().numpy(), [0.05, 0.025, 0], atol=1e-15)
    t[0].backward()
    np.testing.assert_allclose(ts_t.grad[:, 0].numpy(), [0.25, 0.5, 0.25, 0], atol=1e-15)
    np.testing.assert_allclose(w.grad.numpy(), [-0.05 / 4, 0.05 / 4, -0.05 / 4, 0], atol=1e-15)


def test_robust_means_are_batched_with_per_element_inlier_sets():
    rng = np.random.default_rng(16)
    R0 = quat_to_matrix(rng.normal(size=(2, 4)))
    Rs = np.stack(
        [
            np.concatenate([_noisy_around(rng, R0[0], 5, 2.0), _far_from(rng, R0[0], 1, 60.0)]),
            np.concatenate([_far_from(rng, R0[1], 2, 60.0), _noisy_around(rng, R0[1], 4, 2.0)]),
        ]
    )
    R, inliers = robust_mean_rotation(Rs)
    np.testing.assert_array_equal(inliers, [[1, 1, 1, 1, 1, 0], [0, 0, 1, 1, 1, 1]])
    for b in range(2):
        np.testing.assert_allclose(R[b], robust_mean_rotation(Rs[b])[0], atol=0)
        assert rotation_error_deg(R[b], R0[b]) < 2.0
    ts = np.stack([np.zeros((3, 3)), np.array([[0.0, 0, 0], [0, 0, 0.1], [9.0, 0, 0]])])
    t, inliers = robust_mean_position(ts, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(inliers, [[1, 1, 1], [1, 1, 0]])
    np.testing.assert_allclose(t, [[0, 0, 0], [0, 0, 0.05]], atol=1e-15)


# -- invariances ----------------------------------------------------------------------------------


@pytest.mark.parametrize("side", ["left", "right"])
def test_rotation_means_commute_with_a_fixed_rotation(side):
    rng = np.random.default_rng(17)
    R0 = quat_to_matrix(rng.normal(size=4))
    Rs = np.concatenate([_noisy_around(rng, R0, 7, 3.0), _far_from(rng, R0, 3, 60.0)])
    w = rng.uniform(0.5, 2.0, size=10)
    G = quat_to_matrix(rng.normal(size=(4, 1, 4)))  # four fixed rotations, batched

    def apply(R):
        return G @ R if side == "left" else R @ G

    moved = apply(Rs)  # (4, 10, 3, 3)
    expected = apply(chordal_mean_rotation(Rs, w)[None])[:, 0]
    np.testing.assert_allclose(chordal_mean_rotation(moved, w), expected, atol=1e-12)
    R, inliers = robust_mean_rotation(Rs, w)
    assert inliers.sum() == 7
    R_moved, inliers_moved = robust_mean_rotation(moved, w)
    np.testing.assert_array_equal(inliers_moved, np.broadcast_to(inliers, (4, 10)))
    np.testing.assert_allclose(R_moved, apply(R[None])[:, 0], atol=1e-12)


def test_chordal_mean_is_invariant_to_the_order_of_the_candidates():
    rng = np.random.default_rng(18)
    Rs = _noisy_around(rng, quat_to_matrix(rng.normal(size=4)), 8, 40.0)
    w = rng.uniform(0.1, 1.0, size=8)
    order = rng.permutation(8)
    np.testing.assert_allclose(
        chordal_mean_rotation(Rs[order], w[order]), chordal_mean_rotation(Rs, w), atol=1e-14
    )


def _rays_through(rng, point, n, noise=0.0):
    origins = rng.normal(scale=3.0, size=(n, 3))
    directions = point + rng.normal(scale=noise, size=(n, 3)) - origins
    return origins, directions


def test_intersect_rays_is_invariant_to_the_order_of_the_rays():
    rng = np.random.default_rng(19)
    origins, directions = _rays_through(rng, rng.normal(size=3), 7, noise=0.1)
    w = rng.uniform(0.1, 1.0, size=7)
    order = rng.permutation(7)
    out = intersect_rays(origins, directions, w)
    permuted = intersect_rays(origins[order], directions[order], w[order])
    np.testing.assert_allclose(permuted.point, out.point, atol=1e-12)
    assert permuted.condition == pytest.approx(out.condition, rel=1e-12)
    np.testing.assert_allclose(permuted.residuals, out.residuals[order], atol=1e-12)


@pytest.mark.parametrize("spread", [1.0, 1e-3])  # well and badly conditioned
def test_intersect_rays_moves_with_a_rigid_motion_and_keeps_its_condition(spread):
    rng = np.random.default_rng(20)
    point = rng.normal(size=3)
    axis = rng.normal(size=3)
    origins = point + np.outer(rng.uniform(2.0, 5.0, size=6), axis)
    origins += rng.normal(scale=spread, size=origins.shape)  # rays fan out by about `spread`
    directions = point + rng.normal(scale=0.05 * spread, size=(6, 3)) - origins
    w = rng.uniform(0.5, 1.0, size=6)
    out = intersect_rays(origins, directions, w)
    Q = quat_to_matrix(rng.normal(size=4))
    shift = rng.normal(scale=10.0, size=3)
    scale = rng.choice([-1.0, 1.0], size=(6, 1)) * rng.uniform(0.1, 10.0, size=(6, 1))
    moved = intersect_rays(origins @ Q.T + shift, scale * directions @ Q.T, w)
    np.testing.assert_allclose(moved.point, Q @ out.point + shift, atol=1e-9 / spread)
    assert moved.condition == pytest.approx(out.condition, rel=1e-6)
    np.testing.assert_allclose(moved.residuals, out.residuals, atol=1e-9 / spread)
    assert (out.condition > 1e4) == (spread < 1.0)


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


def test_intersect_rays_condition_of_two_crossing_rays_is_known():
    # A = 2I - d1 d1ᵀ - d2 d2ᵀ has eigenvalues 1 - cos θ, 1 + cos θ and 2
    angles = np.radians([90.0, 30.0, 1.0, 1e-2, 1e-4])
    point = np.array([1.0, -2.0, 0.5])
    d1 = np.broadcast_to([1.0, 0.0, 0.0], (5, 3))
    d2 = np.stack([np.cos(angles), np.sin(angles), np.zeros(5)], axis=-1)
    directions = np.stack([d1, d2], axis=-2)  # (5, 2, 3)
    origins = point - 2.0 * directions
    out = intersect_rays(origins, directions)
    expected = 2 / (2 * np.sin(angles / 2) ** 2)
    assert expected[-2] < 1e12 < expected[-1]  # past the documented singularity threshold
    np.testing.assert_allclose(out.condition[:-1], expected[:-1], rtol=1e-6)
    assert out.condition[-1] == math.inf
    assert (np.diff(out.condition) > 0).all()  # grows as the rays close in
    # the point's error grows with the condition (about condition x eps)
    np.testing.assert_allclose(out.point[:-1], np.broadcast_to(point, (4, 3)), atol=1e-6)
    np.testing.assert_allclose(out.point[:3], np.broadcast_to(point, (3, 3)), atol=1e-12)
    # orthogonal rays through a point: A = 2I
    ortho = intersect_rays(point - np.eye(3), np.eye(3))
    assert ortho.condition == pytest.approx(1.0, abs=1e-12)


def test_intersect_rays_batched_in_torch_recovers_each_point():
    rng = np.random.default_rng(21)
    points = rng.normal(size=(4, 3))
    origins = rng.normal(scale=3.0, size=(4, 5, 3))
    directions = (points[:, None] - origins) * rng.uniform(0.2, 3.0, size=(4, 5, 1))
    out = intersect_rays(torch.tensor(origins), torch.tensor(directions))
    assert isinstance(out.point, torch.Tensor)
    assert out.condition.shape == (4,)
    assert out.residuals.shape == (4, 5)
    np.testing.assert_allclose(out.point.numpy(), points, atol=1e-12)
    np.testing.assert_allclose(out.residuals.numpy(), 0, atol=1e-12)
    # parallel rays in one batch element do not spoil the others
    directions[2] = [0.0, 0.0, 1.0]
    out = intersect_rays(origins, directions)
    assert np.isinf(out.condition[2])
    assert np.isfinite(out.condition[[0, 1, 3]]).all()
    np.testing.assert_allclose(out.point[[0, 1, 3]], points[[0, 1, 3]], atol=1e-12)


def test_intersect_rays_of_parallel_rays_is_the_minimum_norm_solution():
    # lines parallel to z through (1, 0) and (3, 0): every point (2, 0, z) is optimal
    out = intersect_rays(np.array([[1.0, 0, 5], [3.0, 0, -1]]), np.array([[0, 0, 1.0]] * 2))
    assert out.condition == math.inf
    np.testing.assert_allclose(out.point, [2.0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out.residuals, [1.0, 1.0], atol=1e-15)


def test_intersect_rays_bad_inputs_raise():
    with pytest.raises(ValueError, match="same shape"):
        intersect_rays(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="non-zero"):
        intersect_rays(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="directions must have shape"):
        intersect_rays(np.zeros((2, 3)), np.ones((2, 2)))
    with pytest.raises(ValueError, match="weights must have shape"):
        intersect_rays(np.zeros((2, 3)), np.ones((2, 3)), weights=[1.0])
    with pytest.raises(ValueError, match="origins contains non-finite"):
        intersect_rays(np.full((2, 3), np.inf), np.ones((2, 3)))
    with pytest.raises(ValueError, match="batch dimensions do not broadcast"):
        intersect_rays(np.zeros((2, 4, 3)), np.ones((3, 4, 3)))
