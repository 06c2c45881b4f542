"""Properties of the pose error metrics: known values, symmetry, invariances, tiny angles."""

import math

import numpy as np
import pytest
import torch

from relformer_ros.geometry import (
    axis_angle_to_matrix,
    position_error,
    quat_to_matrix,
    rotation_error_deg,
    translation_direction_error_deg,
)


def _rotations(rng, n):
    return quat_to_matrix(rng.normal(size=(n, 4)))


def test_position_error_known_values():
    assert position_error(np.zeros(3), np.array([3.0, 4.0, 0.0])) == pytest.approx(5.0)
    t = np.random.default_rng(0).normal(size=(4, 3))
    np.testing.assert_array_equal(position_error(t, t), np.zeros(4))
    np.testing.assert_allclose(position_error(t, np.zeros(3)), np.linalg.norm(t, axis=1))


@pytest.mark.parametrize("degrees", [0.0, 1.0, 45.0, 90.0, 135.0, 179.0, 180.0])
def test_rotation_error_known_angles(degrees):
    axis = np.array([0.6, 0.0, -0.8])
    R = axis_angle_to_matrix(axis * math.radians(degrees))
    assert rotation_error_deg(R, np.eye(3)) == pytest.approx(degrees, abs=1e-12)


def test_rotation_error_is_accurate_for_tiny_angles():
    # arccos((tr - 1) / 2) would return 0 below ~1e-8 rad in float64.
    for radians in [1e-12, 1e-9, 1e-6]:
        R = axis_angle_to_matrix(np.array([0.0, radians, 0.0]))
        assert rotation_error_deg(np.eye(3), R) == pytest.approx(math.degrees(radians), rel=1e-9)
    R32 = axis_angle_to_matrix(np.array([0.0, 1e-4, 0.0], dtype=np.float32))
    err32 = rotation_error_deg(np.eye(3, dtype=np.float32), R32)
    assert err32.dtype == np.float32
    assert err32 == pytest.approx(math.degrees(1e-4), rel=1e-3)


def test_rotation_error_symmetry_and_invariances():
    rng = np.random.default_rng(1)
    A, B, G = _rotations(rng, 50), _rotations(rng, 50), _rotations(rng, 1)[0]
    err = rotation_error_deg(A, B)
    assert ((err >= 0) & (err <= 180)).all()
    np.testing.assert_allclose(rotation_error_deg(B, A), err, atol=1e-10)
    np.testing.assert_allclose(rotation_error_deg(G @ A, G @ B), err, atol=1e-10)
    np.testing.assert_allclose(rotation_error_deg(A @ G, B @ G), err, atol=1e-10)


def test_rotation_error_matches_arccos_away_from_singular_points():
    rng = np.random.default_rng(2)
    A, B = _rotations(rng, 50), _rotations(rng, 50)
    trace = np.einsum("nji,nji->n", A, B)
    np.testing.assert_allclose(
        rotation_error_deg(A, B), np.degrees(np.arccos((trace - 1) / 2)), atol=1e-6
    )


def test_gradcheck_rotation_error():
    rng = np.random.default_rng(3)
    A = torch.tensor(_rotations(rng, 3), requires_grad=True)
    B = torch.tensor(_rotations(rng, 3), requires_grad=True)
    assert torch.autograd.gradcheck(rotation_error_deg, (A, B))


@pytest.mark.parametrize(
    ("a", "b", "degrees"),
    [
        ([1.0, 0, 0], [0, 2.0, 0], 90.0),
        ([1.0, 1.0, 0], [3.0, 3.0, 0], 0.0),
        ([1.0, 0, 0], [-1.0, 0, 0], 180.0),
        ([1.0, 0, 0], [1.0, 1.0, 0], 45.0),
    ],
)
def test_translation_direction_error_known_values(a, b, degrees):
    assert translation_direction_error_deg(np.array(a), np.array(b)) == pytest.approx(degrees)


def test_translation_direction_error_is_scale_invariant_and_tiny_angles_are_accurate():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    err = translation_direction_error_deg(a, b)
    np.testing.assert_allclose(translation_direction_error_deg(7.0 * a, 0.1 * b), err, atol=1e-10)
    tiny = translation_direction_error_deg(np.array([1.0, 0, 0]), np.array([1.0, 1e-9, 0]))
    assert tiny == pytest.approx(math.degrees(1e-9), rel=1e-6)


def test_translation_direction_error_of_zero_vector_is_nan():
    out = translation_direction_error_deg(
        np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]]),
        np.array([[1.0, 0, 0], [0.0, 0, 0], [0.0, 1.0, 0]]),
    )
    assert np.isnan(out[:2]).all()
    assert out[2] == pytest.approx(90.0)
