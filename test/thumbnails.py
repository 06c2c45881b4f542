"""Test helper: model-free global image descriptors, a stand-in for backbone-pooled ones in pair
mining."""

from __future__ import annotations

import cv2
import numpy as np

from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.image_io import read_rgb


def thumbnail_descriptor(
    image: np.ndarray | PosedFrame, size: tuple[int, int] = (16, 12)
) -> np.ndarray:
    """Zero-mean, unit-norm colour thumbnail of an (H, W, 3) uint8 image (or a frame's image).

    Returns:
        (3 * size[0] * size[1],) float32.
    """
    if isinstance(image, PosedFrame):
        image = read_rgb(image.image_path)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA).astype(np.float32).reshape(-1)
    small -= small.mean()
    return small / max(float(np.linalg.norm(small)), 1e-6)
