"""The part of a calibrated sensor that a camera's images show: a region of interest, binned.

``sensor_msgs/CameraInfo`` gives K, D and P for the full ``width`` x ``height`` sensor; a driver
that crops (ROI, in full-resolution pixels) or bins (``binning_x`` / ``binning_y``, 0 or 1 for
none) says so in the same message, and its images are the ROI (or the whole sensor) divided by
the binning. The camera of those images is K with the principal point moved by the ROI's offset
and everything divided by the binning, pixel corners aligned (``Intrinsics`` measure from the
pixel corner). Read from any message with those fields: rclpy's or rosbags'.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from relformer_ros.data.intrinsics import Intrinsics


@dataclass(frozen=True)
class SensorWindow:
    """The images' window on the sensor: ROI offset and size (full-resolution px), binning."""

    x: int
    y: int
    width: int
    height: int
    bin_x: int
    bin_y: int

    @classmethod
    def of(cls, msg: Any) -> SensorWindow | None:
        """The window of a CameraInfo-like message; None for the whole sensor unbinned.

        Raises:
            ValueError: a ROI outside the sensor or of zero size, a binning that leaves no
                pixel.
        """
        width, height = int(msg.width), int(msg.height)
        bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
        roi = msg.roi
        x, y, w, h = int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height)
        if (x, y, w, h) == (0, 0, 0, 0):
            w, h = width, height
        text = f"ROI {w}x{h}+{x}+{y} of the {width}x{height} sensor"
        if w == 0 or h == 0 or x + w > width or y + h > height:
            raise ValueError(f"{text} is empty or outside it")
        if w // bx == 0 or h // by == 0:
            raise ValueError(f"binning {bx}x{by} leaves no pixel of the {text}")
        window = cls(x, y, w, h, bx, by)
        return None if window == cls(0, 0, width, height, 1, 1) else window

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the images."""
        return self.width // self.bin_x, self.height // self.bin_y

    def apply(self, full: Intrinsics) -> Intrinsics:
        """The camera of the window's images, given the full sensor's camera."""
        w, h = self.image_size
        return Intrinsics(
            w,
            h,
            full.fx / self.bin_x,
            full.fy / self.bin_y,
            (full.cx - self.x) / self.bin_x,
            (full.cy - self.y) / self.bin_y,
        )

    def describe(self) -> str:
        size, offset = f"{self.width}x{self.height}", f"+{self.x}+{self.y}"
        return f"ROI {size}{offset}, binning {self.bin_x}x{self.bin_y}"
