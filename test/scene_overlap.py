"""Test helper: ground-truth view overlap from depth maps, poses and intrinsics (back-project
and reproject), to check mined pairs and rendered scenes against."""

from __future__ import annotations

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics


def backproject(depth: np.ndarray, K: Intrinsics, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of the valid pixels of a z-depth map.

    Args:
        depth: (H, W) z-depth in metres, 0 = invalid.
        stride: use every ``stride``-th pixel in both directions.
    Returns:
        points: (N, 3) in the optical camera frame; pixels: (N, 2) their (u, v) centres.
    """
    if depth.shape != (K.height, K.width):
        raise ValueError(f"depth is {depth.shape}, intrinsics are {K.height}x{K.width}")
    v, u = np.mgrid[0 : K.height : stride, 0 : K.width : stride]
    z = depth[v, u].astype(np.float64)
    ok = z > 0
    uc, vc, z = u[ok] + 0.5, v[ok] + 0.5, z[ok]
    points = np.stack([(uc - K.cx) / K.fx * z, (vc - K.cy) / K.fy * z, z], axis=1)
    return points, np.stack([uc, vc], axis=1)


def project(points_cam: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixel coordinates of (N, 3) camera-frame points and (N,) their z."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K.fx * points_cam[:, 0] / z + K.cx, K.fy * points_cam[:, 1] / z + K.cy], 1)
    return uv, z


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to (N, 3) points."""
    return points_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def reproject_depth(
    depth_a: np.ndarray,
    K_a: Intrinsics,
    world_from_a: np.ndarray,
    K_b: Intrinsics,
    world_from_b: np.ndarray,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the valid pixels of view a land in view b.

    Returns:
        pixels_a: (N, 2) source pixel centres; uv_b: (N, 2) their projections into b;
        z_b: (N,) their z-depth in b's frame.
    """
    points_a, pixels_a = backproject(depth_a, K_a, stride)
    b_from_a = np.linalg.inv(world_from_b) @ world_from_a
    uv_b, z_b = project(transform_points(b_from_a, points_a), K_b)
    return pixels_a, uv_b, z_b


def depth_overlap(
    depth_a: np.ndarray,
    K_a: Intrinsics,
    world_from_a: np.ndarray,
    depth_b: np.ndarray,
    K_b: Intrinsics,
    world_from_b: np.ndarray,
    stride: int = 4,
    rel_tol: float = 0.05,
) -> float:
    """Fraction of a's valid pixels that are seen in b.

    Seen: in front of b, inside its image, and within ``rel_tol`` (relative) of b's depth there
    (so not occluded).
    """
    _, uv, z = reproject_depth(depth_a, K_a, world_from_a, K_b, world_from_b, stride)
    if len(z) == 0:
        return 0.0
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < K_b.width)
    inside &= (uv[:, 1] >= 0) & (uv[:, 1] < K_b.height)
    ui = np.clip(uv[inside, 0].astype(np.int64), 0, K_b.width - 1)
    vi = np.clip(uv[inside, 1].astype(np.int64), 0, K_b.height - 1)
    zb = depth_b[vi, ui]
    visible = (zb > 0) & (np.abs(zb - z[inside]) <= rel_tol * zb)
    return float(visible.sum()) / len(z)
