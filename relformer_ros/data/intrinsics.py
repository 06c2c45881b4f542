"""Pinhole camera intrinsics (no distortion) with the 7-Scenes default."""

from __future__ import annotations

import dataclasses

import numpy as np

SEVEN_SCENES_SIZE = (640, 480)
SEVEN_SCENES_FOCAL = 585.0


MIN_SIDE = 16
"""Smallest side of an image (or depth image) the project takes, pixels: below it any size
passes ``same_view`` of a larger one within a pixel."""


def same_view(size: tuple[int, int], of: tuple[int, int]) -> bool:
    """Whether a ``size`` (width, height) image can be the view of an ``of`` image rescaled.

    The smaller of the two is the other scaled by one factor, each side rounded, floored or
    ceiled to whole pixels (1536x1024 -> 640x427 or 640x426): there is a scale that puts both
    of its sides within a pixel of the other's scaled. A crop or a padding (640x476 of
    640x480, 1920x1088 of 1920x1080) is not the same view: the other's intrinsics scaled
    would be wrong for it."""
    (w, h), (ow, oh) = (size, of) if size[0] * size[1] <= of[0] * of[1] else (of, size)
    lowest = max((w - 1) / ow, (h - 1) / oh)
    highest = min((w + 1) / ow, (h + 1) / oh)
    return lowest < highest


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``.

    The principal point is measured from the top-left corner of the top-left pixel, so the centre
    of pixel (u, v) is at (u + 0.5, v + 0.5).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def seven_scenes(cls, width: int = 640, height: int = 480) -> Intrinsics:
        """The 7-Scenes colour camera (640x480, focal 585, centred) at ``width`` pixels across.

        Both focal lengths scale by ``width / 640`` (square pixels: the horizontal field of view
        is 7-Scenes' at any size, the vertical one follows the aspect ratio) and the principal
        point is the image centre. At 4:3 sizes this is exactly ``scaled(width, height)`` of the
        640x480 camera, bit for bit (``width / 640`` and ``height / 480`` are then the same
        float), so cameras written before are unchanged.
        """
        s = width / SEVEN_SCENES_SIZE[0]
        f = SEVEN_SCENES_FOCAL * s
        # cx, cy as ``scaled`` computes them (the centre, in the same float arithmetic)
        cx = SEVEN_SCENES_SIZE[0] / 2 * s
        cy = SEVEN_SCENES_SIZE[1] / 2 * (height / SEVEN_SCENES_SIZE[1])
        return cls(width, height, f, f, cx, cy)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the usual name of the calibration matrix)
        """The (3, 3) calibration matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera resampled to ``width`` x ``height`` pixels."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)

    def to_line(self) -> str:
        """``width height fx fy cx cy`` on one line (the ``camera.txt`` sidecar format)."""
        return f"{self.width} {self.height} {self.fx!r} {self.fy!r} {self.cx!r} {self.cy!r}"
