"""Image transforms of the paper's training recipe (OpenCV + torch, no torchvision).

Resize the smaller edge, random crop and colour jitter at train time, centre crop at test,
ImageNet normalisation.

A crop is a change of the principal point: shifting the window by s pixels turns the image like a
camera rotation of about atan(s / f). Cropping the query and the reference independently
therefore adds a rotation the relative-pose target does not contain (with the paper's 256 → 224
crops of 4:3 frames the window moves ±58 px horizontally, i.e. ±10° at f ≈ 312 px: as large as
the typical rotation between pair images). ``max_shift`` bounds the offset from the centre.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclasses.dataclass(frozen=True)
class TransformConfig:
    """Sizes in pixels; jitter strengths as torchvision's ColorJitter (factor in [1-s, 1+s])."""

    resize: int = 256  # smaller image edge after resizing
    crop: int = 224  # square crop side
    brightness: float = 0.5
    contrast: float = 0.5
    saturation: float = 0.5
    max_shift: int | None = None  # train-time crop offset from the centre, px (None: anywhere)
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD


def resize_shorter(image: np.ndarray, size: int) -> np.ndarray:
    """Resize (H, W, C) so that min(H, W) == ``size``, keeping the aspect ratio."""
    h, w = image.shape[:2]
    scale = size / min(h, w)
    new_w, new_h = max(size, round(w * scale)), max(size, round(h * scale))
    if (new_w, new_h) == (w, h):
        return image
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(image, (new_w, new_h), interpolation=interp)


def center_crop(image: np.ndarray, size: int) -> np.ndarray:
    """The central ``size`` x ``size`` window of (H, W, C)."""
    h, w = image.shape[:2]
    if h < size or w < size:
        raise ValueError(f"image {h}x{w} is smaller than the crop {size}")
    y0, x0 = (h - size) // 2, (w - size) // 2
    return image[y0 : y0 + size, x0 : x0 + size]


def random_crop(
    image: np.ndarray, size: int, rng: np.random.Generator, max_shift: int | None = None
) -> np.ndarray:
    """A uniformly placed ``size`` x ``size`` window of (H, W, C).

    At most ``max_shift`` px (per axis) from the centred window when given.
    """
    h, w = image.shape[:2]
    if h < size or w < size:
        raise ValueError(f"image {h}x{w} is smaller than the crop {size}")
    if max_shift is not None and max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift}")

    def start(extent: int) -> int:
        lo, hi = 0, extent - size
        if max_shift is not None:
            centre = (extent - size) // 2
            lo, hi = max(lo, centre - max_shift), min(hi, centre + max_shift)
        return int(rng.integers(lo, hi + 1))

    y0, x0 = start(h), start(w)
    return image[y0 : y0 + size, x0 : x0 + size]


def _grey(image: np.ndarray) -> np.ndarray:
    return image @ np.array([0.299, 0.587, 0.114], dtype=np.float32)


def color_jitter(
    image: np.ndarray,
    brightness: float,
    contrast: float,
    saturation: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Random brightness, contrast and saturation, in random order, like torchvision.

    Args:
        image: (H, W, 3) float32 RGB in [0, 1].
    Returns:
        (H, W, 3) float32 in [0, 1].
    """
    out = image
    for op in rng.permutation(3):
        strength = (brightness, contrast, saturation)[op]
        if strength <= 0:
            continue
        f = np.float32(rng.uniform(max(0.0, 1.0 - strength), 1.0 + strength))
        if op == 0:
            out = out * f
        elif op == 1:
            out = (out - _grey(out).mean()) * f + _grey(out).mean()
        else:
            grey = _grey(out)[..., None]
            out = (out - grey) * f + grey
        out = np.clip(out, 0.0, 1.0)
    return out.astype(np.float32)


class ImageTransform:
    """uint8 RGB image -> normalised (3, crop, crop) float32 tensor.

    Args:
        cfg: sizes, jitter and normalisation.
        train: random crop + jitter (needs ``rng``) if True, else centre crop only.
    """

    def __init__(self, cfg: TransformConfig, train: bool) -> None:
        if cfg.crop > cfg.resize:
            raise ValueError(f"crop {cfg.crop} exceeds resize {cfg.resize}")
        self.cfg = cfg
        self.train = train

    def __call__(self, image: np.ndarray, rng: np.random.Generator | None = None) -> torch.Tensor:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
        cfg = self.cfg
        image = resize_shorter(image, cfg.resize)
        if self.train:
            if rng is None:
                raise ValueError("a train-time transform needs an rng")
            image = random_crop(image, cfg.crop, rng, cfg.max_shift).astype(np.float32) / 255.0
            image = color_jitter(image, cfg.brightness, cfg.contrast, cfg.saturation, rng)
        else:
            image = center_crop(image, cfg.crop).astype(np.float32) / 255.0
        return normalize_image(image, cfg.mean, cfg.std)


def normalize_image(
    image: np.ndarray, mean: tuple[float, ...], std: tuple[float, ...]
) -> torch.Tensor:
    """(3, H, W) float32 model input of an (H, W, 3) RGB image, uint8 or float in [0, 1]:
    ``(image - mean) / std`` per channel. The one normalisation of the package
    (``denormalize_image`` inverts it)."""
    if image.dtype == np.uint8:
        image = image.astype(np.float32) / 255.0
    out = (image - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1), dtype=np.float32))


def denormalize_image(
    x: torch.Tensor, mean: tuple[float, ...], std: tuple[float, ...]
) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a (3, H, W) ``normalize_image`` output (rounded, clipped)."""
    rgb = x.numpy().transpose(1, 2, 0) * np.asarray(std, np.float32) + np.asarray(mean, np.float32)
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


def build_transform(cfg: TransformConfig, train: bool) -> ImageTransform:
    """The train- or test-time transform of ``cfg``."""
    return ImageTransform(cfg, train)
