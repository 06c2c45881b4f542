"""Properties of multi-view DLT triangulation: exactness, masks, reprojection, angles, noise."""

import math

import numpy as np
import pytest

from relformer_ros.geometry.triangulation import (
    project,
    projection_matrix,
    reprojection_errors,
    triangulate_dlt,
    triangulation_angle_deg,
)

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _look_at(centre, target):
    """world_from_cam of an optical camera (x right, y down, z forward) at ``centre`` facing
    ``target``, with the world's z axis up."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = centre
    return T


def _scene(rng, n_points, n_views):
    """(points (T, 3) around (0, 5, 0), P (T, L, 3, 4), uv (T, L, 2), centres (L, 3))."""
    X = rng.uniform([-1.0, 4.0, -1.0], [1.0, 6.0, 1.0], size=(n_points, 3))
    centres = np.column_stack(
        [
            rng.uniform(-1.0, 1.0, n_views),
            rng.uniform(-0.5, 0.5, n_views),
            rng.uniform(-0.5, 0.5, n_views),
        ]
    )
    Ps = np.stack([projection_matrix(K, _look_at(c, [0.0, 5.0, 0.0])) for c in centres])
    P = np.broadcast_to(Ps, (n_points, n_views, 3, 4)).copy()
    uv, depth = project(P, X[:, None, :])
    assert (depth > 0).all()
    return X, P, uv, centres


@pytest.mark.parametrize("n_views", [2, 3, 4, 5])
def test_noise_free_dlt_is_exact(n_views):
    rng = np.random.default_rng(n_views)
    X, P, uv, _ = _scene(rng, 200, n_views)
    np.testing.assert_allclose(triangulate_dlt(P, uv), X, atol=1e-8)


def test_projection_matrix_matches_the_pose():
    rng = np.random.default_rng(10)
    T = _look_at(np.array([0.3, -0.2, 0.1]), [0.0, 5.0, 0.0])
    X = rng.uniform([-1.0, 4.0, -1.0], [1.0, 6.0, 1.0], size=(20, 3))
    cam = (X - T[:3, 3]) @ T[:3, :3]  # Rᵀ (X - c)
    uv, depth = project(projection_matrix(K, T), X)
    np.testing.assert_allclose(depth, cam[:, 2], rtol=1e-12)
    np.testing.assert_allclose(uv, cam[:, :2] / cam[:, 2:] * 500.0 + [320.0, 240.0], atol=1e-9)


def test_valid_mask_ignores_padding_views():
    rng = np.random.default_rng(11)
    X, P, uv, _ = _scene(rng, 100, 5)
    valid = rng.random((100, 5)) < 0.6
    valid[:, :2] = True  # at least two views per track
    # garbage in the padding views: they must not matter
    P_pad = np.where(valid[..., None, None], P, rng.normal(size=P.shape))
    uv_pad = np.where(valid[..., None], uv, rng.uniform(-1e3, 1e3, size=uv.shape))
    got = triangulate_dlt(P_pad, uv_pad, valid)
    for t in range(0, 100, 7):
        subset = triangulate_dlt(P[t : t + 1, valid[t]], uv[t : t + 1, valid[t]])
        np.testing.assert_allclose(got[t], subset[0], atol=1e-10)
    np.testing.assert_allclose(got, X, atol=1e-8)


def test_fewer_than_two_valid_views_is_nan():
    rng = np.random.default_rng(12)
    X, P, uv, _ = _scene(rng, 6, 3)
    valid = np.ones((6, 3), bool)
    valid[0] = [True, False, False]
    valid[1] = [False, False, False]
    valid[2] = [False, True, False]
    got = triangulate_dlt(P, uv, valid)
    assert np.isnan(got[:3]).all()
    np.testing.assert_allclose(got[3:], X[3:], atol=1e-8)
    with pytest.raises(ValueError):
        triangulate_dlt(P[:, :1], uv[:, :1])
    assert triangulate_dlt(P[:0], uv[:0]).shape == (0, 3)


def test_reprojection_errors_zero_on_exact_data_and_inf_behind():
    rng = np.random.default_rng(13)
    X, P, uv, centres = _scene(rng, 50, 3)
    np.testing.assert_allclose(reprojection_errors(P, uv, X), 0.0, atol=1e-9)
    # shift one observation by (3, 4) px: that view's error is 5
    uv2 = uv.copy()
    uv2[:, 1] += [3.0, 4.0]
    err = reprojection_errors(P, uv2, X)
    np.testing.assert_allclose(err[:, 1], 5.0, atol=1e-9)
    np.testing.assert_allclose(err[:, [0, 2]], 0.0, atol=1e-9)
    # a point mirrored through camera 0's centre is behind it (it projects to the same pixel)
    behind = 2 * centres[0] - X
    err_behind = reprojection_errors(P, uv, behind)
    assert np.isinf(err_behind[:, 0]).all()


def test_triangulation_angle_matches_hand_computation():
    X = np.array([[0.0, 4.0, 0.0]])
    centres = np.array([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    expected = math.degrees(2 * math.atan2(1.0, 4.0))  # isosceles: half-angle atan(1 / 4)
    assert triangulation_angle_deg(centres, X)[0] == pytest.approx(expected, abs=1e-10)
    # a third view on the line to the first adds nothing; the largest pair angle counts
    centres3 = np.array([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-2.0, -4.0, 0.0]]])
    assert triangulation_angle_deg(centres3, X)[0] == pytest.approx(expected, abs=1e-10)
    centres3[0, 2] = [3.0, 4.0, 0.0]  # its ray at X is +x: acos(-1/√17) ≈ 104° to ray 0
    ray0 = np.array([-1.0, -4.0, 0.0]) / math.sqrt(17)
    wide = math.degrees(math.acos(ray0 @ [1.0, 0.0, 0.0]))
    assert triangulation_angle_deg(centres3, X)[0] == pytest.approx(wide, abs=1e-10)
    # masked: only views 0 and 1 count; fewer than two valid views gives 0
    valid = np.array([[True, True, False]])
    assert triangulation_angle_deg(centres3, X, valid)[0] == pytest.approx(expected, abs=1e-10)
    assert triangulation_angle_deg(centres3, X, np.array([[True, False, False]]))[0] == 0.0


def test_pixel_noise_gives_the_expected_depth_error():
    # A rectified stereo pair, baseline B = 1 m along x, f = 500 px, points at depth Z in
    # [4, 6] m. The disparity then has σ_d = √2 σ for pixel noise σ = 1 px, so the depth has
    # σ_Z ≈ Z² σ_d / (f B) ≈ 25 · 1.41 / 500 ≈ 0.071 m (lateral errors are ~Z/f ≈ 0.01 m), and
    # the median 3D error ≈ 0.674 σ_Z ≈ 0.048 m. Measured: 0.047 m (seed 14, 2000 points).
    rng = np.random.default_rng(14)
    n = 2000
    X = rng.uniform([-1.0, -1.0, 4.0], [1.0, 1.0, 6.0], size=(n, 3))  # camera 0 frame = world
    T0, T1 = np.eye(4), np.eye(4)
    T1[0, 3] = 1.0
    P = np.broadcast_to(
        np.stack([projection_matrix(K, T0), projection_matrix(K, T1)]), (n, 2, 3, 4)
    )
    uv, _ = project(P, X[:, None, :])
    noisy = triangulate_dlt(P, uv + rng.normal(size=uv.shape))
    median = np.median(np.linalg.norm(noisy - X, axis=1))
    assert 0.048 / 1.5 < median < 0.048 * 1.5
