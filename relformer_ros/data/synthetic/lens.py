"""A distorted lens simulated from pinhole renders: the raw images a calibrated camera would
take of the same scene, for bags that exercise the node's undistortion.

``raw_camera`` picks the raw camera K of the same size and principal point whose whole view
lies inside the pinhole render (its focal lengths scaled up until every border pixel's ray
falls in the render, so the raw frames have no black border, as real ones have none);
``distorted`` resamples a render into that camera through the lens. Both use OpenCV's point
undistortion (iterated to 1e-10), the inverse of the projection the node's undistortion maps
invert, so a frame made here and undistorted by the node is the render seen by the node's
pinhole camera.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.message_edge import intrinsics_to_k
from relformer_ros.data.undistortion import FISHEYE, DistortionError, opencv_coefficients

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
_MARGIN_PX = 1.0
"""How far inside the render's border the raw view stays (bilinear sampling needs its pixel)."""


@dataclasses.dataclass(frozen=True)
class Lens:
    """A ``distortion_model`` and its coefficients D, as camera_info carries them."""

    model: str
    coefficients: tuple[float, ...]

    def __post_init__(self) -> None:
        try:
            d = opencv_coefficients(self.model, self.coefficients)
        except DistortionError as e:
            raise ValueError(str(e)) from None
        object.__setattr__(self, "coefficients", tuple(d.tolist()))

    @classmethod
    def parse(cls, text: str) -> Lens:
        """``MODEL:d1,d2,...`` (``plumb_bob:-0.25,0.06,0,0,0``); ValueError naming the problem."""
        model, sep, values = text.partition(":")
        try:
            coefficients = tuple(float(v) for v in values.split(",")) if sep else ()
        except ValueError:
            raise ValueError(f"lens {text!r}: coefficients must be numbers") from None
        if not sep or not coefficients:
            raise ValueError(
                f"lens {text!r}: expected MODEL:d1,d2,... (plumb_bob:-0.25,0.06,0,0,0)"
            )
        return cls(model, coefficients)


def _rays(raw: Intrinsics, lens: Lens, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) normalized pinhole coordinates of raw ``pixels`` (N, 2; OpenCV's coordinates)."""
    pts = np.ascontiguousarray(pixels, np.float64).reshape(-1, 1, 2)
    k, d = intrinsics_to_k(raw), np.asarray(lens.coefficients)
    if lens.model in FISHEYE:
        rays = cv2.fisheye.undistortPoints(pts, k, d, criteria=_CRITERIA)
    else:
        rays = cv2.undistortPoints(pts, k, d, criteria=_CRITERIA)
    return rays.reshape(-1, 2)


def _border(width: int, height: int, n: int = 200) -> np.ndarray:
    xs, ys = np.linspace(0, width - 1, n), np.linspace(0, height - 1, n)
    return np.concatenate(
        [
            np.column_stack([xs, np.zeros(n)]),
            np.column_stack([xs, np.full(n, height - 1.0)]),
            np.column_stack([np.zeros(n), ys]),
            np.column_stack([np.full(n, width - 1.0), ys]),
        ]
    )


def _inside(pinhole: Intrinsics, raw: Intrinsics, lens: Lens) -> bool:
    rays = _rays(raw, lens, _border(raw.width, raw.height))
    u = pinhole.fx * rays[:, 0] + pinhole.cx
    v = pinhole.fy * rays[:, 1] + pinhole.cy
    m = _MARGIN_PX + 0.5
    ok = (u >= m) & (u <= pinhole.width - m) & (v >= m) & (v <= pinhole.height - m)
    return bool(np.all(np.isfinite(rays)) and np.all(ok))


def _zoomed(pinhole: Intrinsics, scale: float) -> Intrinsics:
    p = pinhole
    return Intrinsics(p.width, p.height, p.fx * scale, p.fy * scale, p.cx, p.cy)


def raw_camera(pinhole: Intrinsics, lens: Lens) -> Intrinsics:
    """The raw camera (``pinhole``'s size and principal point) whose view through ``lens`` the
    render covers, at the least zoom; ValueError when no zoom up to 20x does."""
    low, high = 0.05, 20.0
    if not _inside(pinhole, _zoomed(pinhole, high), lens):
        raise ValueError(f"lens {lens.model} {list(lens.coefficients)}: too wide to simulate")
    for _ in range(60):  # bisection to ~1e-16 of the bracket
        mid = 0.5 * (low + high)
        if _inside(pinhole, _zoomed(pinhole, mid), lens):
            high = mid
        else:
            low = mid
    return _zoomed(pinhole, high)


@functools.lru_cache(maxsize=2)
def _maps(pinhole: Intrinsics, raw: Intrinsics, lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0 : raw.height, 0 : raw.width].astype(np.float64)
    rays = _rays(raw, lens, np.column_stack([u.ravel(), v.ravel()]))
    # render pixel (OpenCV's coordinates) of each ray
    mx = pinhole.fx * rays[:, 0] + pinhole.cx - 0.5
    my = pinhole.fy * rays[:, 1] + pinhole.cy - 0.5
    shape = (raw.height, raw.width)
    return mx.reshape(shape).astype(np.float32), my.reshape(shape).astype(np.float32)


def distorted(rgb: np.ndarray, pinhole: Intrinsics, raw: Intrinsics, lens: Lens) -> np.ndarray:
    """The raw image ``raw`` takes through ``lens`` of the scene a render (``pinhole``) shows."""
    if rgb.shape[:2] != (pinhole.height, pinhole.width):
        raise ValueError(
            f"render {rgb.shape[1]}x{rgb.shape[0]} is not of its camera "
            f"{pinhole.width}x{pinhole.height}"
        )
    mx, my = _maps(pinhole, raw, lens)
    return cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
