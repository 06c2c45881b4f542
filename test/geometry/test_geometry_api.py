"""Contracts shared by every batched geometry function: numpy/torch, dtypes, batching, shapes."""

import math
import zlib

import numpy as np
import pytest
import torch

from relformer_ros import geometry as g
from relformer_ros.geometry.rotations import _SMALL_ANGLE_SQ, _SMALL_SIN_SQ


def _rotations(rng, *shape):
    return g.quat_to_matrix(rng.normal(size=(*shape, 4)))


def _poses(rng, *shape):
    return g.make_pose(_rotations(rng, *shape), rng.normal(size=(*shape, 3)))


def _vectors(rng, *shape):
    return rng.normal(size=(*shape, 3))


def _normal(*tail):
    return lambda rng, *shape: rng.normal(size=(*shape, *tail))


N_CANDIDATES = 5


def _candidate_rotations(rng, *shape):
    # four within a few degrees of a random centre, one random (usually an outlier)
    centre = _rotations(rng, *shape, 1)
    noise = g.axis_angle_to_matrix(rng.normal(scale=0.05, size=(*shape, N_CANDIDATES - 1, 3)))
    return np.concatenate([centre @ noise, _rotations(rng, *shape, 1)], axis=-3)


def _candidate_positions(rng, *shape):
    centre = rng.normal(size=(*shape, 1, 3))
    near = centre + rng.normal(scale=0.1, size=(*shape, N_CANDIDATES - 1, 3))
    return np.concatenate([near, centre + 3.0 + rng.normal(size=(*shape, 1, 3))], axis=-2)


def _candidate_weights(rng, *shape):
    return rng.uniform(0.5, 2.0, size=(*shape, N_CANDIDATES))


def _candidate_vectors(rng, *shape):
    return rng.normal(size=(*shape, N_CANDIDATES, 3))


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
    "chordal_mean_rotation": (
        g.chordal_mean_rotation,
        [_candidate_rotations, _candidate_weights],
        [np.ones((N_CANDIDATES, 3)), np.ones(N_CANDIDATES - 1)],
    ),
    "robust_mean_rotation": (
        g.robust_mean_rotation,
        [_candidate_rotations, _candidate_weights],
        [np.ones((N_CANDIDATES, 3)), np.ones(N_CANDIDATES - 1)],
    ),
    "robust_mean_position": (
        g.robust_mean_position,
        [_candidate_positions, _candidate_weights],
        [np.ones((N_CANDIDATES, 2)), np.ones(N_CANDIDATES - 1)],
    ),
    "intersect_rays": (
        g.intersect_rays,
        [_candidate_vectors, _candidate_vectors, _candidate_weights],
        [np.ones((N_CANDIDATES, 2)), np.ones((N_CANDIDATES, 4)), np.ones(N_CANDIDATES + 1)],
    ),
}


def _inputs(name, rng, *shape):
    return [make(rng, *shape) for make in CASES[name][1]]


def _as_tuple(out):
    if isinstance(out, g.RayIntersection):
        # an unbatched numpy call gives a Python float condition
        condition = out.condition
        if isinstance(condition, float):
            condition = np.asarray(condition)
        return (out.point, condition, out.residuals)
    return out if isinstance(out, tuple) else (out,)


def test_every_public_function_is_covered():
    functions = {n for n in g.__all__ if callable(getattr(g, n))} - {"RayIntersection"}
    assert functions == set(CASES)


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


@pytest.mark.parametrize(
    "name",
    [
        "quat_to_matrix",
        "relative_pose",
        "rotation_error_deg",
        "chordal_mean_rotation",
        "robust_mean_rotation",
        "robust_mean_position",
        "intersect_rays",
    ],
)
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


# -- float64 gradcheck of every differentiable function ------------------------------------------


def _rodrigues(axis, angle):
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


