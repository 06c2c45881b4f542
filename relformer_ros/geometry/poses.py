"""Rigid poses as (..., 4, 4) matrices named by frames (``world_from_cam``), and relative poses.

``a_from_b`` maps coordinates in frame b to frame a; ``world_from_cam`` is camera-to-world and its
translation is the camera centre in the world.
"""

from __future__ import annotations

import numpy as np
import torch

from relformer_ros.geometry import _poses_np as _on_numpy
from relformer_ros.geometry._dispatch import Array, broadcast_batch, check_shape, numpy_or_torch
from relformer_ros.geometry._poses_np import FRAMES as FRAMES
from relformer_ros.geometry._poses_np import check_frame as _check_frame
from relformer_ros.geometry.rotations import matrix_to_quat, quat_to_matrix


@numpy_or_torch("R", "t", numpy_impl=_on_numpy.make_pose)
def make_pose(R: Array, t: Array) -> Array:
    """Pose (..., 4, 4) from rotation (..., 3, 3) and translation (..., 3); batch dims broadcast."""
    check_shape(R, "R", (3, 3))
    check_shape(t, "t", (3,))
    batch = broadcast_batch(R=(R, 2), t=(t, 1))
    top = torch.cat((R.expand(*batch, 3, 3), t.expand(*batch, 3)[..., None]), dim=-1)
    bottom = torch.zeros(*batch, 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


@numpy_or_torch("T")
def pose_rotation(T: Array) -> Array:
    """Rotation block (..., 3, 3) of a pose (..., 4, 4)."""
    check_shape(T, "T", (4, 4))
    return T[..., :3, :3]


@numpy_or_torch("T")
def pose_translation(T: Array) -> Array:
    """Translation (..., 3) of a pose (..., 4, 4)."""
    check_shape(T, "T", (4, 4))
    return T[..., :3, 3]


@numpy_or_torch("a_from_b", "b_from_c", numpy_impl=_on_numpy.compose)
def compose(a_from_b: Array, b_from_c: Array) -> Array:
    """``a_from_c = a_from_b @ b_from_c`` for poses (..., 4, 4); batch dims broadcast."""
    check_shape(a_from_b, "a_from_b", (4, 4))
    check_shape(b_from_c, "b_from_c", (4, 4))
    broadcast_batch(a_from_b=(a_from_b, 2), b_from_c=(b_from_c, 2))
    return a_from_b @ b_from_c


@numpy_or_torch("a_from_b", numpy_impl=_on_numpy.invert)
def invert(a_from_b: Array) -> Array:
    """Rigid inverse ``b_from_a = [Rᵀ, -Rᵀ t]`` of a pose (..., 4, 4)."""
    check_shape(a_from_b, "a_from_b", (4, 4))
    R_inv = a_from_b[..., :3, :3].transpose(-1, -2)
    return make_pose(R_inv, -(R_inv @ a_from_b[..., :3, 3:4])[..., 0])


@numpy_or_torch("world_from_ref", "world_from_query", numpy_impl=_on_numpy.relative_pose)
def relative_pose(
    world_from_ref: Array, world_from_query: Array, frame: str = "reference"
) -> tuple[Array, Array]:
    """Relative rotation and translation of a query camera with respect to a reference camera.

    Args:
        world_from_ref: (..., 4, 4) reference camera-to-world pose.
        world_from_query: (..., 4, 4) query camera-to-world pose.
        frame: where the translation is expressed. ``"world"``: ``t_query - t_ref`` (the paper's
            Δx = x2 - x1, changes under a change of world frame); ``"reference"``:
            ``R_refᵀ (t_query - t_ref)``, the translation of ``ref_from_query`` (invariant).

    Returns:
        ``R_rel = R_refᵀ R_query`` (..., 3, 3) and ``t_rel`` (..., 3).
    """
    check_shape(world_from_ref, "world_from_ref", (4, 4))
    check_shape(world_from_query, "world_from_query", (4, 4))
    broadcast_batch(world_from_ref=(world_from_ref, 2), world_from_query=(world_from_query, 2))
    _check_frame(frame)
    R_ref_inv = world_from_ref[..., :3, :3].transpose(-1, -2)
    R_rel = R_ref_inv @ world_from_query[..., :3, :3]
    t_rel = world_from_query[..., :3, 3] - world_from_ref[..., :3, 3]
    if frame == "reference":
        t_rel = (R_ref_inv @ t_rel[..., None])[..., 0]
    return R_rel, t_rel


@numpy_or_torch("world_from_ref", "R_rel", "t_rel", numpy_impl=_on_numpy.apply_relative_pose)
def apply_relative_pose(
    world_from_ref: Array, R_rel: Array, t_rel: Array, frame: str = "reference"
) -> Array:
    """Query pose from a reference pose and a relative pose; the inverse of `relative_pose`.

    ``R_query = R_ref R_rel`` and ``t_query = t_ref + t_rel`` (frame ``"world"``, the paper's
    x2 = x1 + Δx) or ``t_query = t_ref + R_ref t_rel`` (frame ``"reference"``).

    Args:
        world_from_ref: (..., 4, 4); R_rel: (..., 3, 3); t_rel: (..., 3); frame as in
            `relative_pose`.

    Returns:
        world_from_query (..., 4, 4).
    """
    check_shape(world_from_ref, "world_from_ref", (4, 4))
    check_shape(R_rel, "R_rel", (3, 3))
    check_shape(t_rel, "t_rel", (3,))
    broadcast_batch(world_from_ref=(world_from_ref, 2), R_rel=(R_rel, 2), t_rel=(t_rel, 1))
    _check_frame(frame)
    R_ref = world_from_ref[..., :3, :3]
    if frame == "reference":
        t_rel = (R_ref @ t_rel[..., None])[..., 0]
    return make_pose(R_ref @ R_rel, world_from_ref[..., :3, 3] + t_rel)


@numpy_or_torch("q", "t", numpy_impl=_on_numpy.pose_from_quat_translation)
def pose_from_quat_translation(q: Array, t: Array) -> Array:
    """Pose (..., 4, 4) from a (w, x, y, z) quaternion (..., 4) and translation (..., 3)."""
    return make_pose(quat_to_matrix(q), t)


@numpy_or_torch("T", numpy_impl=_on_numpy.pose_to_quat_translation)
def pose_to_quat_translation(T: Array) -> tuple[Array, Array]:
    """Sign-canonical (w, x, y, z) quaternion (..., 4) and translation (..., 3) of a pose."""
    check_shape(T, "T", (4, 4))
    return matrix_to_quat(T[..., :3, :3]), T[..., :3, 3]


def check_rigid(pose, name: str = "pose", atol: float = 1e-3) -> np.ndarray:
    """Validate a (4, 4) rigid transform; returns it as float64 numpy.

    Raises ValueError naming ``name`` when the shape is wrong, values are not finite, the
    rotation block is not orthonormal with det +1 (within ``atol``), or the last row is not
    (0, 0, 0, 1).
    """
    T = np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains NaN or inf")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > atol or abs(np.linalg.det(R) - 1.0) > atol:
        raise ValueError(f"{name} rotation is not orthonormal with det +1 (non-unit quaternion?)")
    if np.any(T[3] != (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f"{name} last row must be (0, 0, 0, 1), got {T[3].tolist()}")
    return T
