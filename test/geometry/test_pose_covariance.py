"""Properties of the Gauss–Newton pose covariance: its Jacobian, calibration and guards."""

import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.epipolar import skew
from relformer_ros.geometry.pose_covariance import (
    absolute_pose_covariance,
    attached_body_covariance,
    point_leverage,
    reprojection_jacobian,
)
from relformer_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from relformer_ros.localizer.geometric.solvers import RansacBounds, absolute_pose

CAMERA = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
K = CAMERA.K


def _scene(rng, n=100):
    """A posed camera and ``n`` points spread over its image at depths 3–7 m:
    (world_from_cam, exact pixels (n, 2), world points (n, 3))."""
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(np.array([0.1, -0.2, 0.05]))
    T[:3, 3] = [0.5, -0.3, 1.0]
    uv = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(n, 2))
    depth = rng.uniform(3.0, 7.0, n)
    cam = np.column_stack([(uv - [320.0, 240.0]) / 500.0 * depth[:, None], depth])
    return T, uv, cam @ T[:3, :3].T + T[:3, 3]


def _pose_error(T_est, T_true):
    """(6,) error in the covariance's parameters: centre offset, world-axis rotation vector."""
    dr = matrix_to_axis_angle(T_est[:3, :3] @ T_true[:3, :3].T)
    return np.concatenate([T_est[:3, 3] - T_true[:3, 3], dr])


