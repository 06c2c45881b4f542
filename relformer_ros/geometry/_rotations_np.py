"""Numpy implementations of the per-frame rotation functions of `rotations` (same contracts).

Each mirrors the torch body operation for operation, so that both paths take the same branches
(Taylor series, Shepperd's largest component, signs) on the same inputs. Inputs are float32 or
float64 arrays, already converted by `numpy_or_torch`; constants take the input's dtype.
"""

from __future__ import annotations

import numpy as np
import torch

from relformer_ros.geometry._dispatch import broadcast_batch, check_shape

# Below these squared magnitudes the closed forms lose accuracy and Taylor series take over
# (in both paths: `rotations` imports them from here).
SMALL_ANGLE_SQ = 1e-6  # |rotation vector|^2, i.e. angles below 1e-3 rad
SMALL_SIN_SQ = 1e-8  # |quaternion vector part|^2, i.e. angles below 2e-4 rad


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt((x * x).sum(-1, keepdims=True))


def _normalize(x: np.ndarray) -> np.ndarray:
    # torch.nn.functional.normalize(x, dim=-1, eps=1e-12)
    return x / np.maximum(_norm(x), x.dtype.type(1e-12))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross takes ~24 µs on (3, 3) arrays, this ~10 µs
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), -1)


def transpose(M: np.ndarray) -> np.ndarray:
    return np.swapaxes(M, -1, -2)


