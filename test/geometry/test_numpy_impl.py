"""The numpy implementations against the torch bodies they replace for numpy inputs.

Every function that registers a ``numpy_impl`` is called twice on the same numpy inputs: as is
(the numpy implementation) and inside `torch_reference` (the torch body, as before numpy
implementations existed). Both must give the same values (float64: within 1e-10 relative and
1e-12 absolute; float32: 1e-5 and 1e-5), dtypes, shapes and errors, on random batches and on the
delicate cases: angles near 0 and π, every branch of Shepperd's method, degenerate Gram-Schmidt
input, reflections and rank deficiency in the SVD projection.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from relformer_ros import geometry as g
from relformer_ros.geometry import _dispatch, averaging
from relformer_ros.geometry._dispatch import broadcast_batch, numpy_or_torch, torch_reference

# dtype -> (rtol, atol); the relative part checks tiny values (a series' correction terms)
TOLERANCE = {np.float64: (1e-10, 1e-12), np.float32: (1e-5, 1e-5)}

PROPERTIES = settings(
    max_examples=60,
    deadline=2000,  # ms; far above what one example takes, to survive a busy CPU
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def _rotations(rng, *shape):
    return g.quat_to_matrix(rng.normal(size=(*shape, 4)))


def _poses(rng, *shape):
    return g.make_pose(_rotations(rng, *shape), rng.normal(size=(*shape, 3)))


def _normal(*tail):
    return lambda rng, *shape: rng.normal(size=(*shape, *tail))


def _candidate_rotations(rng, *shape):
    # four within a few degrees of a random centre, one random (usually an outlier)
    centre = _rotations(rng, *shape, 1)
    noise = g.axis_angle_to_matrix(rng.normal(scale=0.05, size=(*shape, 4, 3)))
    return np.concatenate([centre @ noise, _rotations(rng, *shape, 1)], axis=-3)


def _candidate_positions(rng, *shape):
    centre = rng.normal(size=(*shape, 1, 3))
    near = centre + rng.normal(scale=0.1, size=(*shape, 4, 3))
    return np.concatenate([near, centre + 3.0 + rng.normal(size=(*shape, 1, 3))], axis=-2)


def _weights(rng, *shape):
    return rng.uniform(0.5, 2.0, size=(*shape, 5))


def _with_frame(fn, frame):
    return lambda *args: fn(*args, frame=frame)


# name -> (function, input makers taking (rng, *batch_shape))
CASES = {
    "rot6d_to_matrix": (g.rot6d_to_matrix, [_normal(6)]),
    "rot9d_to_matrix": (g.rot9d_to_matrix, [_normal(9)]),
    "project_to_so3": (g.project_to_so3, [_normal(3, 3)]),
    "quat_normalize": (g.quat_normalize, [_normal(4)]),
    "quat_to_matrix": (g.quat_to_matrix, [_normal(4)]),
    "matrix_to_quat": (g.matrix_to_quat, [_rotations]),
    "axis_angle_to_matrix": (g.axis_angle_to_matrix, [_normal(3)]),
    "matrix_to_axis_angle": (g.matrix_to_axis_angle, [_rotations]),
    "interpolate_rotation": (g.interpolate_rotation, [_rotations, _rotations]),
    "interpolate_rotation-w": (
        lambda a, b: g.interpolate_rotation(a, b, np.float64(0.3)),
        [_rotations, _rotations],
    ),
    "make_pose": (g.make_pose, [_rotations, _normal(3)]),
    "compose": (g.compose, [_poses, _poses]),
    "invert": (g.invert, [_poses]),
    **{
        f"relative_pose-{f}": (_with_frame(g.relative_pose, f), [_poses, _poses])
        for f in ("reference", "world")
    },
    **{
        f"apply_relative_pose-{f}": (
            _with_frame(g.apply_relative_pose, f),
            [_poses, _rotations, _normal(3)],
        )
        for f in ("reference", "world")
    },
    "pose_from_quat_translation": (g.pose_from_quat_translation, [_normal(4), _normal(3)]),
    "pose_to_quat_translation": (g.pose_to_quat_translation, [_poses]),
    "position_error": (g.position_error, [_normal(3), _normal(3)]),
    "rotation_error_deg": (g.rotation_error_deg, [_rotations, _rotations]),
    "translation_direction_error_deg": (
        g.translation_direction_error_deg,
        [_normal(3), _normal(3)],
    ),
    "chordal_mean_rotation": (g.chordal_mean_rotation, [_candidate_rotations, _weights]),
    "robust_mean_rotation": (g.robust_mean_rotation, [_candidate_rotations, _weights]),
    "robust_mean_position": (g.robust_mean_position, [_candidate_positions, _weights]),
}


def _outputs(out):
    return out if isinstance(out, tuple) else (out,)


def _assert_paths_agree(fn, *args, tol=None):
    """``fn(*args)`` on the numpy path and the torch path: same types, dtypes, shapes, values."""
    fast = _outputs(fn(*args))
    with torch_reference():
        reference = _outputs(fn(*args))
    assert len(fast) == len(reference)
    for a, b in zip(fast, reference, strict=True):
        assert type(a) is np.ndarray and type(b) is np.ndarray
        assert a.dtype == b.dtype and a.shape == b.shape
        if a.dtype == np.bool_:
            np.testing.assert_array_equal(a, b)
        else:
            rtol, atol = TOLERANCE[a.dtype.type] if tol is None else (tol, tol)
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, equal_nan=True)
    return fast


def _registered():
    return {n for n in g.__all__ if getattr(getattr(g, n), "numpy_impl", None) is not None}


def test_every_numpy_implementation_is_compared():
    assert _registered() == {name.split("-")[0] for name in CASES}


def test_the_per_frame_functions_have_numpy_implementations():
    per_frame = {
        "matrix_to_axis_angle", "axis_angle_to_matrix", "matrix_to_quat", "quat_to_matrix",
        "rot6d_to_matrix", "project_to_so3", "interpolate_rotation", "quat_normalize",
        "make_pose", "apply_relative_pose", "invert", "pose_to_quat_translation",
        "pose_from_quat_translation", "rotation_error_deg", "robust_mean_rotation",
        "robust_mean_position",
    }  # fmt: skip
    assert per_frame <= _registered()


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", [(), (0,), (1,), (5,), (2, 3)], ids=str)
def test_numpy_path_matches_torch_path(name, dtype, shape):
    fn, makers = CASES[name]
    rng = np.random.default_rng(sum(map(ord, name)) + len(shape))
    args = [make(rng, *shape).astype(dtype) for make in makers]
    _assert_paths_agree(fn, *args)


@pytest.mark.parametrize("name", [n for n in CASES if len(CASES[n][1]) > 1])
def test_broadcast_batches_match(name):
    fn, makers = CASES[name]
    rng = np.random.default_rng(7)
    # the first input batched (2, 3), the second (3,), a third unbatched
    batch_shapes = [(2, 3), (3,), ()]
    _assert_paths_agree(fn, *(make(rng, *batch_shapes[k]) for k, make in enumerate(makers)))


@pytest.mark.parametrize("name", [n for n in CASES if "-" not in n])
def test_numpy_inputs_run_the_numpy_implementation(name):
    fn, makers = CASES[name]
    rng = np.random.default_rng(0)
    args = [make(rng, 3) for make in makers]
    for a, b in zip(_outputs(fn(*args)), _outputs(fn.numpy_impl(*args)), strict=True):
        np.testing.assert_array_equal(a, b)  # bit for bit: the same computation


def test_torch_inputs_still_run_the_differentiable_torch_body():
    v = torch.tensor([[0.3, -0.2, 0.1]], dtype=torch.float64, requires_grad=True)
    R = g.axis_angle_to_matrix(v)
    assert isinstance(R, torch.Tensor) and R.requires_grad
    g.matrix_to_axis_angle(R).sum().backward()
    np.testing.assert_allclose(v.grad.numpy(), np.ones((1, 3)), atol=1e-12)


# -- conversions: the decorator's dtype rules, applied before the numpy implementation ------------


@pytest.mark.parametrize(
    ("R_dtype", "t_dtype", "expected"),
    [
        (np.float32, np.float32, np.float32),
        (np.float32, np.float64, np.float64),
        (np.float32, np.int64, np.float32),
        (np.int64, np.int32, np.float64),
        (np.bool_, np.int64, np.float64),
        (np.float16, np.float32, np.float32),
    ],
)
def test_common_dtype_is_the_torch_paths(R_dtype, t_dtype, expected):
    R, t = np.eye(3).astype(R_dtype), np.array([1, 2, 3]).astype(t_dtype)
    out = _assert_paths_agree(g.make_pose, R, t)[0]
    assert out.dtype == expected


def test_keep_dtype_weights_keep_their_own_dtype():
    rng = np.random.default_rng(3)
    Rs, w = _candidate_rotations(rng, 2), _weights(rng, 2)
    for weights in (w.astype(np.float32), w.astype(np.int64) + 1, w):
        R, inliers = _assert_paths_agree(g.robust_mean_rotation, Rs.astype(np.float32), weights)
        assert R.dtype == np.float32 and inliers.dtype == np.bool_


def test_float16_runs_the_torch_body():
    q = np.array([[0.9, 0.1, -0.3, 0.2]], dtype=np.float16)
    out = g.quat_to_matrix(q)
    with torch_reference():
        reference = g.quat_to_matrix(q)
    assert out.dtype == np.float16
    np.testing.assert_array_equal(out, reference)  # the same computation, bit for bit
    assert g.project_to_so3(np.eye(3, dtype=np.float16)).dtype == np.float32  # as in torch


def test_lists_non_native_byte_order_and_read_only_inputs():
    rng = np.random.default_rng(4)
    R = _rotations(rng, 3)
    swapped = R.astype(R.dtype.newbyteorder("S"))
    read_only = np.broadcast_to(R[0], (3, 3, 3))
    assert not read_only.flags.writeable
    for value in (R.tolist(), swapped, read_only):
        with np.testing.assert_no_warnings():
            q = _assert_paths_agree(g.matrix_to_quat, value)[0]
        assert q.dtype == np.float64 and q.dtype.isnative


@pytest.mark.parametrize("name", CASES)
def test_results_are_fresh_writeable_arrays(name):
    fn, makers = CASES[name]
    rng = np.random.default_rng(5)
    args = [make(rng, 3) for make in makers]
    frozen = [np.broadcast_to(a, a.shape) for a in args]  # read-only views
    for out in _outputs(fn(*frozen)):
        assert out.flags.writeable
        assert not any(np.shares_memory(out, a) for a in args)


def test_unbatched_results_are_zero_dimensional_arrays():
    R = np.eye(3)
    for fn in (g.rotation_error_deg, g.position_error, g.translation_direction_error_deg):
        x = np.ones(3) if fn is not g.rotation_error_deg else R
        out = fn(x, x)
        assert type(out) is np.ndarray and out.shape == ()


# -- errors: the same exception and message on both paths -----------------------------------------


def _error(fn, *args, **kwargs) -> Exception:
    try:
        fn(*args, **kwargs)
    except Exception as exc:
        return exc
    raise AssertionError(f"{fn} accepted its arguments")


def _same_error(fn, *args, **kwargs) -> Exception:
    fast = _error(fn, *args, **kwargs)
    with torch_reference():
        reference = _error(fn, *args, **kwargs)
    assert type(fast) is type(reference)
    assert str(fast) == str(reference)
    return fast


BAD_CALLS = {
    "rot6d_to_matrix": (g.rot6d_to_matrix, [np.ones(5)]),
    "rot9d_to_matrix": (g.rot9d_to_matrix, [np.ones((3, 3))]),
    "project_to_so3": (g.project_to_so3, [np.ones(9)]),
    "quat_normalize": (g.quat_normalize, [np.ones(3)]),
    "quat_normalize-zero": (g.quat_normalize, [np.zeros((2, 4))]),
    "quat_to_matrix": (g.quat_to_matrix, [np.ones((2, 3))]),
    "quat_to_matrix-zero": (g.quat_to_matrix, [np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]])]),
    "matrix_to_quat": (g.matrix_to_quat, [np.ones((4, 4))]),
    "axis_angle_to_matrix": (g.axis_angle_to_matrix, [np.ones(4)]),
    "matrix_to_axis_angle": (g.matrix_to_axis_angle, [np.ones(3)]),
    "interpolate_rotation-shape": (g.interpolate_rotation, [np.ones(9), np.eye(3)]),
    "interpolate_rotation-batch": (
        g.interpolate_rotation,
        [np.ones((2, 3, 3)), np.ones((3, 3, 3))],
    ),
    "make_pose-R": (g.make_pose, [np.eye(4), np.ones(3)]),
    "make_pose-t": (g.make_pose, [np.eye(3), np.ones(4)]),
    "make_pose-batch": (g.make_pose, [np.ones((2, 3, 3)), np.ones((3, 3))]),
    "compose": (g.compose, [np.eye(4), np.eye(3)]),
    "compose-batch": (g.compose, [np.ones((2, 4, 4)), np.ones((4, 4, 4))]),
    "invert": (g.invert, [np.eye(3)]),
    "relative_pose": (g.relative_pose, [np.eye(4), np.eye(3)]),
    "relative_pose-frame": (lambda a, b: g.relative_pose(a, b, frame="map"), [np.eye(4)] * 2),
    "apply_relative_pose": (g.apply_relative_pose, [np.eye(4), np.eye(3), np.ones(2)]),
    "apply_relative_pose-batch": (
        g.apply_relative_pose,
        [np.ones((2, 4, 4)), np.ones((3, 3, 3)), np.ones(3)],
    ),
    "apply_relative_pose-frame": (
        lambda T, R, t: g.apply_relative_pose(T, R, t, frame="cam"),
        [np.eye(4), np.eye(3), np.ones(3)],
    ),
    "pose_from_quat_translation": (g.pose_from_quat_translation, [np.ones(4), np.ones(2)]),
    "pose_to_quat_translation": (g.pose_to_quat_translation, [np.eye(3)]),
    "position_error": (g.position_error, [np.ones((2, 3)), np.ones((3, 3))]),
    "rotation_error_deg": (g.rotation_error_deg, [np.eye(3), np.ones(9)]),
    "translation_direction_error_deg": (
        g.translation_direction_error_deg,
        [np.ones(2), np.ones(3)],
    ),
    "chordal_mean_rotation-empty": (g.chordal_mean_rotation, [np.ones((0, 3, 3))]),
    "chordal_mean_rotation-weights": (g.chordal_mean_rotation, [np.ones((2, 3, 3)), np.ones(3)]),
    "robust_mean_rotation-nan": (
        g.robust_mean_rotation,
        [np.full((2, 3, 3), np.nan), np.ones(2)],
    ),
    "robust_mean_rotation-negative": (
        g.robust_mean_rotation,
        [np.stack([np.eye(3)] * 2), np.array([1.0, -1.0])],
    ),
    "robust_mean_rotation-batch": (
        g.robust_mean_rotation,
        [np.ones((2, 3, 3, 3)), np.ones((4, 3))],
    ),
    "robust_mean_position-shape": (g.robust_mean_position, [np.ones((3, 2)), None]),
    "robust_mean_position-zero_sum": (g.robust_mean_position, [np.ones((3, 3)), np.zeros(3)]),
    "robust_mean_position-inf_weight": (
        g.robust_mean_position,
        [np.ones((3, 3)), np.array([1.0, np.inf, 1.0])],
    ),
}


@pytest.mark.parametrize("name", BAD_CALLS)
def test_bad_inputs_raise_the_same_error_on_both_paths(name):
    fn, args = BAD_CALLS[name]
    error = _same_error(fn, *args)
    assert isinstance(error, ValueError)


def test_svd_of_non_finite_input_fails_alike_on_both_paths():
    # LAPACK gives up on an all-NaN matrix and returns NaN for a single inf; torch raises its
    # LinAlgError where numpy raises its own (a ValueError): the numpy path raises torch's
    nan, one_inf = np.full((3, 3), np.nan), np.eye(3)
    one_inf[1, 2] = np.inf
    for fn, shape in ((g.project_to_so3, (3, 3)), (g.rot9d_to_matrix, (9,))):
        assert isinstance(_same_error(fn, nan.reshape(shape)), torch.linalg.LinAlgError)
        with np.errstate(invalid="ignore"):
            assert np.isnan(_assert_paths_agree(fn, one_inf.reshape(shape))[0]).all()


def test_bad_calls_raise_the_same_type_error():
    assert isinstance(_same_error(g.make_pose, np.eye(3)), TypeError)  # missing t
    assert isinstance(_same_error(g.make_pose, np.eye(3), np.ones(3), np.ones(3)), TypeError)
    assert isinstance(_same_error(g.make_pose, np.eye(3), np.ones(3), s=1), TypeError)
    assert isinstance(_same_error(g.make_pose, np.eye(3), np.ones(3), R=np.eye(3)), TypeError)


def test_keyword_arguments_reach_the_numpy_implementation():
    rng = np.random.default_rng(6)
    T, R, t = _poses(rng, 2), _rotations(rng, 2), rng.normal(size=(2, 3))
    expected = g.apply_relative_pose(T, R, t, "world")
    for call in (
        lambda: g.apply_relative_pose(T, R, t_rel=t, frame="world"),
        lambda: g.apply_relative_pose(frame="world", t_rel=t, R_rel=R, world_from_ref=T),
    ):
        np.testing.assert_array_equal(call(), expected)
    with torch_reference():
        np.testing.assert_allclose(g.apply_relative_pose(T, R, t, "world"), expected, atol=1e-12)


# -- the delicate cases ---------------------------------------------------------------------------


def _rodrigues(axis, angle):
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


HALF_TURNS = [np.diag(d).astype(float) for d in ((1, -1, -1), (-1, 1, -1), (-1, -1, 1))]
# around matrix_to_axis_angle's series threshold (2e-4 rad), axis_angle_to_matrix's (1e-3), π
NEAR_ANGLES = [0.0, 1e-12, 1e-8, 3e-5, 1.99e-4, 2.01e-4, 9.99e-4, 1.001e-3, 0.5]
NEAR_ANGLES += [math.pi - 1e-3, math.pi - 1e-7]
AXES = [[1, 0, 0], [0, -1, 0], [0, 0, 1], [0.3, -0.5, 0.8], [-1, -1, 1]]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_rotations_near_zero_and_pi(dtype):
    R = np.stack([_rodrigues(a, t) for a in AXES for t in NEAR_ANGLES] + HALF_TURNS).astype(dtype)
    q = _assert_paths_agree(g.matrix_to_quat, R)[0]
    v = _assert_paths_agree(g.matrix_to_axis_angle, R)[0]
    _assert_paths_agree(g.axis_angle_to_matrix, v)
    _assert_paths_agree(g.quat_to_matrix, q)
    _assert_paths_agree(g.rotation_error_deg, R, R[::-1])
    _assert_paths_agree(g.rotation_error_deg, R, R)
    # exact half turns: the sign rule of matrix_to_quat picks the axis, on both paths
    np.testing.assert_array_equal(q[-3:], np.eye(4)[1:])
    np.testing.assert_array_equal(v[-3:], math.pi * np.eye(3, dtype=dtype))


@pytest.mark.parametrize("angle_sq", [0.0, 1e-14, 1e-7, 9.99e-7, 1.01e-6, 1e-4])
def test_axis_angle_series_branches(angle_sq):
    rng = np.random.default_rng(8)
    v = rng.normal(size=(4, 3))
    v *= math.sqrt(angle_sq) / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
    v[0] = 0.0
    R = _assert_paths_agree(g.axis_angle_to_matrix, v)[0]
    _assert_paths_agree(g.matrix_to_axis_angle, R)


@pytest.mark.parametrize("branch", ["w", "x", "y", "z"])
def test_every_shepperd_branch(branch):
    axis = {"w": [0.2, -0.3, 0.9], "x": [1, 0.1, -0.2], "y": [0.1, -1, 0.2], "z": [-0.2, 0.1, 1]}
    angles = [0.3, 1.0] if branch == "w" else [math.radians(a) for a in (150, 170, 179.9, 180)]
    R = np.stack([_rodrigues(axis[branch], a) for a in angles])
    four_sq = np.concatenate([1 + np.trace(R, axis1=-2, axis2=-1)[:, None], 1 + 2 * np.diagonal(
        R, axis1=-2, axis2=-1) - np.trace(R, axis1=-2, axis2=-1)[:, None]], -1)  # fmt: skip
    assert (four_sq.argmax(-1) == "wxyz".index(branch)).all()
    _assert_paths_agree(g.matrix_to_quat, R)
    _assert_paths_agree(g.matrix_to_axis_angle, R)


def test_zero_length_directions_give_nan():
    t_est = np.array([[0.0, 0, 0], [1, 2, 3], [1, 0, 0], [-1, 0, 2]])
    t_gt = np.array([[1.0, 0, 0], [0, 0, 0], [0, 1, 0], [2, 0, 0]])
    angle = _assert_paths_agree(g.translation_direction_error_deg, t_est, t_gt)[0]
    np.testing.assert_array_equal(np.isnan(angle), [True, True, False, False])


def test_degenerate_gram_schmidt():
    d6 = np.array(
        [
            [0, 0, 0, 1, 2, 3],  # a1 = 0
            [1, 0, 0, 2, 0, 0],  # a2 parallel to a1 (exactly)
            [0, 0, 0, 0, 0, 0],  # both zero
            [1e-30, 0, 0, 0, 1e-30, 0],  # below normalize's eps
            [3, 0, 0, 0, 0, 5],
        ],
        dtype=float,
    )
    for dtype in (np.float32, np.float64):
        R = _assert_paths_agree(g.rot6d_to_matrix, d6.astype(dtype), tol=0)[0]
        assert np.isfinite(R).all()


PROJECTION_CASES = {
    "reflection": np.diag([2.0, 1.0, -0.5]),
    "rotated_reflection": _rodrigues([1, 2, 3], 0.7) @ np.diag([3.0, 2.0, -1.0]),
    "rank_two": np.diag([2.0, 1.0, 0.0]) @ _rodrigues([0, 1, 1], 0.4),
    "rank_two_reflected": _rodrigues([1, 0, 1], 1.1) @ np.diag([2.0, -1.0, 0.0]),
    "scaled_rotation": 3.0 * _rodrigues([1, -1, 0], 2.0),
    "identity_times_c": 0.25 * np.eye(3),
    "equal_singular_values_two": _rodrigues([0, 0, 1], 0.3) @ np.diag([2.0, 1.0, 1.0]),
    "tiny": 1e-150 * _rodrigues([2, 1, 0], 0.5),
}


@pytest.mark.parametrize("name", PROJECTION_CASES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_project_to_so3_signs_and_degeneracy(name, dtype):
    M = PROJECTION_CASES[name]
    if dtype is np.float32 and name == "tiny":
        pytest.skip("underflows in float32")
    R = _assert_paths_agree(g.project_to_so3, M.astype(dtype))[0]
    assert abs(np.linalg.det(R.astype(float)) - 1) < 10 * TOLERANCE[dtype][1]


def test_project_to_so3_where_the_nearest_rotation_is_not_unique():
    # s2 == s3 with a reflection: every rotation about the first axis by π is nearest. Both paths
    # return a rotation at the same (smallest) distance, not necessarily the same one.
    M = np.diag([1.0, 1.0, -1.0])
    for R in (g.project_to_so3(M), _torch_path(g.project_to_so3, M)):
        assert abs(np.linalg.det(R) - 1) < 1e-12
        np.testing.assert_allclose(np.linalg.norm(R - M), 2.0, atol=1e-12)


def _torch_path(fn, *args):
    with torch_reference():
        return fn(*args)


@pytest.mark.parametrize("angle_deg", [1e-6, 30.0, 179.0, 180.0 - 1e-4])
def test_interpolation_up_to_near_half_turns(angle_deg):
    rng = np.random.default_rng(9)
    R_a = _rotations(rng, 4)
    axes = rng.normal(size=(4, 3))
    v = math.radians(angle_deg) * axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    R_b = R_a @ g.axis_angle_to_matrix(v)
    for w in (0.0, 0.25, 0.5, 1.0):
        _assert_paths_agree(lambda a, b, w=w: g.interpolate_rotation(a, b, w), R_a, R_b)


def test_robust_means_select_the_same_inliers():
    rng = np.random.default_rng(10)
    Rs, ts, w = _candidate_rotations(rng, 20), _candidate_positions(rng, 20), _weights(rng, 20)
    for threshold in (0.5, 5.0, 15.0, 90.0):
        inliers = _assert_paths_agree(
            lambda a, b, t=threshold: g.robust_mean_rotation(a, b, threshold_deg=t), Rs, w
        )[1]
        assert inliers.any(-1).all()
    for threshold in (0.01, 0.5, 5.0):
        _assert_paths_agree(
            lambda a, b, t=threshold: g.robust_mean_position(a, b, threshold_m=t), ts, w
        )
    _assert_paths_agree(lambda a: g.robust_mean_rotation(a, max_iter=0), Rs[:, :1])


# -- property tests (hypothesis) ------------------------------------------------------------------

UNIT = st.floats(-1.0, 1.0, allow_nan=False)
QUATERNIONS = st.tuples(UNIT, UNIT, UNIT, UNIT).filter(lambda q: sum(c * c for c in q) > 1e-6)
ANGLES = st.one_of(
    st.floats(0.0, 1e-3),
    st.floats(0.0, math.pi),
    st.floats(math.pi - 1e-6, math.pi),
)
AXES_ST = st.tuples(UNIT, UNIT, UNIT).filter(lambda a: sum(c * c for c in a) > 1e-4)


@PROPERTIES
@given(st.lists(QUATERNIONS, min_size=1, max_size=5), st.sampled_from([np.float32, np.float64]))
def test_property_quaternion_round_trip_agrees(quats, dtype):
    q = np.array(quats, dtype=dtype)
    R = _assert_paths_agree(g.quat_to_matrix, q)[0]
    _assert_paths_agree(g.matrix_to_quat, R)
    _assert_paths_agree(g.matrix_to_axis_angle, R)
    _assert_paths_agree(g.pose_from_quat_translation, q, np.ones(3, dtype))


@PROPERTIES
@given(st.lists(st.tuples(AXES_ST, ANGLES), min_size=1, max_size=5))
def test_property_rotation_vectors_agree(pairs):
    v = np.array([np.array(a) / np.linalg.norm(a) * t for a, t in pairs])
    R = _assert_paths_agree(g.axis_angle_to_matrix, v)[0]
    back = _assert_paths_agree(g.matrix_to_axis_angle, R)[0]
    # angles below π come back as they went in
    below = np.linalg.norm(v, axis=-1) < math.pi - 1e-5
    np.testing.assert_allclose(back[below], v[below], atol=1e-6)
    _assert_paths_agree(g.rotation_error_deg, R, np.eye(3))


@PROPERTIES
@given(st.lists(st.tuples(*[UNIT] * 6), min_size=1, max_size=5))
def test_property_rot6d_agrees(rows):
    _assert_paths_agree(g.rot6d_to_matrix, np.array(rows), tol=1e-9)


@PROPERTIES
@given(st.lists(st.tuples(*[UNIT] * 9), min_size=1, max_size=4))
def test_property_project_to_so3_agrees(rows):
    M = np.array(rows).reshape(-1, 3, 3)
    s = np.linalg.svd(M, compute_uv=False)
    gaps = np.minimum(s[:, 0] - s[:, 1], s[:, 1] - s[:, 2])
    # where two singular values nearly coincide the projection is ill-conditioned in both paths
    if (gaps > 1e-3).all() and (s[:, 1] > 1e-3).all():
        _assert_paths_agree(g.project_to_so3, M, tol=1e-9)


# -- the decorator and helpers --------------------------------------------------------------------


def test_numpy_impl_must_have_the_same_parameters():
    def body(R, w=0.5):
        return R

    def impl(R, w=0.25):
        return R

    with pytest.raises(TypeError, match="must have the parameters"):
        numpy_or_torch("R", numpy_impl=impl)(body)

    def star(*R):
        return R

    with pytest.raises(TypeError, match="plain parameters"):
        numpy_or_torch(numpy_impl=star)(star)


def test_torch_reference_is_scoped_and_nests():
    assert not _dispatch._TORCH_REFERENCE.get()
    with torch_reference():
        with torch_reference():
            assert _dispatch._TORCH_REFERENCE.get()
        assert _dispatch._TORCH_REFERENCE.get()
    assert not _dispatch._TORCH_REFERENCE.get()


SHAPES = st.lists(st.integers(0, 3), max_size=4).map(tuple)


@PROPERTIES
@given(st.lists(SHAPES, min_size=1, max_size=3))
def test_broadcast_batch_on_numpy_follows_torch(shapes):
    arrays = {f"x{i}": (np.empty((*s, 3)), 1) for i, s in enumerate(shapes)}
    tensors = {n: (torch.empty(a.shape), k) for n, (a, k) in arrays.items()}
    try:
        expected = broadcast_batch(**tensors)
    except ValueError as exc:
        with pytest.raises(ValueError, match="batch dimensions do not broadcast") as fast:
            broadcast_batch(**arrays)
        assert str(fast.value) == str(exc)
    else:
        got = broadcast_batch(**arrays)
        assert type(got) is tuple and got == tuple(expected)


def test_small_and_large_weiszfeld_agree():
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 5, 16):
        for scale in (1e-3, 1.0, 100.0):
            ts, w = rng.normal(scale=scale, size=(n, 3)), rng.uniform(0.1, 2.0, size=n)
            point = np.average(ts, axis=0, weights=w)
            s = max(float(np.abs(ts).max()), 1.0)
            args = (ts, w, point, 1e-12 * s, 1e-10 * s, 100)
            scalar, vector = averaging._weiszfeld_scalar(*args), averaging._weiszfeld_numpy(*args)
            assert scalar.dtype == vector.dtype
            np.testing.assert_allclose(scalar, vector, rtol=0, atol=1e-12 * s)
    # every coefficient w_i / distance underflows to 0: numpy's 0 / 0, a NaN point
    ts, w = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]]), np.full(3, 5e-324)
    args = (ts, w, np.full(3, 10.0), 1e-12, 1e-10, 100)
    with np.errstate(invalid="ignore"):
        assert np.isnan(averaging._weiszfeld_numpy(*args)).all()
    assert np.isnan(averaging._weiszfeld_scalar(*args)).all()
