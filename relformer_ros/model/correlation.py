"""Local correlation of the query and reference maps: an extension, not in the paper.

A rotation of the camera moves the image content by a nearly uniform shift, a translation by a
depth-dependent one. The paper's pair projection only adds the two images' features cell by
cell, so its encoder has to learn those comparisons from data. The local correlation hands them
over explicitly: for every query cell (i, j) and displacement (dy, dx) within ``radius`` cells,
the cosine similarity of the query feature at (i, j) with the reference feature at
(i + dy, j + dx) (zero outside the map), as in the cost volumes of optical flow networks. Each
branch projects the volume (pooled to its map size) into its tokens
(``model.relformer.Branch``). ``ModelConfig.correlation`` switches it on (radius 0: the paper).
"""

from __future__ import annotations

import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from torch import Tensor


def normalize_map(x: Tensor) -> Tensor:
    """(B, C, H, W) features scaled to unit length per cell (the anchor stores these)."""
    return F.normalize(x, dim=1, eps=1e-6)


def num_displacements(radius: int) -> int:
    return (2 * radius + 1) ** 2


def local_correlation(query: Tensor, ref: Tensor, radius: int) -> Tensor:
    """Cosine-similarity volume (B, (2r+1)², H, W) of unit-length maps ``query`` and ``ref``.

    Channel d = (dy + r)·(2r + 1) + (dx + r) holds <q(i, j), ref(i + dy, j + dx)>. Batch sizes
    broadcast (1 query against k references, or the reverse).
    """
    if query.dim() != 4 or ref.dim() != 4 or query.shape[1:] != ref.shape[1:]:
        raise ValueError(f"maps {tuple(query.shape)} and {tuple(ref.shape)} do not pair")
    if radius < 1:
        raise ValueError(f"radius must be >= 1, got {radius}")
    n = max(query.shape[0], ref.shape[0])
    h, w = query.shape[2:]
    query = query.expand(n, -1, -1, -1)
    padded = F.pad(ref, (radius, radius, radius, radius)).expand(n, -1, -1, -1)
    out = query.new_empty(n, num_displacements(radius), h, w)
    size = 2 * radius + 1
    for dy in range(size):
        for dx in range(size):
            shifted = padded[:, :, dy : dy + h, dx : dx + w]
            out[:, dy * size + dx] = (query * shifted).sum(dim=1)
    return out


def pool_volume(volume: Tensor, size: tuple[int, int]) -> Tensor:
    """Average the volume over cells down to a branch's map ``size`` (no-op when equal)."""
    if tuple(volume.shape[2:]) == tuple(size):
        return volume
    return F.adaptive_avg_pool2d(volume, size)
