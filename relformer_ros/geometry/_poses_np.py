"""Numpy implementations of the pose functions of `poses` (same contracts, fresh arrays)."""

from __future__ import annotations

import numpy as np

from relformer_ros.geometry import _rotations_np as rot
from relformer_ros.geometry._dispatch import broadcast_batch, check_shape

FRAMES = ("reference", "world")


def check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")


def _apply(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (R @ t[..., None])[..., 0]


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    check_shape(R, "R", (3, 3))
    check_shape(t, "t", (3,))
    batch = broadcast_batch(R=(R, 2), t=(t, 1))
    T = np.zeros((*batch, 4, 4), dtype=R.dtype)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def compose(a_from_b: np.ndarray, b_from_c: np.ndarray) -> np.ndarray:
    check_shape(a_from_b, "a_from_b", (4, 4))
    check_shape(b_from_c, "b_from_c", (4, 4))
    broadcast_batch(a_from_b=(a_from_b, 2), b_from_c=(b_from_c, 2))
    return a_from_b @ b_from_c


def invert(a_from_b: np.ndarray) -> np.ndarray:
    check_shape(a_from_b, "a_from_b", (4, 4))
    R_inv = rot.transpose(a_from_b[..., :3, :3])
    return make_pose(R_inv, -_apply(R_inv, a_from_b[..., :3, 3]))


def relative_pose(
    world_from_ref: np.ndarray, world_from_query: np.ndarray, frame: str = "reference"
) -> tuple[np.ndarray, np.ndarray]:
    check_shape(world_from_ref, "world_from_ref", (4, 4))
    check_shape(world_from_query, "world_from_query", (4, 4))
    broadcast_batch(world_from_ref=(world_from_ref, 2), world_from_query=(world_from_query, 2))
    check_frame(frame)
    R_ref_inv = rot.transpose(world_from_ref[..., :3, :3])
    R_rel = R_ref_inv @ world_from_query[..., :3, :3]
    t_rel = world_from_query[..., :3, 3] - world_from_ref[..., :3, 3]
    if frame == "reference":
        t_rel = _apply(R_ref_inv, t_rel)
    return R_rel, t_rel


def apply_relative_pose(
    world_from_ref: np.ndarray, R_rel: np.ndarray, t_rel: np.ndarray, frame: str = "reference"
) -> np.ndarray:
    check_shape(world_from_ref, "world_from_ref", (4, 4))
    check_shape(R_rel, "R_rel", (3, 3))
    check_shape(t_rel, "t_rel", (3,))
    broadcast_batch(world_from_ref=(world_from_ref, 2), R_rel=(R_rel, 2), t_rel=(t_rel, 1))
    check_frame(frame)
    R_ref = world_from_ref[..., :3, :3]
    if frame == "reference":
        t_rel = _apply(R_ref, t_rel)
    return make_pose(R_ref @ R_rel, world_from_ref[..., :3, 3] + t_rel)


def pose_from_quat_translation(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    return make_pose(rot.quat_to_matrix(q), t)


def pose_to_quat_translation(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    check_shape(T, "T", (4, 4))
    return rot.matrix_to_quat(T[..., :3, :3]), T[..., :3, 3].copy()
