"""Raw images of a distorted camera remapped onto a pinhole camera (what the localizer takes).

A camera driver publishes ``image_raw`` with the calibration of its lens in ``camera_info``:
K and the distortion coefficients D of a ``distortion_model``. ``Undistortion`` remaps such an
image, once per frame, onto a pinhole camera of the same size whose view is cropped to pixels
the raw image sees (OpenCV's optimal new camera matrix at alpha 0): no black border, whose
curved edge would give the local features keypoints that belong to no scene point. The maps
are computed once per calibration.

Supported models: ``plumb_bob`` and ``rational_polynomial`` (OpenCV's radial-tangential model,
5 and 8 coefficients) and ``equidistant`` (fisheye, 4). Intrinsics here follow ``Intrinsics``
(pixel centres at +0.5); OpenCV's matrices put them on integers.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from relformer_ros.data.intrinsics import Intrinsics

RADIAL_TANGENTIAL = {"plumb_bob": 5, "rational_polynomial": 8}
"""Models OpenCV's ``initUndistortRectifyMap`` takes, with their coefficient counts."""
FISHEYE = {"equidistant": 4}
SUPPORTED_MODELS = (*RADIAL_TANGENTIAL, *FISHEYE)


class DistortionError(ValueError):
    """A calibration that cannot be undistorted; the message says why."""


def _opencv_k(i: Intrinsics) -> np.ndarray:
    k = i.K.copy()
    k[:2, 2] -= 0.5
    return k


def _intrinsics(width: int, height: int, k: np.ndarray) -> Intrinsics:
    return Intrinsics(width, height, float(k[0, 0]), float(k[1, 1]), k[0, 2] + 0.5, k[1, 2] + 0.5)


@dataclasses.dataclass(frozen=True, eq=False)
class Undistortion:
    """The remap of ``raw`` images (distortion ``model``, ``coefficients``) onto ``target``."""

    raw: Intrinsics
    model: str
    coefficients: tuple[float, ...]
    target: Intrinsics
    _maps: tuple[np.ndarray, np.ndarray] = dataclasses.field(repr=False)

    @classmethod
    def of(cls, raw: Intrinsics, model: str, coefficients) -> Undistortion:
        """The undistortion of a calibrated camera (DistortionError for an unsupported model,
        a wrong number of coefficients or a lens whose undistorted view is degenerate)."""
        d = np.asarray(coefficients, np.float64).reshape(-1)
        n = {**RADIAL_TANGENTIAL, **FISHEYE}.get(model)
        if n is None:
            raise DistortionError(
                f"distortion model {model!r} is not supported ({', '.join(SUPPORTED_MODELS)})"
            )
        if d.size != n or not np.all(np.isfinite(d)):
            raise DistortionError(f"{model} needs {n} finite coefficients, got {d.tolist()}")
        size, k = (raw.width, raw.height), _opencv_k(raw)
        if model in FISHEYE:
            new_k = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
                k, d, size, np.eye(3), balance=0.0
            )
            maps = cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), new_k, size, cv2.CV_16SC2)
        else:
            new_k, _ = cv2.getOptimalNewCameraMatrix(k, d, size, 0.0, size)
            maps = cv2.initUndistortRectifyMap(k, d, None, new_k, size, cv2.CV_16SC2)
        if not (np.all(np.isfinite(new_k)) and new_k[0, 0] > 0 and new_k[1, 1] > 0):
            raise DistortionError(f"{model} {d.tolist()}: no undistorted view of this lens")
        target = _intrinsics(raw.width, raw.height, new_k)
        return cls(raw, model, tuple(d.tolist()), target, maps)

    def apply(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``image`` (H, W[, C]) of the raw camera seen by the target camera; ``nearest`` for
        data that must not be blended (depth)."""
        if image.shape[:2] != (self.raw.height, self.raw.width):
            raise DistortionError(
                f"image {image.shape[1]}x{image.shape[0]} is not of the calibrated camera "
                f"{self.raw.width}x{self.raw.height}"
            )
        interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, *self._maps, interpolation, borderMode=cv2.BORDER_CONSTANT)


@functools.lru_cache(maxsize=8)
def undistortion_of(raw: Intrinsics, model: str, coefficients: tuple[float, ...]) -> Undistortion:
    """``Undistortion.of``, computed once per calibration (a camera_info comes with every
    frame)."""
    return Undistortion.of(raw, model, coefficients)