# Small arrays cost ~1 µs per numpy call whatever their size (np.stack ~8 µs), so the functions
# below gather entries with one `take` from a pool of candidates where they can. Signs are float32
# (exact, and they never raise a float32 input's dtype).
_SKEW_ENTRIES = np.array([0, 3, 2, 3, 0, 1, 2, 1, 0])  # of (0, x, y, z), row-major
_SKEW_SIGNS = np.array([1, -1, 1, 1, 1, -1, -1, 1, 1], dtype=np.float32)


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` (..., 3, 3) of (..., 3): rows (0, -z, y), (z, 0, -x), (-y, x, 0)."""
    pool = np.concatenate((np.zeros((*v.shape[:-1], 1), dtype=v.dtype), v), -1)
    return (pool.take(_SKEW_ENTRIES, -1) * _SKEW_SIGNS).reshape(*v.shape[:-1], 3, 3)


def rot6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    check_shape(d6, "d6", (6,))
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = _normalize(a1)
    b2 = _normalize(a2 - (b1 * a2).sum(-1, keepdims=True) * b1)
    return np.stack((b1, b2, cross(b1, b2)), -1)


def rot9d_to_matrix(d9: np.ndarray) -> np.ndarray:
    check_shape(d9, "d9", (9,))
    return nearest_rotation(d9.reshape(*d9.shape[:-1], 3, 3))


_SVD_FAILED = (
    "linalg.svd: The algorithm failed to converge because the input matrix contained non-finite "
    "values."
)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """``U diag(1, 1, det(U Vᵀ)) Vᵀ`` for ``M = U S Vᵀ`` (the forward of `_NearestRotation`)."""
    try:
        U, _, Vh = np.linalg.svd(M)
    except np.linalg.LinAlgError as exc:
        # LAPACK gives up (e.g. on an all-NaN matrix) in both paths; torch raises this error
        raise torch.linalg.LinAlgError(
            _SVD_FAILED if not np.isfinite(M).all() else str(exc)
        ) from None
    # The sign of the last column does not depend on the SVD's sign choices: flipping u_i and
    # v_i together leaves both U Vᵀ and its determinant unchanged.
    U[..., :, 2] *= np.linalg.det(U @ Vh)[..., None]
    return U @ Vh


def project_to_so3(M: np.ndarray) -> np.ndarray:
    check_shape(M, "M", (3, 3))
    return nearest_rotation(M)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    check_shape(q, "q", (4,))
    norm = _norm(q)
    if (norm == 0).any():
        raise ValueError("q contains a zero quaternion, which is not a rotation")
    return q / norm


# quat_to_matrix from the products q_i q_j (flattened, index 4 i + j; w, x, y, z = 0..3):
# diagonal 1 - 2 (a + b), off-diagonal 2 (c ± d), as the torch body writes them.
_DIAG_A, _DIAG_B = np.array([10, 5, 5]), np.array([15, 15, 10])  # yy, xx, xx / zz, zz, yy
_OFF_C = np.array([6, 7, 6, 11, 7, 11])  # xy, xz, xy, yz, xz, yz
_OFF_D = np.array([3, 2, 3, 1, 2, 1])  # wz, wy, wz, wx, wy, wx
_OFF_SIGNS = np.array([-1, 1, 1, -1, -1, 1], dtype=np.float32)
# row-major (3, 3) from (d00, d11, d22, r01, r02, r10, r12, r20, r21)
_MATRIX_ENTRIES = np.array([0, 3, 4, 5, 1, 6, 7, 8, 2])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = quat_normalize(q)
    products = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
    diagonal = 1 - 2 * (products.take(_DIAG_A, -1) + products.take(_DIAG_B, -1))
    off = 2 * (products.take(_OFF_C, -1) + products.take(_OFF_D, -1) * _OFF_SIGNS)
    pool = np.concatenate((diagonal, off), -1)
    return pool.take(_MATRIX_ENTRIES, -1).reshape(*q.shape[:-1], 3, 3)


def _canonical_sign(q: np.ndarray) -> np.ndarray:
    # Flip so that the first non-zero component (w, then x, y, z) of each row is positive.
    if (q[:, 0] > 0).all():
        return q
    first = (q != 0).argmax(-1)
    lead = q[np.arange(len(q)), first]
    return np.where(lead[:, None] < 0, -q, q)


# matrix_to_quat's inputs gathered in one array: 4w², 4x², 4y², 4z² (from the diagonal with
# these signs), then 4wx, 4wy, 4wz (differences) and 4xy, 4xz, 4yz (sums) of off-diagonals.
_DIAGONAL_SIGNS = np.array([[1, 1, -1, -1], [1, -1, 1, -1], [1, -1, -1, 1]], dtype=np.int8)
_MINUEND, _SUBTRAHEND = np.array([7, 2, 3]), np.array([5, 6, 1])  # r21, r02, r10 / r12, r20, r01
_AUGEND, _ADDEND = np.array([1, 2, 5]), np.array([3, 6, 7])  # r01, r02, r12 / r10, r20, r21
# Row k of 4 q_k q for k = w, x, y, z, as columns of that array.
_ROWS = np.array([[0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3]])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    check_shape(R, "R", (3, 3))
    m = R.reshape(-1, 9)
    one = R.dtype.type(1)
    # ((1 ± r00) ± r11) ± r22: the torch body's order of additions, and exact sign flips
    four_sq = one + m[:, 0:1] * _DIAGONAL_SIGNS[0]
    four_sq = four_sq + m[:, 4:5] * _DIAGONAL_SIGNS[1]
    four_sq = four_sq + m[:, 8:9] * _DIAGONAL_SIGNS[2]
    pool = np.concatenate(
        (
            four_sq,
            m.take(_MINUEND, axis=1) - m.take(_SUBTRAHEND, axis=1),
            m.take(_AUGEND, axis=1) + m.take(_ADDEND, axis=1),
        ),
        axis=1,
    )
    rows = np.arange(len(m))
    branch = four_sq.argmax(-1)
    q = pool[rows[:, None], _ROWS[branch]] / (2 * np.sqrt(four_sq[rows, branch]))[:, None]
    return _canonical_sign(_normalize(q)).reshape(*R.shape[:-2], 4)


def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    check_shape(v, "v", (3,))
    theta_sq = (v * v).sum(-1)
    small = theta_sq < SMALL_ANGLE_SQ
    safe_sq = np.where(small, 1, theta_sq).astype(v.dtype, copy=False)
    theta = np.sqrt(safe_sq)
    a, b = np.sin(theta) / theta, 2 * np.sin(theta / 2) ** 2 / safe_sq
    if small.any():
        a = np.where(small, 1 - theta_sq / 6 + theta_sq**2 / 120, a)
        b = np.where(small, 0.5 - theta_sq / 24 + theta_sq**2 / 720, b)
    K = skew(v)
    eye = np.eye(3, dtype=v.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    q = matrix_to_quat(R)
    w, xyz = q[..., 0], q[..., 1:]
    sin_sq = (xyz * xyz).sum(-1)
    small = sin_sq < SMALL_SIN_SQ
    sin_half = np.sqrt(np.where(small, 1, sin_sq).astype(q.dtype, copy=False))
    factor = 2 * np.arctan2(sin_half, w) / sin_half
    if small.any():
        # the series only where it is used: w is 0 at 180°
        w_small = np.where(small, w, 1).astype(q.dtype, copy=False)
        factor = np.where(small, 2 / w_small - 2 * sin_sq / (3 * w_small**3), factor)
    return xyz * factor[..., None]


def interpolate_rotation(R_a: np.ndarray, R_b: np.ndarray, w: float = 0.5) -> np.ndarray:
    check_shape(R_a, "R_a", (3, 3))
    check_shape(R_b, "R_b", (3, 3))
    broadcast_batch(R_a=(R_a, 2), R_b=(R_b, 2))
    delta = matrix_to_axis_angle(transpose(R_a) @ R_b)
    return R_a @ axis_angle_to_matrix(delta.dtype.type(w) * delta)