def test_jacobian_matches_the_analytic_derivative():
    rng = np.random.default_rng(0)
    T, uv, X = _scene(rng, 30)
    uv_obs = uv + rng.normal(size=uv.shape)
    r, J = reprojection_jacobian(K, T, uv_obs, X)
    np.testing.assert_allclose(r, (uv - uv_obs).reshape(-1), atol=1e-9)
    # x_cam = R0ᵀ exp(-[δr]) (X - c - δp): d x_cam/dδp = -R0ᵀ, d x_cam/dδr = R0ᵀ [X - c]x
    R0, c = T[:3, :3], T[:3, 3]
    cam = (X - c) @ R0
    x, y, z = cam.T
    d_proj = np.zeros((len(X), 2, 3))  # d(u, v)/d x_cam
    d_proj[:, 0, 0] = d_proj[:, 1, 1] = 500.0 / z
    d_proj[:, 0, 2] = -500.0 * x / z**2
    d_proj[:, 1, 2] = -500.0 * y / z**2
    d_cam = np.concatenate(
        [np.broadcast_to(-R0.T, (len(X), 3, 3)), np.stack([R0.T @ skew(w) for w in X - c])],
        axis=2,
    )  # (N, 3, 6)
    expected = np.einsum("nij,njk->nik", d_proj, d_cam).reshape(-1, 6)
    np.testing.assert_allclose(J, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    # a brute-force difference with a larger step agrees as well
    j = 4
    for step in (1e-4, -1e-4):
        d = np.zeros(6)
        d[j] = step
        Tp = T.copy()
        Tp[:3, :3] = axis_angle_to_matrix(d[3:]) @ R0
        Tp[:3, 3] = c + d[:3]
        rp, _ = reprojection_jacobian(K, Tp, uv_obs, X)
        np.testing.assert_allclose((rp - r) / step, J[:, j], rtol=1e-2, atol=1e-3)


def test_predicted_covariance_matches_the_spread_of_refined_poses():
    # 200 trials of 100 points with σ = 1 px, each solved by PoseLib (LO-RANSAC + refinement).
    # Measured (seed 1): empirical/predicted trace 1.02 (position) and 0.99 (rotation), mean
    # squared Mahalanobis distance 6.15 (6 expected); over seeds 1–6 the ratios are 0.99–1.13
    # and the Mahalanobis mean 6.15–6.47 (PoseLib's robust refinement loses a few per cent of
    # efficiency to least squares). The fits' own covariances are within 2 % of the prediction.
    rng = np.random.default_rng(1)
    T, uv, X = _scene(rng)
    sigma = 1.0
    predicted, _ = absolute_pose_covariance(K, T, uv, X, min_sigma_px=sigma)
    bounds = RansacBounds(4.0, 20, 100)
    errors, per_trial = [], []
    for trial in range(200):
        noisy = uv + rng.normal(scale=sigma, size=uv.shape)
        est = absolute_pose(noisy, X, CAMERA, bounds)
        assert est is not None and est.inliers.mean() > 0.95
        errors.append(_pose_error(est.world_from_cam, T))
        if trial < 20:  # the covariance each fit would report (σ from its own residuals)
            cov, rms = absolute_pose_covariance(K, est.world_from_cam, noisy, X)
            per_trial.append(cov)
            # rms² ≈ Σr² / N ≈ (2N − 6) σ² / N
            assert rms == pytest.approx(np.sqrt(1.94) * sigma, rel=0.15)
    E = np.array(errors)
    empirical = E.T @ E / len(E)
    for block in (slice(0, 3), slice(3, 6)):
        ratio = np.trace(empirical[block, block]) / np.trace(predicted[block, block])
        assert 0.7 < ratio < 1.4
    mahalanobis = np.einsum("ni,ij,nj->n", E, np.linalg.inv(predicted), E)
    assert 4.8 < mahalanobis.mean() < 7.8
    # what the fits report agrees with the covariance at the true σ
    reported = np.mean(per_trial, axis=0)
    np.testing.assert_allclose(np.diag(reported), np.diag(predicted), rtol=0.1)


def test_covariance_scales_with_the_pixel_sigma_and_is_symmetric():
    rng = np.random.default_rng(2)
    T, uv, X = _scene(rng, 40)
    cov1, rms = absolute_pose_covariance(K, T, uv, X, min_sigma_px=1.0)
    cov3, _ = absolute_pose_covariance(K, T, uv, X, min_sigma_px=3.0)
    assert rms < 1e-9  # exact data
    np.testing.assert_allclose(cov3, 9.0 * cov1, rtol=1e-12)
    np.testing.assert_array_equal(cov1, cov1.T)
    assert (np.linalg.eigvalsh(cov1) > 0).all()


def test_fewer_than_four_points_raise():
    rng = np.random.default_rng(3)
    T, uv, X = _scene(rng, 3)
    with pytest.raises(ValueError):
        absolute_pose_covariance(K, T, uv, X)


def test_degenerate_points_give_an_infinite_covariance():
    rng = np.random.default_rng(4)
    T, uv, X = _scene(rng, 10)
    same_X = np.repeat(X[:1], 10, axis=0)
    same_uv = np.repeat(uv[:1], 10, axis=0) + rng.normal(size=(10, 2))
    cov, rms = absolute_pose_covariance(K, T, same_uv, same_X, min_sigma_px=0.3)
    assert np.isinf(np.diag(cov)).all()
    assert np.isfinite(rms)


def _wall_and_a_near_point(rng, offset_m: float):
    """60 points on a wall 8 m in front of the camera (pixels with 0.5 px noise, σ 5 cm) and
    one 0.4 m away (σ 2 mm, exact pixel), its world point moved ``offset_m`` sideways (a wrong
    map point): (world_from_cam, pixels, world points, point σ)."""
    T, uv, X = _scene(rng, 60)
    c = T[:3, 3]
    X = c + (X - c) * (8.0 / ((X - c) @ T[:3, 2]))[:, None]
    near = c + T[:3, :3] @ np.array([0.05, 0.03, 0.4])
    p = (near - c) @ T[:3, :3]
    uv = np.vstack([uv + rng.normal(scale=0.5, size=uv.shape), (K @ p)[:2] / p[2]])
    X = np.vstack([X, near + T[:3, :3] @ np.array([offset_m, 0.0, 0.0])])
    return T, uv, X, np.append(np.full(60, 0.05), 0.002)


def test_a_wrong_point_that_pins_the_pose_does_not_shrink_its_covariance():
    # the wall alone leaves sideways translation and rotation nearly interchangeable; the near
    # point settles them, so RANSAC keeps it and the pose follows it (the 160x120 probe's frame
    # 7: 0.15 m / 3.7 deg off at 9 sigma). Measured (seed 8): squared Mahalanobis 222 with the
    # near point's information, 0.5 without.
    rng = np.random.default_rng(8)
    T, uv, X, sigma = _wall_and_a_near_point(rng, 0.03)
    est = absolute_pose(uv, X, CAMERA, RansacBounds(4.0, 100, 1000))
    assert est is not None and est.inliers.all()
    e = _pose_error(est.world_from_cam, T)
    assert abs(e[0]) > 0.02  # bent towards the wrong point

    def mahalanobis(max_leverage):
        cov, _ = absolute_pose_covariance(
            K, est.world_from_cam, uv, X, 0.3, sigma, max_leverage=max_leverage
        )
        return float(e @ np.linalg.solve(cov, e))

    assert mahalanobis(0.0) > 50.0
    assert mahalanobis(1.5) < 12.6  # inside the 95 % ellipsoid (6 dof)


def test_a_pinning_point_is_left_out_and_nothing_else_changes():
    rng = np.random.default_rng(9)
    T, uv, X, sigma = _wall_and_a_near_point(rng, 0.0)
    _, J = reprojection_jacobian(K, T, uv, X)
    depth = (X - T[:3, 3]) @ T[:3, 2]
    Jw = J / np.repeat(np.sqrt(0.3**2 + (500.0 * sigma / depth) ** 2), 2)[:, None]
    leverage = point_leverage(Jw, Jw.T @ Jw)
    assert leverage.sum() == pytest.approx(6.0)
    assert leverage[-1] > 1.9 and leverage[:-1].max() < 0.5
    # at the true pose (χ²/dof below 1, so no scaling): exactly the wall's covariance
    pinned, _ = absolute_pose_covariance(K, T, uv, X, 0.3, sigma, max_leverage=1.5)
    wall, _ = absolute_pose_covariance(K, T, uv[:-1], X[:-1], 0.3, sigma[:-1])
    np.testing.assert_allclose(pinned, wall, rtol=1e-9)
    # where no point pins the pose the option changes nothing
    T, uv, X = _scene(rng, 40)
    spread = np.full(40, 0.05)
    plain, _ = absolute_pose_covariance(K, T, uv, X, 0.3, spread)
    same, _ = absolute_pose_covariance(K, T, uv, X, 0.3, spread, max_leverage=1.5)
    np.testing.assert_allclose(same, plain, rtol=1e-12)


def test_a_pose_whose_every_point_pins_it_is_degenerate():
    rng = np.random.default_rng(10)
    T, uv, X = _scene(rng, 4)  # 4 points share 6 dof: a leverage of 1.5 each on average
    cov, _ = absolute_pose_covariance(K, T, uv, X, 0.3, np.full(4, 0.01), max_leverage=1.2)
    assert np.isinf(np.diag(cov)).all()


def test_attached_body_covariance_matches_sampled_perturbations_of_the_camera():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6)) * np.array([0.05, 0.05, 0.05, 0.02, 0.02, 0.02])[:, None]
    cov = A @ A.T
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = axis_angle_to_matrix(np.array([0.3, -1.2, 0.4]))
    world_from_cam[:3, 3] = [1.0, 2.0, 0.5]
    cam_from_body = np.eye(4)
    cam_from_body[:3, :3] = axis_angle_to_matrix(np.array([1.5, 0.0, 0.0]))
    cam_from_body[:3, 3] = [0.1, 0.6, -0.4]
    world_from_body = world_from_cam @ cam_from_body
    deltas = rng.multivariate_normal(np.zeros(6), cov, size=40_000)
    cams = np.tile(np.eye(4), (len(deltas), 1, 1))
    cams[:, :3, :3] = axis_angle_to_matrix(deltas[:, 3:]) @ world_from_cam[:3, :3]
    cams[:, :3, 3] = world_from_cam[:3, 3] + deltas[:, :3]
    bodies = cams @ cam_from_body
    dr = matrix_to_axis_angle(bodies[:, :3, :3] @ world_from_body[:3, :3].T)
    out = np.concatenate([bodies[:, :3, 3] - world_from_body[:3, 3], dr], axis=1)
    sampled = np.cov(out.T)
    got = attached_body_covariance(cov, world_from_cam, cam_from_body)
    assert np.allclose(got, sampled, atol=0.05 * np.abs(got).max())
    assert np.allclose(got[3:, 3:], cov[3:, 3:])  # the body turns with the camera
    assert np.allclose(attached_body_covariance(cov, world_from_cam, np.eye(4)), cov)