# matrix_to_quat's branch: the largest of 4w², 4x², 4y², 4z² read off the diagonal
_BRANCHES = "wxyz"
_BRANCH_ROTATIONS = {
    "w": ([0.2, -0.3, 0.9], [0.3, 1.0]),
    "x": ([1.0, 0.1, -0.2], [math.radians(170), math.radians(150)]),
    "y": ([0.1, -1.0, 0.2], [math.radians(170), math.radians(150)]),
    "z": ([-0.2, 0.1, 1.0], [math.radians(170), math.radians(150)]),
}


def _four_squares(R):
    trace = np.trace(R, axis1=-2, axis2=-1)
    diagonal = np.diagonal(R, axis1=-2, axis2=-1)
    return np.concatenate([1 + trace[..., None], 1 + 2 * diagonal - trace[..., None]], axis=-1)


def _in_quat_branch(branch):
    def make(rng):
        axis, angles = _BRANCH_ROTATIONS[branch]
        R = np.stack([_rodrigues(axis, a) for a in angles])
        four_sq = np.sort(_four_squares(R), axis=-1)
        assert (_four_squares(R).argmax(-1) == _BRANCHES.index(branch)).all()
        # far from the other branches compared with gradcheck's 1e-6 perturbations
        assert (four_sq[..., -1] - four_sq[..., -2] > 0.1).all()
        return [R]

    return make


def _small_rotation_vectors(rng):
    v = rng.normal(size=(2, 3))
    v *= np.array([[1e-4], [5e-4]]) / np.linalg.norm(v, axis=-1, keepdims=True)
    assert ((v**2).sum(-1) < _SMALL_ANGLE_SQ / 3).all()  # the Taylor branch
    return [v]


def _generic_rotation_vectors(rng):
    v = rng.normal(size=(2, 3))
    assert ((v**2).sum(-1) > 10 * _SMALL_ANGLE_SQ).all()  # the closed-form branch
    return [v]


def _small_angle_rotations(rng):
    R = np.stack([_rodrigues(rng.normal(size=3), a) for a in (1e-5, 3e-5)])
    sin_sq = (g.matrix_to_quat(R)[..., 1:] ** 2).sum(-1)
    assert (sin_sq < _SMALL_SIN_SQ / 10).all()  # matrix_to_axis_angle's series branch
    return [R]


def _generic_rotations(rng):
    R = _rotations(rng, 2)
    assert ((g.matrix_to_quat(R)[..., 1:] ** 2).sum(-1) > 10 * _SMALL_SIN_SQ).all()
    return [R]


def _nearby_rotation_pair(rng):
    R_a = _rotations(rng, 2)
    return [R_a, R_a @ g.axis_angle_to_matrix(rng.normal(scale=0.6, size=(2, 3)))]


def _identical_candidates(rng):
    # like N = 1: sum_i w_i R_i has three equal singular values
    R = _rotations(rng, 2)
    return [np.repeat(R[:, None], 3, axis=1), rng.uniform(0.5, 2.0, size=(2, 3))]


def _noisy_rays(rng):
    point = rng.normal(size=(2, 1, 3))
    origins = rng.normal(scale=3.0, size=(2, N_CANDIDATES, 3))
    directions = point + rng.normal(scale=0.2, size=origins.shape) - origins
    return [origins, directions, _candidate_weights(rng, 2)]


def _maker(*makers):
    return lambda rng: [make(rng, 2) for make in makers]


