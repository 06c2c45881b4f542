"""Properties of the fundamental matrix of two posed cameras and of the Sampson distance."""

import numpy as np
import pytest

from relformer_ros.geometry.epipolar import fundamental_from_poses, sampson_error, skew
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.geometry.triangulation import project, projection_matrix

K1 = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
K2 = np.array([[450.0, 0.0, 300.0], [0.0, 450.0, 250.0], [0.0, 0.0, 1.0]])


def _pose(rotvec, centre):
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(np.asarray(rotvec, float))
    T[:3, 3] = centre
    return T


def _pair(rng):
    """Two cameras looking roughly along +z at points 3–6 m away; (T1, T2, X, uv1, uv2)."""
    T1 = _pose(rng.normal(scale=0.05, size=3), rng.normal(scale=0.1, size=3))
    T2 = _pose(
        rng.normal(scale=0.15, size=3), np.array([0.8, 0.1, 0.2]) + rng.normal(scale=0.1, size=3)
    )
    X = rng.uniform([-1.5, -1.0, 3.0], [1.5, 1.0, 6.0], size=(200, 3))
    uv1, d1 = project(projection_matrix(K1, T1), X)
    uv2, d2 = project(projection_matrix(K2, T2), X)
    assert (d1 > 0).all() and (d2 > 0).all()
    return T1, T2, X, uv1, uv2


def _h(uv):
    return np.hstack([uv, np.ones((len(uv), 1))])


def _line_distance(F, uv1, uv2):
    """Perpendicular distance in image 2 of ``uv2`` to the epipolar line ``F x1``."""
    lines = _h(uv1) @ F.T
    return np.abs(np.einsum("ni,ni->n", _h(uv2), lines)) / np.linalg.norm(lines[:, :2], axis=1)


def _gold_standard(P1, P2, uv1, uv2, X0):
    """sqrt of the least total squared reprojection error over 3D points (per match), by
    Gauss–Newton from ``X0``: the exact two-view geometric distance Sampson approximates."""

    def res(X):
        return np.hstack([project(P1, X)[0] - uv1, project(P2, X)[0] - uv2])  # (N, 4)

    X = X0.copy()
    for _ in range(10):
        J = np.stack([(res(X + h) - res(X - h)) / 2e-6 for h in np.eye(3) * 1e-6], axis=-1)
        JtJ = np.einsum("nki,nkj->nij", J, J)
        X = X - np.linalg.solve(JtJ, np.einsum("nki,nk->ni", J, res(X))[..., None])[..., 0]
    return np.linalg.norm(res(X), axis=1)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_array_equal(skew(a).T, -skew(a))


def test_epipolar_constraint_holds_for_exact_projections():
    rng = np.random.default_rng(1)
    T1, T2, _, uv1, uv2 = _pair(rng)
    F = fundamental_from_poses(K1, T1, K2, T2)
    F = F / np.linalg.norm(F)
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", _h(uv2), F, _h(uv1)), 0.0, atol=1e-12)
    assert np.linalg.matrix_rank(F, tol=1e-9) == 2
    # the epipoles: camera 2's centre seen by camera 1 is F's right null vector, and vice versa
    e1 = projection_matrix(K1, T1) @ np.append(T2[:3, 3], 1.0)
    e2 = projection_matrix(K2, T2) @ np.append(T1[:3, 3], 1.0)
    np.testing.assert_allclose(F @ (e1 / np.linalg.norm(e1)), 0.0, atol=1e-12)
    np.testing.assert_allclose(F.T @ (e2 / np.linalg.norm(e2)), 0.0, atol=1e-12)
    # swapping the cameras transposes F
    np.testing.assert_allclose(
        fundamental_from_poses(K2, T2, K1, T1), fundamental_from_poses(K1, T1, K2, T2).T, atol=1e-15
    )


def test_sampson_error_is_zero_for_exact_matches():
    rng = np.random.default_rng(2)
    T1, T2, _, uv1, uv2 = _pair(rng)
    F = fundamental_from_poses(K1, T1, K2, T2)
    np.testing.assert_allclose(sampson_error(F, uv1, uv2), 0.0, atol=1e-9)
    # scale-free: any multiple of F gives the same distances
    rng_uv = uv2 + rng.normal(size=uv2.shape)
    np.testing.assert_allclose(
        sampson_error(-3.7e4 * F, uv1, rng_uv), sampson_error(F, uv1, rng_uv), rtol=1e-10
    )


@pytest.mark.parametrize("d", [0.3, 1.0, 2.0])
def test_sampson_error_of_a_match_moved_off_its_epipolar_line(d):
    rng = np.random.default_rng(3)
    T1, T2, X, uv1, uv2 = _pair(rng)
    F = fundamental_from_poses(K1, T1, K2, T2)
    lines = _h(uv1) @ F.T
    normal = lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    moved = uv2 + d * normal
    np.testing.assert_allclose(_line_distance(F, uv1, moved), d, rtol=1e-6)
    s = sampson_error(F, uv1, moved)
    # Sampson is the first-order two-view distance: the displacement may be shared between the
    # images, so it is at most d (here 0.61–0.78 d), and it matches the exact (gold-standard)
    # two-view distance closely (measured: within 6e-5, 2e-4, 4.3e-4 relative at d = 0.3, 1, 2)
    assert (s <= d * (1 + 1e-9)).all()
    P1, P2 = projection_matrix(K1, T1), projection_matrix(K2, T2)
    np.testing.assert_allclose(s, _gold_standard(P1, P2, uv1, moved, X), rtol=2e-3)
    # a camera 1 with 100x the focal length makes moving x1 100x dearer: all of the distance is
    # then in image 2, and Sampson is the perpendicular distance to the epipolar line
    # (measured: within 9e-5 relative)
    K1_long = K1 * [[100.0], [100.0], [1.0]]
    F_long = fundamental_from_poses(K1_long, T1, K2, T2)
    uv1_long, _ = project(projection_matrix(K1_long, T1), X)
    lines = _h(uv1_long) @ F_long.T
    moved = uv2 + d * lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(sampson_error(F_long, uv1_long, moved), d, rtol=1e-3)


def test_fundamental_is_invariant_under_a_common_rigid_motion():
    rng = np.random.default_rng(4)
    T1, T2, _, _, _ = _pair(rng)
    F = fundamental_from_poses(K1, T1, K2, T2)
    for _ in range(5):
        G = _pose(rng.normal(size=3), rng.normal(scale=10.0, size=3))
        F_moved = fundamental_from_poses(K1, G @ T1, K2, G @ T2)
        # equal up to scale (and sign): compare the normalized matrices
        a, b = F / np.linalg.norm(F), F_moved / np.linalg.norm(F_moved)
        b = b * np.sign(np.sum(a * b))
        np.testing.assert_allclose(b, a, atol=1e-10)
