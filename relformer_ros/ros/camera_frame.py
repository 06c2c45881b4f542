"""The node's camera frame: an image as received, its stamp and the pinhole camera it is
localized with (and the lens model that makes it one), and how a camera is described."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import Undistortion


@dataclasses.dataclass(frozen=True)
class Frame:
    """A converted camera frame waiting to be localized.

    rgb: (H, W, 3) uint8 as received; stamp_ns: the image header stamp; intrinsics: the
    pinhole camera of ``pinhole_rgb`` (from the latest camera_info; None before any); received:
    monotonic arrival time, seconds; frame_id: the image header's (the camera's optical
    frame); undistortion: what makes ``rgb`` a pinhole image (None: it is one).
    """

    rgb: np.ndarray
    stamp_ns: int
    intrinsics: Intrinsics | None
    received: float
    frame_id: str = ""
    undistortion: Undistortion | None = None

    @functools.cached_property
    def pinhole_rgb(self) -> np.ndarray:
        """The image as ``intrinsics`` sees it: undistorted once, on the first thread that asks
        (outside the localize lock)."""
        return self.rgb if self.undistortion is None else self.undistortion.apply(self.rgb)

    def pinhole_depth(self, depth: np.ndarray | None) -> np.ndarray | None:
        """A depth image aligned with ``rgb`` (of its size or another of the same aspect), as
        ``intrinsics`` sees it at the depth's size (never blended)."""
        if depth is None or self.undistortion is None:
            return depth
        lens = self.undistortion.resized(depth.shape[1], depth.shape[0])
        return lens.apply(depth, nearest=True)


def describe_camera(
    intr: Intrinsics | None, undistortion: Undistortion | None = None, images: str = ""
) -> str:
    """The camera a frame is localized with, in words (the log, service responses)."""
    if intr is None:
        return "none (resize + centre crop)"
    text = f"{intr.width}x{intr.height} fx={intr.fx:.1f} fy={intr.fy:.1f}"
    if undistortion is not None:
        raw = undistortion.raw
        text += f" (undistorted from {undistortion.model}, fx={raw.fx:.1f} fy={raw.fy:.1f})"
    elif images == "rectified":
        text += " (rectified images: D ignored)"
    return text


def describe_depth(msg: Any) -> str:
    """A ``sensor_msgs/Image`` depth message's size and encoding, in words."""
    return f"{msg.width}x{msg.height} {msg.encoding}"
