"""Numpy implementations of the error metrics of `errors` (same contracts)."""

from __future__ import annotations

import math

import numpy as np

from relformer_ros.geometry import _rotations_np as rot
from relformer_ros.geometry._dispatch import broadcast_batch, check_shape

DEG_PER_RAD = 180.0 / math.pi


def position_error(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    check_shape(t_est, "t_est", (3,))
    check_shape(t_gt, "t_gt", (3,))
    broadcast_batch(t_est=(t_est, 1), t_gt=(t_gt, 1))
    d = t_est - t_gt
    return np.sqrt((d * d).sum(-1))


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    check_shape(R_est, "R_est", (3, 3))
    check_shape(R_gt, "R_gt", (3, 3))
    broadcast_batch(R_est=(R_est, 2), R_gt=(R_gt, 2))
    M = rot.transpose(R_est) @ R_gt
    trace = M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2]
    s0, s1, s2 = (
        M[..., 2, 1] - M[..., 1, 2],
        M[..., 0, 2] - M[..., 2, 0],
        M[..., 1, 0] - M[..., 0, 1],
    )
    return np.arctan2(np.sqrt(s0 * s0 + s1 * s1 + s2 * s2), trace - 1) * DEG_PER_RAD


def translation_direction_error_deg(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    check_shape(t_est, "t_est", (3,))
    check_shape(t_gt, "t_gt", (3,))
    broadcast_batch(t_est=(t_est, 1), t_gt=(t_gt, 1))
    t_est, t_gt = np.broadcast_arrays(t_est, t_gt)
    c = rot.cross(t_est, t_gt)
    angle = np.arctan2(np.sqrt((c * c).sum(-1)), (t_est * t_gt).sum(-1)) * DEG_PER_RAD
    degenerate = (t_est == 0).all(-1) | (t_gt == 0).all(-1)
    return np.where(degenerate, np.nan, angle).astype(angle.dtype, copy=False)
