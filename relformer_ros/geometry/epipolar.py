"""Epipolar geometry of two posed pinhole cameras: the fundamental matrix and Sampson errors."""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of a (3,) vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_from_poses(
    K1: np.ndarray, world_from_cam1: np.ndarray, K2: np.ndarray, world_from_cam2: np.ndarray
) -> np.ndarray:
    """(3, 3) F with ``x2ᵀ F x1 = 0`` for pixels x1 in camera 1 and x2 in camera 2."""
    cam2_from_cam1 = np.linalg.inv(world_from_cam2) @ world_from_cam1
    R, t = cam2_from_cam1[:3, :3], cam2_from_cam1[:3, 3]
    E = skew(t) @ R
    return np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)


def sampson_error(F: np.ndarray, uv1: np.ndarray, uv2: np.ndarray) -> np.ndarray:
    """(N,) Sampson distance in pixels of matches ``uv1`` (N, 2) ↔ ``uv2`` (N, 2) under F.

    The first-order distance of the match to the epipolar variety: for a match exactly on
    its epipolar lines it is 0; it approximates the geometric reprojection distance.
    """
    x1 = np.hstack([uv1, np.ones((len(uv1), 1))])
    x2 = np.hstack([uv2, np.ones((len(uv2), 1))])
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    num = np.einsum("ni,ni->n", x2, Fx1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-300))
