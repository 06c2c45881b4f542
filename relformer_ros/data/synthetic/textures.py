"""Texture bank for synthetic scenes, stored as one square mip-mapped atlas.

Real photographs (scikit-image's bundled images) and procedural patterns, varied per scene by
seed.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

# Images bundled inside the scikit-image wheel (no download); colour ones make good posters.
COLOUR_PHOTOS = (
    "astronaut", "coffee", "chelsea", "rocket", "cat", "hubble_deep_field",
    "immunohistochemistry", "retina", "stereo_motorcycle", "colorwheel",
)  # fmt: skip
GREY_PHOTOS = ("camera", "brick", "grass", "gravel", "moon", "coins", "page", "text", "clock")
SURFACE_PHOTOS = ("brick", "grass", "gravel", "coins", "moon")
PROCEDURAL = ("checker", "stripes", "wood", "tiles", "noise", "marble", "dots", "grid_noise")


@functools.cache
def _photo(name: str) -> np.ndarray:
    import skimage.data

    image = getattr(skimage.data, name)()
    if isinstance(image, tuple):  # stereo_motorcycle returns (left, right, disparity)
        image = image[0]
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3]).astype(np.uint8)


def _value_noise(rng: np.random.Generator, size: int, octaves: int = 5) -> np.ndarray:
    """Tileable fractal value noise in [0, 1], (size, size)."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        grid = rng.random((cells, cells)).astype(np.float32)
        tiled = np.tile(grid, (3, 3))  # resize the 3x3 tiling and keep the centre: tileable
        big = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
        out += amp * big[size : 2 * size, size : 2 * size]
        total += amp
        amp *= 0.55
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random colours in [0, 1] from a random hue family (HSV sampled, to RGB)."""
    base = rng.random()
    hsv = np.stack(
        [
            (base + rng.normal(0, 0.08, n)) % 1.0 * 179,
            rng.uniform(0.15, 0.85, n) * 255,
            rng.uniform(0.35, 0.95, n) * 255,
        ],
        axis=1,
    ).astype(np.uint8)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(np.float32) / 255.0


def procedural_texture(kind: str, rng: np.random.Generator, size: int) -> np.ndarray:
    """A tileable procedural pattern ``kind`` (one of ``PROCEDURAL``) as (size, size, 3) float32."""
    c = _palette(rng, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    noise = _value_noise(rng, size)
    if kind == "checker":
        n = int(rng.integers(2, 9))
        m = ((np.floor(xx * n) + np.floor(yy * n)) % 2)[..., None]
        img = c[0] * m + c[1] * (1 - m)
        img = img * (0.85 + 0.3 * noise[..., None])
    elif kind == "stripes":
        n = int(rng.integers(3, 16))
        s = 0.5 + 0.5 * np.sin(2 * np.pi * n * (xx if rng.random() < 0.5 else yy))
        m = (s > rng.uniform(0.3, 0.7)).astype(np.float32)[..., None]
        img = (c[0] * m + c[1] * (1 - m)) * (0.9 + 0.2 * noise[..., None])
    elif kind == "wood":
        n = int(rng.integers(4, 12))
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (n * yy + 2.5 * noise))
        img = c[0][None, None] * (0.55 + 0.45 * rings[..., None])
        planks = int(rng.integers(2, 6))
        seams = (np.abs((yy * planks) % 1.0) < 0.02)[..., None]
        img = np.where(seams, img * 0.4, img)
    elif kind == "tiles":
        n = int(rng.integers(2, 8))
        fx, fy = (xx * n) % 1.0, (yy * n) % 1.0
        grout = ((fx < 0.05) | (fy < 0.05))[..., None]
        tile_ids = (np.floor(xx * n) * 7 + np.floor(yy * n) * 13) % 3
        base = c[tile_ids.astype(int)]
        img = np.where(grout, 0.25 * c[2] + 0.6, base * (0.9 + 0.2 * noise[..., None]))
    elif kind == "noise":
        img = c[0] * noise[..., None] + c[1] * (1 - noise[..., None])
    elif kind == "marble":
        v = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * xx + 6 * noise))
        img = c[0] * v[..., None] + c[2] * (1 - v[..., None]) ** 3
    elif kind == "dots":
        n = int(rng.integers(3, 10))
        fx, fy = (xx * n) % 1.0 - 0.5, (yy * n) % 1.0 - 0.5
        m = ((fx**2 + fy**2) < rng.uniform(0.03, 0.15)).astype(np.float32)[..., None]
        img = c[0] * m + c[1] * (1 - m)
    elif kind == "grid_noise":
        n = int(rng.integers(4, 20))
        blocks = rng.random((n, n)).astype(np.float32)
        b = cv2.resize(blocks, (size, size), interpolation=cv2.INTER_NEAREST)
        img = c[0] * b[..., None] + c[1] * (1 - b[..., None])
        img = img * (0.8 + 0.4 * noise[..., None])
    else:
        raise ValueError(f"unknown procedural texture {kind!r}")
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def photo_texture(
    name: str, rng: np.random.Generator, size: int, tint: bool = False, crop: bool = True
) -> np.ndarray:
    """A random crop of bundled photo ``name`` resized to (size, size, 3) float32 in [0, 1]."""
    image = _photo(name)
    h, w = image.shape[:2]
    if crop:
        s = int(min(h, w) * rng.uniform(0.55, 1.0))
        y0, x0 = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
        image = image[y0 : y0 + s, x0 : x0 + s]
    if rng.random() < 0.5:
        image = image[:, ::-1]
    out = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    if tint:
        out = out.mean(axis=2, keepdims=True) * _palette(rng, 1)[0] * 1.6
    return np.clip(out, 0.0, 1.0)


def poster_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """A framed poster: a bundled colour photo (or a bold pattern) with a border."""
    if rng.random() < 0.8:
        img = photo_texture(str(rng.choice(COLOUR_PHOTOS + GREY_PHOTOS[:2])), rng, size)
    else:
        img = procedural_texture(str(rng.choice(["checker", "dots", "grid_noise"])), rng, size)
    border = max(2, int(size * rng.uniform(0.02, 0.08)))
    frame_colour = _palette(rng, 1)[0] * rng.uniform(0.2, 1.0)
    img[:border], img[-border:], img[:, :border], img[:, -border:] = (frame_colour,) * 4
    return img


@dataclasses.dataclass(frozen=True, eq=False)
class TextureAtlas:
    """Square RGB textures with mip levels.

    Attributes:
        levels: per mip level l, a (M, S / 2^l, S / 2^l, 3) float32 array in [0, 1].
    """

    levels: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        # All levels in one flat texel table, so a lookup is one gather whatever the level.
        sizes = np.array([lvl.shape[1] for lvl in self.levels], dtype=np.int64)
        counts = np.array([lvl.shape[0] * lvl.shape[1] * lvl.shape[2] for lvl in self.levels])
        object.__setattr__(self, "_sizes", sizes)
        object.__setattr__(self, "_offsets", np.concatenate([[0], np.cumsum(counts)[:-1]]))
        flat = np.concatenate([lvl.reshape(-1, 3) for lvl in self.levels]).astype(np.float32)
        object.__setattr__(self, "_flat", flat)

    @property
    def count(self) -> int:
        return self.levels[0].shape[0]

    @property
    def size(self) -> int:
        return self.levels[0].shape[1]

    @classmethod
    def from_images(cls, images: list[np.ndarray], num_levels: int = 4) -> TextureAtlas:
        """Stack equally sized square (S, S, 3) float images and build ``num_levels`` mips."""
        base = np.stack(images).astype(np.float32)
        levels = [base]
        for _ in range(num_levels - 1):
            prev = levels[-1]
            s = prev.shape[1] // 2
            levels.append(prev.reshape(prev.shape[0], s, 2, s, 2, 3).mean(axis=(2, 4)))
        return cls(tuple(np.ascontiguousarray(lvl) for lvl in levels))

    def sample(self, tex: np.ndarray, u: np.ndarray, v: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Bilinear, wrapping lookup at the nearest mip level.

        Args:
            tex: (N,) int texture indices; u, v: (N,) coordinates in texture repeats (v down);
            lod: (N,) float level of detail (log2 of texels per pixel).
        Returns:
            (N, 3) float32 colours.
        """
        level = np.clip(np.rint(lod), 0, len(self.levels) - 1).astype(np.int64)
        s = self._sizes[level]
        sf = s.astype(np.float32)
        x = (u.astype(np.float32) % np.float32(1.0)) * sf - np.float32(0.5)
        y = (v.astype(np.float32) % np.float32(1.0)) * sf - np.float32(0.5)
        x0f, y0f = np.floor(x), np.floor(y)
        ax, ay = (x - x0f)[:, None], (y - y0f)[:, None]
        x0 = x0f.astype(np.int64) % s
        y0 = y0f.astype(np.int64) % s
        x1 = (x0 + 1) % s
        base = self._offsets[level] + tex.astype(np.int64) * s * s
        row0 = base + y0 * s
        row1 = base + ((y0 + 1) % s) * s
        flat = self._flat
        c00, c01 = flat[row0 + x0], flat[row0 + x1]
        c10, c11 = flat[row1 + x0], flat[row1 + x1]
        top = c00 + (c01 - c00) * ax
        bottom = c10 + (c11 - c10) * ax
        return top + (bottom - top) * ay
