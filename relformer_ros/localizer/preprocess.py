"""Camera image -> model input: resample to the model's canonical camera, or resize + centre crop.

The model was trained on 7-Scenes-like images (focal 585 px at 640×480) resized so that the
shorter edge is 256/224 of the crop, then centre-cropped: that fixes a canonical pinhole camera
of the model input (square, principal point at the centre). When a frame's intrinsics are known,
it is warped by the homography K_canonical · K_image⁻¹ — the same viewing rays, only resampled —
so a camera with another field of view or principal point gives the model the input it expects.
Without intrinsics the training-time resize and centre crop are used.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from relformer_ros.data.intrinsics import MIN_SIDE, SEVEN_SCENES_FOCAL, Intrinsics, same_view
from relformer_ros.data.transforms import build_transform, normalize_image
from relformer_ros.model.config import ModelConfig
from relformer_ros.model.input_transform import transform_config

MAX_SIDE = 8192


class ImageError(ValueError):
    """An image cannot be used (empty, too small or large, wrong channels or dtype)."""


def canonical_camera(cfg: ModelConfig) -> Intrinsics:
    """The pinhole camera of the model's input crop (corner-based principal point)."""
    tcfg = transform_config(cfg)
    # A 4:3 7-Scenes-like frame: its shorter edge (480 at 640x480) is resized to tcfg.resize.
    f = SEVEN_SCENES_FOCAL * tcfg.resize / 480.0
    s = tcfg.crop
    return Intrinsics(s, s, f, f, s / 2.0, s / 2.0)


def check_image(image: np.ndarray) -> np.ndarray:
    """Validate an (H, W, 3) uint8 RGB image; raises ImageError naming the problem."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8 RGB, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    h, w = image.shape[:2]
    if min(h, w) < MIN_SIDE:
        raise ImageError(f"image {w}x{h} is too small (sides must be >= {MIN_SIDE} px)")
    if max(h, w) > MAX_SIDE:
        raise ImageError(f"image {w}x{h} is too large (sides must be <= {MAX_SIDE} px)")
    return image


def other_aspect(width: int, height: int, intrinsics: Intrinsics) -> bool:
    """Whether a ``width`` x ``height`` image cannot be ``intrinsics``' camera rescaled (a crop
    or a padding of it, another aspect ratio): ``intrinsics.same_view``."""
    return not same_view((width, height), (intrinsics.width, intrinsics.height))


def _cv_matrix(K: Intrinsics) -> np.ndarray:
    # OpenCV puts the centre of pixel (0, 0) at (0, 0); Intrinsics measure from its corner.
    m = K.K.copy()
    m[0, 2] -= 0.5
    m[1, 2] -= 0.5
    return m


class Preprocessor:
    """``__call__(image, intrinsics=None) -> (3, S, S)`` float32 normalised model input."""

    def __init__(self, cfg: ModelConfig) -> None:
        self.cfg = cfg
        self.canonical = canonical_camera(cfg)
        self._fallback = build_transform(transform_config(cfg), train=False)

    def warp(self, image: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(S, S, 3) uint8: ``image`` resampled to the canonical camera."""
        h, w = image.shape[:2]
        if (intrinsics.width, intrinsics.height) != (w, h):
            if other_aspect(w, h, intrinsics):
                raise ImageError(
                    f"intrinsics are for {intrinsics.width}x{intrinsics.height}, image is {w}x{h}"
                )
            intrinsics = intrinsics.scaled(w, h)
        # Shrink first (area filter) where the warp would downsample by more than 2x.
        scale = self.canonical.fx / intrinsics.fx
        if scale < 0.5:
            nw, nh = max(1, round(w * scale * 2)), max(1, round(h * scale * 2))
            image = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
            intrinsics = intrinsics.scaled(nw, nh)
        H = _cv_matrix(self.canonical) @ np.linalg.inv(_cv_matrix(intrinsics))
        s = self.canonical.width
        return cv2.warpPerspective(
            image, H, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def __call__(self, image: np.ndarray, intrinsics: Intrinsics | None = None) -> torch.Tensor:
        image = check_image(image)
        if intrinsics is None:
            return self._fallback(image)
        warped = self.warp(image, intrinsics)
        return normalize_image(warped, self.cfg.normalization_mean, self.cfg.normalization_std)