# id ("function" or "function-case") -> (float64 torch callable, input maker taking an rng)
GRADCHECK = {
    "rot6d_to_matrix": (g.rot6d_to_matrix, _maker(_normal(6))),
    "matrix_to_rot6d": (g.matrix_to_rot6d, _maker(_rotations)),
    "rot9d_to_matrix": (g.rot9d_to_matrix, _maker(_normal(9))),
    "matrix_to_rot9d": (g.matrix_to_rot9d, _maker(_rotations)),
    "project_to_so3": (g.project_to_so3, _maker(_normal(3, 3))),
    "quat_normalize": (g.quat_normalize, _maker(_normal(4))),
    "quat_to_matrix": (g.quat_to_matrix, _maker(_normal(4))),
    **{f"matrix_to_quat-{b}_largest": (g.matrix_to_quat, _in_quat_branch(b)) for b in _BRANCHES},
    "axis_angle_to_matrix-generic": (g.axis_angle_to_matrix, _generic_rotation_vectors),
    "axis_angle_to_matrix-small_angle": (g.axis_angle_to_matrix, _small_rotation_vectors),
    "matrix_to_axis_angle-generic": (g.matrix_to_axis_angle, _generic_rotations),
    "matrix_to_axis_angle-small_angle": (g.matrix_to_axis_angle, _small_angle_rotations),
    **{
        f"matrix_to_axis_angle-{b}_largest": (g.matrix_to_axis_angle, _in_quat_branch(b))
        for b in "xyz"
    },
    "interpolate_rotation": (lambda a, b: g.interpolate_rotation(a, b, 0.3), _nearby_rotation_pair),
    "make_pose": (g.make_pose, _maker(_rotations, _vectors)),
    "pose_rotation": (g.pose_rotation, _maker(_poses)),
    "pose_translation": (g.pose_translation, _maker(_poses)),
    "compose": (g.compose, _maker(_poses, _poses)),
    "invert": (g.invert, _maker(_poses)),
    **{
        f"relative_pose-{frame}": (
            lambda a, b, f=frame: g.relative_pose(a, b, frame=f),
            _maker(_poses, _poses),
        )
        for frame in ("reference", "world")
    },
    **{
        f"apply_relative_pose-{frame}": (
            lambda T, R, t, f=frame: g.apply_relative_pose(T, R, t, frame=f),
            _maker(_poses, _rotations, _vectors),
        )
        for frame in ("reference", "world")
    },
    "pose_from_quat_translation": (g.pose_from_quat_translation, _maker(_normal(4), _vectors)),
    "pose_to_quat_translation": (g.pose_to_quat_translation, _maker(_poses)),
    "position_error": (g.position_error, _maker(_vectors, _vectors)),
    "rotation_error_deg": (g.rotation_error_deg, _maker(_rotations, _rotations)),
    "translation_direction_error_deg": (
        g.translation_direction_error_deg,
        _maker(_vectors, _vectors),
    ),
    "chordal_mean_rotation": (
        g.chordal_mean_rotation,
        _maker(_candidate_rotations, _candidate_weights),
    ),
    "chordal_mean_rotation-single": (
        g.chordal_mean_rotation,
        lambda rng: [_rotations(rng, 2, 1)],
    ),
    "chordal_mean_rotation-identical_weighted": (
        g.chordal_mean_rotation,
        _identical_candidates,
    ),
    "robust_mean_rotation": (
        lambda Rs, w: g.robust_mean_rotation(Rs, w)[0],
        _maker(_candidate_rotations, _candidate_weights),
    ),
    "robust_mean_position": (
        lambda ts, w: g.robust_mean_position(ts, w)[0],
        _maker(_candidate_positions, _candidate_weights),
    ),
    "intersect_rays": (lambda o, d, w: _as_tuple(g.intersect_rays(o, d, w)), _noisy_rays),
}

NOT_DIFFERENTIABLE = {"is_rotation_matrix"}  # returns bool


def test_every_differentiable_function_is_gradchecked():
    assert {case.split("-")[0] for case in GRADCHECK} == set(CASES) - NOT_DIFFERENTIABLE


@pytest.mark.parametrize("case", GRADCHECK)
def test_gradcheck_float64(case):
    fn, make = GRADCHECK[case]
    rng = np.random.default_rng(zlib.crc32(case.encode()))
    inputs = tuple(torch.tensor(a, dtype=torch.float64, requires_grad=True) for a in make(rng))
    assert torch.autograd.gradcheck(fn, inputs)
