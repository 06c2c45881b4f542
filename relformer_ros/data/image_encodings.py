"""The pixel encodings of ``sensor_msgs/Image`` that camera drivers publish, read as 8-bit RGB.

Besides RGB/BGR(A) and grey in 8 and 16 bits, drivers of USB cameras publish packed YUV 4:2:2
(``usb_cam``'s yuyv and uyvy formats) and machine-vision cameras the raw Bayer mosaic of their
sensor. Each encoding here is named as in ``sensor_msgs/image_encodings.hpp`` and read from the
image's rows (row padding already cut off) into an (H, W, 3) uint8 RGB array the caller owns:

- 16-bit samples go to 8 bits over their full range (``round(v / 257)``);
- YUV 4:2:2 (two bytes a pixel, the width even) is BT.601 of limited range (Y 16-235, what V4L2
  cameras send), converted by OpenCV: ``yuv422`` and ``uyvy`` are U Y0 V Y1, ``yuv422_yuy2``
  and ``yuyv`` are Y0 U Y1 V;
- a Bayer mosaic is demosaiced bilinearly; the name gives the colours of its top-left 2 x 2
  block row by row (``bayer_rggb8``: R G over G B). OpenCV names a pattern by its second row's
  second and third pixels, hence ``rggb`` -> ``COLOR_BayerBG2RGB``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import cv2
import numpy as np


def mono16_to_mono8(values: np.ndarray) -> np.ndarray:
    """Full-range 16 -> 8 bit: ``round(v / 257)`` (exact inverse of ``v8 * 257``; no value is
    a tie, and OpenCV's float rounding gives this for all 65,536, as the tests check)."""
    values = np.asarray(values, dtype=np.uint16)
    return cv2.convertScaleAbs(values, alpha=1.0 / 257.0).reshape(values.shape)


def gray_to_rgb(gray: np.ndarray) -> np.ndarray:
    """(H, W, 3) of an (H, W) uint8 grey image, the grey in each channel (a new array)."""
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)


def _u16(rows: np.ndarray, bigendian: bool) -> np.ndarray:
    """The (H, W * channels) 16-bit samples of byte rows."""
    dtype = np.dtype(">u2" if bigendian else "<u2")
    return np.ascontiguousarray(rows).view(dtype).astype(np.uint16, copy=False)


@dataclasses.dataclass(frozen=True)
class PixelFormat:
    """How one encoding's pixels are laid out and read.

    channels, itemsize: per pixel (bytes a pixel = channels * itemsize); read(samples, width):
    the (H, W, 3) uint8 RGB of the (H, W * channels) samples (uint8, or uint16 when itemsize
    is 2); even_width: the encoding packs two pixels together.
    """

    channels: int
    itemsize: int
    read: Callable[[np.ndarray, int], np.ndarray]
    even_width: bool = False

    @property
    def bytes_per_pixel(self) -> int:
        return self.channels * self.itemsize

    def to_rgb(self, rows: np.ndarray, width: int, bigendian: bool) -> np.ndarray:
        """RGB of (H, W * bytes_per_pixel) byte rows."""
        samples = _u16(rows, bigendian) if self.itemsize == 2 else rows
        return self.read(samples, width)


def _colour(code: int | None, channels: int, itemsize: int) -> PixelFormat:
    """An interleaved colour encoding; ``code``: OpenCV's conversion to RGB (None: it is RGB)."""

    def read(samples: np.ndarray, width: int) -> np.ndarray:
        pixels = samples.reshape(samples.shape[0], width, channels)
        if code is not None:
            pixels = cv2.cvtColor(pixels, code)
        elif itemsize == 1:  # a copy, never a view into the message's buffer
            return np.array(pixels, order="C")
        return mono16_to_mono8(pixels) if itemsize == 2 else pixels

    return PixelFormat(channels, itemsize, read)


def _mono(itemsize: int) -> PixelFormat:
    def read(samples: np.ndarray, width: int) -> np.ndarray:
        return gray_to_rgb(mono16_to_mono8(samples) if itemsize == 2 else samples)

    return PixelFormat(1, itemsize, read)


def _yuv422(code: int) -> PixelFormat:
    def read(samples: np.ndarray, width: int) -> np.ndarray:
        packed = np.ascontiguousarray(samples).reshape(samples.shape[0], width, 2)
        return cv2.cvtColor(packed, code)

    return PixelFormat(2, 1, read, even_width=True)


def _bayer(code: int, itemsize: int) -> PixelFormat:
    def read(samples: np.ndarray, width: int) -> np.ndarray:
        rgb = cv2.cvtColor(np.ascontiguousarray(samples), code)
        return mono16_to_mono8(rgb) if itemsize == 2 else rgb

    return PixelFormat(1, itemsize, read)


_BAYER = {
    "rggb": cv2.COLOR_BayerBG2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
}

FORMATS: dict[str, PixelFormat] = {
    "rgb8": _colour(None, 3, 1),
    "bgr8": _colour(cv2.COLOR_BGR2RGB, 3, 1),
    "rgba8": _colour(cv2.COLOR_RGBA2RGB, 4, 1),
    "bgra8": _colour(cv2.COLOR_BGRA2RGB, 4, 1),
    "rgb16": _colour(None, 3, 2),
    "bgr16": _colour(cv2.COLOR_BGR2RGB, 3, 2),
    "rgba16": _colour(cv2.COLOR_RGBA2RGB, 4, 2),
    "bgra16": _colour(cv2.COLOR_BGRA2RGB, 4, 2),
    "mono8": _mono(1),
    "mono16": _mono(2),
    "yuv422": _yuv422(cv2.COLOR_YUV2RGB_UYVY),
    "uyvy": _yuv422(cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": _yuv422(cv2.COLOR_YUV2RGB_YUY2),
    "yuyv": _yuv422(cv2.COLOR_YUV2RGB_YUY2),
    **{f"bayer_{p}8": _bayer(code, 1) for p, code in _BAYER.items()},
    **{f"bayer_{p}16": _bayer(code, 2) for p, code in _BAYER.items()},
}
"""Every encoding the node (``relformer_ros.ros.conversions.image_to_rgb``) and the bag tools
read, by its ROS name."""

ALIASES = {"8UC1": "mono8", "8UC3": "bgr8", "8UC4": "bgra8", "16UC1": "mono16"}
"""OpenCV-style encodings accepted as their sensor_msgs equivalents."""


def pixel_format(encoding: str) -> PixelFormat | None:
    """The format of an encoding (an alias resolved), None when it is not read."""
    return FORMATS.get(ALIASES.get(encoding, encoding))
