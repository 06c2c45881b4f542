"""Poses between two stamped poses: translation linear, rotation along the shortest arc (slerp).

What a transform buffer needs between two odometry samples; quaternions (w, x, y, z).
"""

from __future__ import annotations

import numpy as np

from relformer_ros.geometry.rotations import matrix_to_quat, quat_to_matrix

_PARALLEL_DOT = 1.0 - 1e-12  # quaternions this close: linear interpolation is exact enough


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Unit quaternion at fraction ``s`` of the shortest arc from ``q0`` to ``q1`` (both (4,))."""
    q0, q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
    dot = float(q0 @ q1)
    if dot < 0.0:  # q and -q are one rotation: take the short way round
        q1, dot = -q1, -dot
    if dot > _PARALLEL_DOT:
        q = q0 + s * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1.0 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def interpolate_pose(a_from_b0: np.ndarray, a_from_b1: np.ndarray, s: float) -> np.ndarray:
    """The (4, 4) pose at fraction ``s`` (0: the first, 1: the second) between two poses."""
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"interpolation fraction must be in [0, 1], got {s}")
    p0, p1 = np.asarray(a_from_b0, np.float64), np.asarray(a_from_b1, np.float64)
    q = slerp(matrix_to_quat(p0[:3, :3]), matrix_to_quat(p1[:3, :3]), s)
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix(q)
    out[:3, 3] = (1.0 - s) * p0[:3, 3] + s * p1[:3, 3]
    return out
