"""PyTorch Dataset of (query, reference) image pairs with absolute and relative poses."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.pairs import PairPool
from relformer_ros.data.transforms import ImageTransform
from relformer_ros.geometry.poses import relative_pose
from relformer_ros.geometry.rotations import matrix_to_quat

TranslationFrame = Literal["reference", "world"]


class PairDataset(Dataset):
    """Image pairs for relative pose regression.

    Either a fixed list of (query, reference) frames (e.g. from a pair file; item i is pair i)
    or a ``PairPool`` (item i is the i-th query with a non-empty pool, its reference drawn
    from the pool afresh each epoch). Randomness is seeded by (seed, epoch, index), so it is
    reproducible and independent of DataLoader workers; call ``set_epoch`` between epochs.

    Each item is a dict:
        query_image, ref_image: (3, S, S) float32 (``transform`` output)
        world_from_query, world_from_ref: (4, 4) float32 camera-to-world poses
        rel_rotation: (3, 3) float32 R_ref^T R_query (the ref_from_query rotation)
        rel_quat: (4,) float32 the same rotation, w-first with w >= 0
        rel_translation: (3,) float32 t_query - t_ref in ``translation_frame``: "reference"
            (R_ref^T (t_query - t_ref), the ref_from_query translation) or "world" (the paper)
        query_path, ref_path, scene: str

    Args:
        pairs: the pairs or a pool.
        transform: image transform (train-time transforms get the item's rng).
        translation_frame: frame of ``rel_translation``.
        seed: base seed of the item randomness.
    """

    def __init__(
        self,
        pairs: Sequence[tuple[PosedFrame, PosedFrame]] | PairPool,
        transform: ImageTransform,
        translation_frame: TranslationFrame = "reference",
        seed: int = 0,
    ) -> None:
        if translation_frame not in ("reference", "world"):
            raise ValueError(
                f"translation_frame must be 'reference' or 'world', got {translation_frame!r}"
            )
        self.pairs = pairs
        self.transform = transform
        self.translation_frame = translation_frame
        self.seed = seed
        self.epoch = 0
        if isinstance(pairs, PairPool):
            self._queries = pairs.query_indices
        else:
            for i, p in enumerate(pairs):
                if len(p) != 2:
                    raise ValueError(f"pair {i} is not a (query, reference) tuple")

    def set_epoch(self, epoch: int) -> None:
        """Change the random draws (pool references, crops, jitter) for a new epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        if isinstance(self.pairs, PairPool):
            return len(self._queries)
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        if isinstance(self.pairs, PairPool):
            query, ref = self.pairs.sample(int(self._queries[index]), rng)
        else:
            query, ref = self.pairs[index]
        if query.scene != ref.scene:
            raise ValueError(f"pair {index} mixes scenes {query.scene!r} and {ref.scene!r}")
        R_rel, t_rel = relative_pose(
            ref.world_from_cam, query.world_from_cam, frame=self.translation_frame
        )
        R_rel = np.asarray(R_rel, dtype=np.float64)

        def f32(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32))

        return {
            "query_image": self.transform(read_rgb(query.image_path), rng),
            "ref_image": self.transform(read_rgb(ref.image_path), rng),
            "world_from_query": f32(query.world_from_cam),
            "world_from_ref": f32(ref.world_from_cam),
            "rel_rotation": f32(R_rel),
            "rel_quat": f32(matrix_to_quat(R_rel)),
            "rel_translation": f32(t_rel),
            "query_path": str(query.image_path),
            "ref_path": str(ref.image_path),
            "scene": query.scene,
        }
