"""Image files on disk: RGB uint8 colour and uint16-millimetre depth PNGs (OpenCV)."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from relformer_ros.data.format_error import DataFormatError

DEPTH_INVALID_VALUES = (0, 65535)  # renderer writes 0; 7-Scenes uses 65535


def read_rgb(path: str | pathlib.Path) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 RGB (grey images are expanded)."""
    path = pathlib.Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataFormatError(path, "image not found or not readable")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def write_rgb(path: str | pathlib.Path, rgb: np.ndarray, png_compression: int = 3) -> None:
    """Write an (H, W, 3) uint8 RGB image (PNG compression 0-9 when the suffix is .png)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
        raise OSError(f"cannot write {path}")


def read_depth(path: str | pathlib.Path) -> np.ndarray:
    """Read a uint16 millimetre depth PNG as (H, W) float32 metres, 0 where invalid."""
    path = pathlib.Path(path)
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise DataFormatError(path, "depth image not found or not readable")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise DataFormatError(path, f"expected 1-channel uint16, got {depth.dtype} {depth.shape}")
    out = depth.astype(np.float32) / 1000.0
    out[np.isin(depth, DEPTH_INVALID_VALUES)] = 0.0
    return out


def depth_to_uint16_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres to uint16 millimetres, rounded; 0 for invalid (<= 0, NaN) or out of range."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    mm = np.rint(np.nan_to_num(depth_m, nan=0.0) * 1000.0)
    mm[(mm <= 0) | (mm >= 65535)] = 0
    return mm.astype(np.uint16)


def write_depth(path: str | pathlib.Path, depth_m: np.ndarray, png_compression: int = 3) -> None:
    """Write (H, W) depth in metres as a uint16 millimetre PNG (0 = invalid)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
    if not cv2.imwrite(str(path), depth_to_uint16_mm(depth_m), params):
        raise OSError(f"cannot write {path}")
