"""Pinhole intrinsics <-> the ROS ``CameraInfo`` K matrix, whose pixel centres sit on integers.

``relformer_ros.data.intrinsics.Intrinsics`` measures the principal point from the top-left
corner of the top-left pixel (pixel (u, v) is centred at (u + 0.5, v + 0.5)); ROS ``CameraInfo``
and OpenCV put the centre of pixel (0, 0) at (0, 0). The two differ by half a pixel, applied here
and nowhere else so that a bag written from a dataset and read back gives the same camera.
"""

from __future__ import annotations

import math

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics

PIXEL_CENTRE_SHIFT = 0.5
"""``cx_ros = cx_corner - 0.5`` (and the same for cy)."""


def intrinsics_to_k(intrinsics: Intrinsics) -> np.ndarray:
    """The (3, 3) ROS/OpenCV calibration matrix of ``intrinsics`` (pixel centres on integers)."""
    k = intrinsics.K.copy()
    k[0, 2] -= PIXEL_CENTRE_SHIFT
    k[1, 2] -= PIXEL_CENTRE_SHIFT
    return k


def intrinsics_from_k(width: int, height: int, k: np.ndarray) -> Intrinsics:
    """The ``Intrinsics`` of a (3, 3) or (9,) ROS/OpenCV K for a ``width`` x ``height`` image.

    Raises:
        ValueError: the size is not positive, K is not finite, has skew, non-positive focal
            lengths or a last row other than (0, 0, 1).
    """
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.shape != (9,):
        raise ValueError(f"K must have 9 values, got {k.size}")
    k = k.reshape(3, 3)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not np.all(np.isfinite(k)):
        raise ValueError(f"K has non-finite values: {k.reshape(-1).tolist()}")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"K focal lengths must be positive, got fx={k[0, 0]} fy={k[1, 1]}")
    if k[0, 1] != 0 or not np.allclose(k[2], (0.0, 0.0, 1.0)) or k[1, 0] != 0:
        raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
    cx, cy = k[0, 2] + PIXEL_CENTRE_SHIFT, k[1, 2] + PIXEL_CENTRE_SHIFT
    values = (float(k[0, 0]), float(k[1, 1]), float(cx), float(cy))
    if not all(math.isfinite(v) for v in values):  # pragma: no cover (guarded above)
        raise ValueError("K is not finite")
    return Intrinsics(int(width), int(height), *values)
