"""Multi-view triangulation of points seen by posed pinhole cameras (numpy, batched by track).

Cameras are given as (3, 4) projection matrices ``K [R | t]`` of ``cam_from_world``; pixels in
the project's convention (the centre of pixel (u, v) is at (u + 0.5, v + 0.5)), which the
matrices' principal points share, so no convention enters here.
"""

from __future__ import annotations

import numpy as np


def projection_matrix(K: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(3, 4) ``K @ cam_from_world[:3]`` of a camera with pose ``world_from_cam`` (4, 4)."""
    R = world_from_cam[:3, :3]
    c = world_from_cam[:3, 3]
    return K @ np.hstack([R.T, (-R.T @ c)[:, None]])


def project(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points through cameras.

    Args:
        P: (..., 3, 4) projection matrices.
        X: (..., 3) world points (broadcast against ``P``'s leading dims).
    Returns:
        (pixels (..., 2), depth (...)): depth is the third homogeneous coordinate (> 0 in front
        of a camera whose K has a positive last row).
    """
    Xh = np.concatenate([X, np.ones((*X.shape[:-1], 1))], axis=-1)
    x = (P @ Xh[..., None])[..., 0]  # batched matmul: several times einsum's speed
    depth = x[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = x[..., :2] / depth[..., None]
    return uv, depth


def triangulate_dlt(P: np.ndarray, uv: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Linear (DLT) triangulation of T tracks of up to L views each.

    Args:
        P: (T, L, 3, 4) projection matrices of each track's views.
        uv: (T, L, 2) pixel observations.
        valid: (T, L) which views a track has (default: all); padding views are ignored.
    Returns:
        (T, 3) points; NaN where the system is degenerate (a point at infinity, < 2 views).
    """
    P = np.asarray(P, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if P.ndim != 4 or P.shape[-2:] != (3, 4) or uv.shape != (*P.shape[:2], 2):
        raise ValueError(f"expected P (T, L, 3, 4) and uv (T, L, 2), got {P.shape}, {uv.shape}")
    if P.shape[1] < 2:
        raise ValueError(f"triangulation needs at least 2 views per track, got {P.shape[1]}")
    rows_u = uv[..., 0:1] * P[..., 2, :] - P[..., 0, :]
    rows_v = uv[..., 1:2] * P[..., 2, :] - P[..., 1, :]
    A = np.concatenate([rows_u, rows_v], axis=1)  # (T, 2L, 4)
    # rows scaled to unit norm: the conditioning no longer depends on the pixel magnitude
    A = A / np.maximum(np.linalg.norm(A, axis=-1, keepdims=True), 1e-300)
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        A = A * np.concatenate([valid, valid], axis=1)[..., None]  # zero rows leave AᵀA as is
    if A.shape[0] == 0:
        return np.zeros((0, 3))
    # the null vector of A is the eigenvector of the 4x4 AᵀA with the smallest eigenvalue
    # (rows are unit-norm, so squaring the condition number costs nothing in float64). Not the
    # affine least squares (X with w = 1; 8x faster): on the castle set it put the anchors'
    # points far enough off to move the SIFT pose from 0.029 to 0.036 m (docs/results.md)
    _, vecs = np.linalg.eigh(np.swapaxes(A, 1, 2) @ A)
    Xh = vecs[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[:, :3] / Xh[:, 3:4]
    X[np.abs(Xh[:, 3]) < 1e-12] = np.nan
    if valid is not None:
        X[valid.sum(axis=1) < 2] = np.nan
    return X


def reprojection_errors(P: np.ndarray, uv: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(T, L) pixel distances between ``uv`` and ``X`` (T, 3) projected by ``P`` (T, L, 3, 4);
    inf behind a camera."""
    T, L = P.shape[:2]
    Xh = np.concatenate([X, np.ones((T, 1))], axis=1)
    # one (3L, 4) product per track: ~4x the speed of L (3, 4) products
    x = (P.reshape(T, 3 * L, 4) @ Xh[:, :, None]).reshape(T, L, 3)
    depth = x[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = x[..., :2] / depth[..., None]
    err = np.linalg.norm(proj - uv, axis=-1)
    return np.where(depth > 0, err, np.inf)


def triangulation_angle_deg(
    centres: np.ndarray, X: np.ndarray, valid: np.ndarray | None = None
) -> np.ndarray:
    """(T,) largest angle at ``X`` (T, 3) between the rays to its views' centres (T, L, 3),
    over the ``valid`` (T, L) views only (0 with fewer than two)."""
    rays = centres - X[:, None, :]
    rays = rays / np.maximum(np.linalg.norm(rays, axis=-1, keepdims=True), 1e-300)
    cos = rays @ np.swapaxes(rays, 1, 2)
    if valid is not None:
        cos = np.where(valid[:, :, None] & valid[:, None, :], cos, 1.0)
    return np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0)))
