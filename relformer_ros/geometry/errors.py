"""Pose error metrics: position error in metres, rotation and direction errors in degrees."""

from __future__ import annotations

import math

import numpy as np
import torch

from relformer_ros.geometry import _errors_np as _on_numpy
from relformer_ros.geometry._dispatch import Array, broadcast_batch, check_shape, numpy_or_torch
from relformer_ros.geometry._errors_np import DEG_PER_RAD as _DEG_PER_RAD


@numpy_or_torch("t_est", "t_gt", numpy_impl=_on_numpy.position_error)
def position_error(t_est: Array, t_gt: Array) -> Array:
    """Euclidean distance (...,) between positions (..., 3), in their unit (metres)."""
    check_shape(t_est, "t_est", (3,))
    check_shape(t_gt, "t_gt", (3,))
    broadcast_batch(t_est=(t_est, 1), t_gt=(t_gt, 1))
    return torch.linalg.vector_norm(t_est - t_gt, dim=-1)


@numpy_or_torch("R_est", "R_gt", numpy_impl=_on_numpy.rotation_error_deg)
def rotation_error_deg(R_est: Array, R_gt: Array) -> Array:
    """Geodesic angle (...,) in degrees, in [0, 180], of ``R_estᵀ R_gt`` for rotations (..., 3, 3).

    Uses ``atan2(|vee(M - Mᵀ)|, tr(M) - 1)`` rather than ``arccos((tr(M) - 1) / 2)``: no clamping
    is needed and tiny angles (where arccos loses half the digits) stay accurate.
    """
    check_shape(R_est, "R_est", (3, 3))
    check_shape(R_gt, "R_gt", (3, 3))
    broadcast_batch(R_est=(R_est, 2), R_gt=(R_gt, 2))
    M = R_est.transpose(-1, -2) @ R_gt
    trace = M.diagonal(dim1=-2, dim2=-1).sum(-1)
    skew = torch.stack(
        (M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]), -1
    )
    return torch.atan2(torch.linalg.vector_norm(skew, dim=-1), trace - 1) * _DEG_PER_RAD


@numpy_or_torch("t_est", "t_gt", numpy_impl=_on_numpy.translation_direction_error_deg)
def translation_direction_error_deg(t_est: Array, t_gt: Array) -> Array:
    """Angle (...,) in degrees, in [0, 180], between vectors (..., 3).

    NaN where either vector has zero length (the direction is undefined).
    """
    check_shape(t_est, "t_est", (3,))
    check_shape(t_gt, "t_gt", (3,))
    broadcast_batch(t_est=(t_est, 1), t_gt=(t_gt, 1))
    t_est, t_gt = torch.broadcast_tensors(t_est, t_gt)
    cross = torch.linalg.vector_norm(torch.linalg.cross(t_est, t_gt, dim=-1), dim=-1)
    angle = torch.atan2(cross, (t_est * t_gt).sum(-1)) * _DEG_PER_RAD
    degenerate = (t_est == 0).all(-1) | (t_gt == 0).all(-1)
    return torch.where(degenerate, torch.full_like(angle, math.nan), angle)


def pose_errors(world_from_est: np.ndarray, world_from_gt: np.ndarray) -> tuple[np.ndarray, ...]:
    """Position (m) and rotation (deg) errors of estimated camera poses.

    Args:
        world_from_est: (N, 4, 4) estimated camera-to-world poses.
        world_from_gt: (N, 4, 4) ground-truth camera-to-world poses.
    Returns:
        (position_error (N,), rotation_error (N,)).
    """
    est = np.asarray(world_from_est, dtype=np.float64)
    gt = np.asarray(world_from_gt, dtype=np.float64)
    if est.shape != gt.shape or est.shape[-2:] != (4, 4):
        raise ValueError(f"expected two (N, 4, 4) pose arrays, got {est.shape} and {gt.shape}")
    pos = position_error(est[..., :3, 3], gt[..., :3, 3])
    rot = rotation_error_deg(est[..., :3, :3], gt[..., :3, :3])
    return np.asarray(pos), np.asarray(rot)
