"""Contracts shared by every batched geometry function: numpy/torch, dtypes, batching, shapes."""

import numpy as np
import pytest
import torch

from relformer_ros import geometry as g


def _rotations(rng, *shape):
    return g.quat_to_matrix(rng.normal(size=(*shape, 4)))


def _poses(rng, *shape):
    return g.make_pose(_rotations(rng, *shape), rng.normal(size=(*shape, 3)))


def _vectors(rng, *shape):
    return rng.normal(size=(*shape, 3))


def _normal(*tail):
    return lambda rng, *shape: rng.normal(size=(*shape, *tail))


# name -> (function, input makers, wrong-shaped inputs); makers take (rng, *batch_shape).
CASES = {
    "rot6d_to_matrix": (g.rot6d_to_matrix, [_normal(6)], [np.ones(5)]),
    "matrix_to_rot6d": (g.matrix_to_rot6d, [_rotations], [np.ones((3, 2))]),
    "rot9d_to_matrix": (g.rot9d_to_matrix, [_normal(9)], [np.ones((3, 3))]),
    "matrix_to_rot9d": (g.matrix_to_rot9d, [_rotations], [np.ones(9)]),
    "project_to_so3": (g.project_to_so3, [_normal(3, 3)], [np.ones(9)]),
    "quat_normalize": (g.quat_normalize, [_normal(4)], [np.ones(3)]),
    "quat_to_matrix": (g.quat_to_matrix, [_normal(4)], [np.ones(3)]),
    "matrix_to_quat": (g.matrix_to_quat, [_rotations], [np.ones((4, 4))]),
    "axis_angle_to_matrix": (g.axis_angle_to_matrix, [_vectors], [np.ones(4)]),
    "matrix_to_axis_angle": (g.matrix_to_axis_angle, [_rotations], [np.ones(3)]),
    "is_rotation_matrix": (g.is_rotation_matrix, [_rotations], [np.ones((2, 3))]),
    "interpolate_rotation": (g.interpolate_rotation, [_rotations] * 2, [np.ones(9), np.ones(3)]),
    "make_pose": (g.make_pose, [_rotations, _vectors], [np.eye(4), np.ones(4)]),
    "pose_rotation": (g.pose_rotation, [_poses], [np.eye(3)]),
    "pose_translation": (g.pose_translation, [_poses], [np.eye(3)]),
    "compose": (g.compose, [_poses, _poses], [np.eye(3), np.eye(3)]),
    "invert": (g.invert, [_poses], [np.eye(3)]),
    "relative_pose": (g.relative_pose, [_poses, _poses], [np.eye(3), np.eye(3)]),
    "apply_relative_pose": (
        g.apply_relative_pose,
        [_poses, _rotations, _vectors],
        [np.eye(3), np.eye(4), np.ones(2)],
    ),
    "pose_from_quat_translation": (
        g.pose_from_quat_translation,
        [_normal(4), _vectors],
        [np.ones(3), np.ones((3, 1))],
    ),
    "pose_to_quat_translation": (g.pose_to_quat_translation, [_poses], [np.eye(3)]),
    "position_error": (g.position_error, [_vectors, _vectors], [np.ones(2), np.ones(2)]),
    "rotation_error_deg": (g.rotation_error_deg, [_rotations] * 2, [np.ones(9), np.ones(9)]),
    "translation_direction_error_deg": (
        g.translation_direction_error_deg,
        [_vectors, _vectors],
        [np.ones(4), np.ones(2)],
    ),
}


def _inputs(name, rng, *shape):
    return [make(rng, *shape) for make in CASES[name][1]]


def _as_tuple(out):
    return out if isinstance(out, tuple) else (out,)


def test_every_public_function_is_covered():
    batched = {n for n in g.__all__ if callable(getattr(g, n))} - {
        "RayIntersection",
        "chordal_mean_rotation",
        "robust_mean_rotation",
        "robust_mean_position",
        "intersect_rays",
    }
    assert batched == set(CASES)


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_and_torch_agree_and_keep_dtype(name, dtype):
    fn = CASES[name][0]
    args = [a.astype(dtype) for a in _inputs(name, np.random.default_rng(0), 2, 3)]
    out_np = _as_tuple(fn(*args))
    out_torch = _as_tuple(fn(*(torch.from_numpy(a) for a in args)))
    for a, b in zip(out_np, out_torch, strict=True):
        assert isinstance(a, np.ndarray)
        assert isinstance(b, torch.Tensor)
        if a.dtype != np.bool_:
            assert a.dtype == dtype
        np.testing.assert_allclose(a, b.numpy(), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", CASES)
def test_batch_equals_loop(name):
    fn = CASES[name][0]
    args = _inputs(name, np.random.default_rng(1), 2, 3)
    batched = _as_tuple(fn(*args))
    for i in range(2):
        for j in range(3):
            single = _as_tuple(fn(*(a[i, j] for a in args)))
            for b, s in zip(batched, single, strict=True):
                assert s.shape == b.shape[2:]
                np.testing.assert_allclose(b[i, j], s, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", CASES)
def test_wrong_shapes_raise_value_error(name):
    fn, _, bad = CASES[name]
    good = _inputs(name, np.random.default_rng(2), 2)
    for k, wrong in enumerate(bad):
        args = list(good)
        args[k] = wrong
        with pytest.raises(ValueError, match="must have shape"):
            fn(*args)


@pytest.mark.parametrize("name", [n for n in CASES if len(CASES[n][1]) > 1])
def test_incompatible_batch_shapes_raise_value_error(name):
    fn = CASES[name][0]
    rng = np.random.default_rng(4)
    args = [make(rng, 2 + k) for k, make in enumerate(CASES[name][1])]
    with pytest.raises(ValueError, match="batch dimensions do not broadcast"):
        fn(*args)


@pytest.mark.parametrize("name", ["quat_to_matrix", "relative_pose", "rotation_error_deg"])
def test_torch_output_stays_differentiable(name):
    fn = CASES[name][0]
    args = [torch.tensor(a, requires_grad=True) for a in _inputs(name, np.random.default_rng(3), 2)]
    out = _as_tuple(fn(*args))
    sum(o.sum() for o in out).backward()
    assert all(a.grad is not None and torch.isfinite(a.grad).all() for a in args)


def test_mixed_numpy_and_torch_returns_torch():
    R = torch.eye(3, dtype=torch.float32)
    T = g.make_pose(R, np.array([1.0, 2.0, 3.0]))
    assert isinstance(T, torch.Tensor)
    assert T.dtype == torch.float64  # promoted like torch.promote_types(float32, float64)


def test_integer_and_list_inputs_are_promoted_to_float():
    T = g.make_pose(np.eye(3, dtype=np.float32), [1, 2, 3])
    assert T.dtype == np.float32
    assert g.make_pose(np.eye(3, dtype=int), [1, 2, 3]).dtype == np.float64
    assert g.make_pose(torch.eye(3, dtype=torch.int64), [1, 2, 3]).dtype == torch.float32


def test_read_only_numpy_input_is_accepted_without_warning():
    R = np.broadcast_to(np.eye(3), (2, 3, 3))
    with np.testing.assert_no_warnings():
        q = g.matrix_to_quat(R)
    np.testing.assert_array_equal(q, [[1, 0, 0, 0]] * 2)
