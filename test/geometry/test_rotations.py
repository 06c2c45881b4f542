"""Properties of the rotation representations: known values, round trips, branches, gradients."""

import math

import numpy as np
import pytest
import torch

from relformer_ros.geometry import (
    axis_angle_to_matrix,
    interpolate_rotation,
    is_rotation_matrix,
    matrix_to_axis_angle,
    matrix_to_quat,
    matrix_to_rot6d,
    matrix_to_rot9d,
    project_to_so3,
    quat_normalize,
    quat_to_matrix,
    rot6d_to_matrix,
    rot9d_to_matrix,
)

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
S = math.sqrt(0.5)


def _unit_quats(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.sign(q[:, :1])


def _rotations(rng, n):
    return quat_to_matrix(rng.normal(size=(n, 4)))


def _axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=float)
    return axis / np.linalg.norm(axis) * angle


def _rodrigues_reference(axis, angle):
    """Rodrigues with a unit axis, independent of the implementation under test."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


# -- known values ---------------------------------------------------------------------------------


def test_known_values_90_degrees_about_z():
    q = np.array([S, 0.0, 0.0, S])
    np.testing.assert_allclose(quat_to_matrix(q), RZ90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_quat(RZ90), q, atol=1e-15)
    np.testing.assert_allclose(axis_angle_to_matrix([0, 0, math.pi / 2]), RZ90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_axis_angle(RZ90), [0, 0, math.pi / 2], atol=1e-15)
    # columns of R: x maps to y, y maps to -x
    np.testing.assert_allclose(matrix_to_rot6d(RZ90), [0, 1, 0, -1, 0, 0], atol=0)
    np.testing.assert_allclose(rot6d_to_matrix([0, 2, 0, -3, 0.5, 0]), RZ90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_rot9d(RZ90), RZ90.reshape(9), atol=0)


def test_identity_in_every_representation():
    np.testing.assert_array_equal(quat_to_matrix([2.0, 0, 0, 0]), np.eye(3))
    np.testing.assert_array_equal(matrix_to_quat(np.eye(3)), [1, 0, 0, 0])
    np.testing.assert_array_equal(axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(matrix_to_axis_angle(np.eye(3)), np.zeros(3))
    np.testing.assert_array_equal(rot6d_to_matrix([1.0, 0, 0, 0, 1, 0]), np.eye(3))
    np.testing.assert_allclose(rot9d_to_matrix(np.eye(3).reshape(9)), np.eye(3), atol=1e-15)


def test_rotation_vector_matches_reference_rodrigues():
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis, angle = rng.normal(size=3), rng.uniform(0, math.pi)
        R = axis_angle_to_matrix(_axis_angle(axis, angle))
        np.testing.assert_allclose(R, _rodrigues_reference(axis, angle), atol=1e-14)


# -- round trips ----------------------------------------------------------------------------------


def test_quat_matrix_round_trips():
    rng = np.random.default_rng(1)
    q = _unit_quats(rng, 200)
    R = quat_to_matrix(q)
    assert is_rotation_matrix(R, atol=1e-12).all()
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)


def test_quat_to_matrix_ignores_scale_and_sign():
    q = _unit_quats(np.random.default_rng(2), 10)
    np.testing.assert_allclose(quat_to_matrix(-3.5 * q), quat_to_matrix(q), atol=1e-14)
    np.testing.assert_allclose(quat_normalize(-3.5 * q), -q, atol=1e-15)


def test_zero_quaternion_raises():
    with pytest.raises(ValueError, match="zero quaternion"):
        quat_to_matrix(np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]]))


def test_rot6d_round_trip_and_gram_schmidt_properties():
    rng = np.random.default_rng(3)
    R = _rotations(rng, 100)
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-12)
    d6 = rng.normal(size=(100, 6))
    R6 = rot6d_to_matrix(d6)
    assert is_rotation_matrix(R6, atol=1e-12).all()
    a1 = d6[:, :3] / np.linalg.norm(d6[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(R6[:, :, 0], a1, atol=1e-14)
    # the second column lies in span(a1, a2), on a2's side of a1
    assert (np.einsum("ni,ni->n", R6[:, :, 1], d6[:, 3:]) > 0).all()
    np.testing.assert_allclose(np.einsum("ni,ni->n", R6[:, :, 2], d6[:, 3:]), 0, atol=1e-12)
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(R6)), R6, atol=1e-12)


def test_rot9d_round_trip_and_projection():
    rng = np.random.default_rng(4)
    R = _rotations(rng, 100)
    np.testing.assert_allclose(rot9d_to_matrix(matrix_to_rot9d(R)), R, atol=1e-12)
    # a matrix scaled and slightly perturbed projects back to its rotation
    noisy = 2.0 * R + 1e-7 * rng.normal(size=R.shape)
    np.testing.assert_allclose(project_to_so3(noisy), R, atol=1e-6)
    assert is_rotation_matrix(rot9d_to_matrix(rng.normal(size=(100, 9))), atol=1e-12).all()


def test_rot9d_of_reflection_flips_smallest_singular_direction():
    # M = diag(2, 3, -1): U Vᵀ = diag(1, 1, -1) is a reflection; the nearest rotation is I.
    M = np.diag([2.0, 3.0, -1.0])
    np.testing.assert_allclose(rot9d_to_matrix(M.reshape(9)), np.eye(3), atol=1e-15)


def test_rot9d_is_the_nearest_rotation():
    rng = np.random.default_rng(5)
    M = rng.normal(size=(3, 3))
    best = np.linalg.norm(rot9d_to_matrix(M.reshape(9)) - M)
    others = np.linalg.norm(_rotations(rng, 2000) - M, axis=(1, 2))
    assert best <= others.min()


def test_axis_angle_round_trips():
    rng = np.random.default_rng(6)
    axes = rng.normal(size=(200, 3))
    angles = rng.uniform(0, math.pi, size=200)
    v = axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]
    np.testing.assert_allclose(matrix_to_axis_angle(axis_angle_to_matrix(v)), v, atol=1e-12)
    R = _rotations(rng, 200)
    np.testing.assert_allclose(axis_angle_to_matrix(matrix_to_axis_angle(R)), R, atol=1e-12)


@pytest.mark.parametrize("angle", [1e-12, 1e-8, 1e-4, 0.999e-3, 1.001e-3, 0.5])
def test_axis_angle_is_accurate_near_zero(angle):
    axis = np.array([0.3, -0.5, 0.8])
    v = _axis_angle(axis, angle)
    R = axis_angle_to_matrix(v)
    np.testing.assert_allclose(R, _rodrigues_reference(axis, angle), rtol=0, atol=1e-15)
    np.testing.assert_allclose(matrix_to_axis_angle(R), v, rtol=1e-9, atol=1e-20)


@pytest.mark.parametrize("gap", [1e-3, 1e-6, 1e-9])
def test_axis_angle_is_accurate_near_pi(gap):
    axis = np.array([0.3, -0.5, 0.8])
    v = _axis_angle(axis, math.pi - gap)
    R = axis_angle_to_matrix(v)
    np.testing.assert_allclose(matrix_to_axis_angle(R), v, atol=1e-12)
    assert np.linalg.norm(matrix_to_axis_angle(R)) <= math.pi


def test_axis_angle_beyond_pi_wraps_to_the_short_way():
    axis = np.array([0.0, 0.0, 1.0])
    out = matrix_to_axis_angle(axis_angle_to_matrix(_axis_angle(axis, 1.5 * math.pi)))
    np.testing.assert_allclose(out, _axis_angle(-axis, 0.5 * math.pi), atol=1e-14)


def test_float32_stays_accurate():
    rng = np.random.default_rng(7)
    q = _unit_quats(rng, 100).astype(np.float32)
    R = quat_to_matrix(q)
    assert R.dtype == np.float32
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=3e-6)
    near_pi = axis_angle_to_matrix(_axis_angle([1, 2, 3], math.pi - 1e-3).astype(np.float32))
    assert np.linalg.norm(matrix_to_axis_angle(near_pi)) == pytest.approx(math.pi - 1e-3, abs=1e-5)


# -- matrix_to_quat: every branch, 180 degrees, sign rule ---------------------------------------


@pytest.mark.parametrize(
    ("axis", "angle", "branch"),
    [
        ([0.2, -0.3, 0.9], 0.3, 0),  # w largest
        ([1.0, 0.1, -0.2], math.radians(170), 1),  # x largest
        ([0.1, -1.0, 0.2], math.radians(170), 2),  # y largest
        ([-0.2, 0.1, 1.0], math.radians(170), 3),  # z largest
        ([1.0, 0.1, -0.2], math.pi - 1e-7, 1),
        ([0.1, -1.0, 0.2], math.pi - 1e-7, 2),
        ([-0.2, 0.1, 1.0], math.pi - 1e-7, 3),
    ],
)
def test_matrix_to_quat_every_branch(axis, angle, branch):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    q = np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * axis))
    assert np.argmax(np.abs(q)) == branch  # the case really exercises that branch
    R = _rodrigues_reference(axis, angle)
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-15)
    out = matrix_to_quat(torch.tensor(R))
    np.testing.assert_allclose(out.numpy(), q, atol=1e-15)


@pytest.mark.parametrize(
    ("R", "q"),
    [
        (np.diag([1.0, -1.0, -1.0]), [0, 1, 0, 0]),
        (np.diag([-1.0, 1.0, -1.0]), [0, 0, 1, 0]),
        (np.diag([-1.0, -1.0, 1.0]), [0, 0, 0, 1]),
        # 180° about (-1, 1, 0)/√2 = 180° about (1, -1, 0)/√2: first non-zero of x, y, z positive
        (np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), [0, S, -S, 0]),
        # 180° about (0, 1, -1)/√2: x == 0, so y is made positive
        (np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]), [0, 0, S, -S]),
    ],
)
def test_matrix_to_quat_at_180_degrees_uses_the_sign_rule(R, q):
    out = matrix_to_quat(R)
    assert out[0] == 0
    np.testing.assert_allclose(out, q, atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(out), R, atol=1e-15)


def test_matrix_to_quat_sign_is_continuous_with_w_positive_just_off_180_degrees():
    # Just past 180° about +x is just short of 180° about -x: w > 0 decides, x < 0 is kept.
    R = _rodrigues_reference([1.0, 0.0, 0.0], math.pi + 2e-9)
    q = matrix_to_quat(R)
    assert q[0] > 0
    np.testing.assert_allclose(q, [1e-9, -1, 0, 0], rtol=1e-6, atol=1e-15)


def test_matrix_to_quat_tolerates_slightly_non_orthogonal_input():
    rng = np.random.default_rng(8)
    R = _rotations(rng, 50)
    q = matrix_to_quat(R + 1e-6 * rng.normal(size=R.shape))
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-15)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(q, matrix_to_quat(R), atol=1e-5)


# -- helpers --------------------------------------------------------------------------------------


def test_is_rotation_matrix_rejects_reflections_and_scaling():
    R = RZ90
    assert bool(is_rotation_matrix(R))
    assert not bool(is_rotation_matrix(np.diag([1.0, 1.0, -1.0])))
    assert not bool(is_rotation_matrix(1.01 * R))
    np.testing.assert_array_equal(is_rotation_matrix(np.stack([R, -R])), [True, False])


# -- gradients (float64, away from singular points) ------------------------------------------------


def _gradcheck(fn, x):
    assert torch.autograd.gradcheck(fn, (torch.tensor(x, requires_grad=True),))


def test_gradcheck_rot6d_to_matrix():
    _gradcheck(rot6d_to_matrix, np.random.default_rng(9).normal(size=(3, 6)))


def test_gradcheck_rot9d_to_matrix():
    # generic matrices have distinct singular values, where the SVD is differentiable
    _gradcheck(rot9d_to_matrix, np.random.default_rng(10).normal(size=(3, 9)))


def test_gradcheck_quat_to_matrix():
    _gradcheck(quat_to_matrix, np.random.default_rng(11).normal(size=(3, 4)))


def test_gradcheck_axis_angle_to_matrix_including_zero():
    v = np.concatenate([np.random.default_rng(12).normal(size=(3, 3)), np.zeros((1, 3))])
    _gradcheck(axis_angle_to_matrix, v)


def test_gradcheck_matrix_to_quat_and_axis_angle():
    R = _rotations(np.random.default_rng(13), 3)
    _gradcheck(matrix_to_quat, R)
    _gradcheck(matrix_to_axis_angle, R)


# -- geodesic interpolation -------------------------------------------------------------------


def _angle_deg(Ra, Rb):
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def test_interpolate_rotation_ends_and_midpoint():
    rng = np.random.default_rng(3)
    Ra, Rb = _rotations(rng, 50), _rotations(rng, 50)
    np.testing.assert_allclose(interpolate_rotation(Ra, Rb, 0.0), Ra, atol=1e-9)
    np.testing.assert_allclose(interpolate_rotation(Ra, Rb, 1.0), Rb, atol=1e-9)
    M = interpolate_rotation(Ra, Rb)
    assert is_rotation_matrix(M).all()
    gap = _angle_deg(Ra, Rb)
    # the midpoint lies on the geodesic: half the angle to each end
    np.testing.assert_allclose(_angle_deg(Ra, M), gap / 2, atol=1e-6)
    np.testing.assert_allclose(_angle_deg(M, Rb), gap / 2, atol=1e-6)
    # symmetric in its ends
    np.testing.assert_allclose(interpolate_rotation(Rb, Ra), M, atol=1e-9)


def test_interpolate_rotation_known_value_and_torch():
    Rz = _rodrigues_reference([0, 0, 1], math.radians(40))
    expect = _rodrigues_reference([0, 0, 1], math.radians(10))
    np.testing.assert_allclose(interpolate_rotation(np.eye(3), Rz, 0.25), expect, atol=1e-12)
    out = interpolate_rotation(torch.eye(3, dtype=torch.float64), torch.from_numpy(Rz), 0.25)
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), expect, atol=1e-12)
