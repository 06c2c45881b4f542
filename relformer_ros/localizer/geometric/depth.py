"""World points of an anchor's keypoints from its aligned depth image."""

from __future__ import annotations

import numpy as np

from relformer_ros.data.intrinsics import MIN_SIDE, same_view
from relformer_ros.localizer.geometric.features import LocalFeatures


class DepthError(ValueError):
    """A depth image that cannot belong to the colour image (shape, type, values)."""


def check_depth(depth: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
    """(H, W) float32 metres (NaN/inf/<= 0 become 0 = invalid); DepthError when it is not the
    colour image's view rescaled (``intrinsics.same_view``: another aspect, a crop)."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        raise DepthError(f"depth must be a non-empty (H, W) array, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise DepthError(f"depth must be float metres, got {depth.dtype}")
    h, w = image_shape[:2]
    if min(depth.shape) < MIN_SIDE:  # any tiny size would pass as a view of the image
        raise DepthError(
            f"depth {depth.shape[1]}x{depth.shape[0]} is too small (sides must be >= {MIN_SIDE} px)"
        )
    if not same_view((depth.shape[1], depth.shape[0]), (w, h)):
        raise DepthError(f"depth is {depth.shape[1]}x{depth.shape[0]}, the image {w}x{h}")
    depth = depth.astype(np.float32)
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


def depth_points(
    features: LocalFeatures,
    depth: np.ndarray,
    world_from_cam: np.ndarray,
    depth_range_m: tuple[float, float],
) -> np.ndarray:
    """(N, 3) world points of the keypoints (z-depth at the keypoint's pixel, back-projected
    through the features' camera); NaN where the depth is invalid or outside the range."""
    cam = features.camera
    h, w = depth.shape
    kp = features.keypoints.astype(np.float64)
    # keypoint -> depth pixel (pixel i covers [i, i + 1) in the project's convention)
    u = np.clip(np.floor(kp[:, 0] * w / cam.width), 0, w - 1).astype(np.int64)
    v = np.clip(np.floor(kp[:, 1] * h / cam.height), 0, h - 1).astype(np.int64)
    z = depth[v, u].astype(np.float64)
    ok = (z >= depth_range_m[0]) & (z <= depth_range_m[1]) & (z > 0)
    rays = np.stack(
        [(kp[:, 0] - cam.cx) / cam.fx, (kp[:, 1] - cam.cy) / cam.fy, np.ones(len(kp))], 1
    )
    X_cam = rays * z[:, None]
    X = X_cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
    X[~ok] = np.nan
    return X


# a depth image with fewer readings than this share inside depth_range_m is worth a warning
MIN_IN_RANGE_SHARE = 0.5


def depth_problem(depth: np.ndarray, depth_range_m: tuple[float, float]) -> str:
    """Why a depth image of float metres gives an anchor few or no depth points, or "": no
    reading at all (0, NaN, inf or negative: none, as ``check_depth`` reads them), or most
    readings outside ``depth_range_m`` (with a hint when they are millimetres read as metres)."""
    depth = np.asarray(depth)
    readings = depth[np.isfinite(depth) & (depth > 0)]
    if readings.size == 0:
        return "the depth image has no reading (every pixel 0, NaN or inf): no depth points"
    near, far = depth_range_m
    inside = float(np.mean((readings >= near) & (readings <= far)))
    if inside >= MIN_IN_RANGE_SHARE:
        return ""
    median = float(np.median(readings))
    hint = ""
    if median > far and near <= median / 1000.0 <= far:
        hint = ": millimetres given as metres? (32FC1 is metres, 16UC1 millimetres)"
    shown = f"{median:.3g}" if median < 1000.0 else f"{median:.0f}"
    return (
        f"{1.0 - inside:.0%} of the depth readings lie outside geometry.depth_range_m "
        f"[{near:g}, {far:g}] m (median {shown} m){hint}"
    )
