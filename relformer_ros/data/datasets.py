"""A dataset of posed images: where it is (``DatasetConfig``) and its frames and pairs, for
training and evaluation."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
from collections.abc import Sequence
from typing import Literal

import numpy as np

from relformer_ros.data.cambridge import read_cambridge
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.pair_file import frames_from_record, read_pair_file
from relformer_ros.data.pairs import PairMiningConfig
from relformer_ros.data.seven_scenes import find_scenes, read_seven_scenes

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """Where posed images come from.

    format: ``seven_scenes`` (also the synthetic renderer's output) or ``cambridge``.
    root: a folder of scene folders, or one scene folder.
    scenes / exclude_scenes: scene names to keep / drop (empty ``scenes``: all found).
    split: which frames of each scene (``train``/``test`` split files, or ``all``).
    pair_file: a Relformer pair CSV (paths relative to ``root``/scene); else pairs are mined.
    mining: pair mining by backbone descriptor, filtered by pose bounds.
    max_frames_per_scene: keep every n-th frame so that at most this many remain (0: all).
    """

    format: Literal["seven_scenes", "cambridge"] = "seven_scenes"
    root: str = ""
    scenes: tuple[str, ...] = ()
    exclude_scenes: tuple[str, ...] = ()
    split: Literal["train", "test", "all"] = "train"
    pair_file: str | None = None
    mining: PairMiningConfig = PairMiningConfig()
    max_frames_per_scene: int = 0


def scene_dirs(cfg: DatasetConfig) -> list[pathlib.Path]:
    """The scene folders selected by ``cfg`` (sorted by name)."""
    root = pathlib.Path(cfg.root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root not found: {root}")
    if cfg.format == "seven_scenes":
        dirs = find_scenes(root)
    else:
        marker = "dataset_train.txt"
        dirs = (
            [root]
            if (root / marker).is_file()
            else sorted(p.parent for p in root.glob(f"*/{marker}"))
        )
    names = {d.name for d in dirs}
    missing = sorted(set(cfg.scenes) - names)
    if missing:
        raise FileNotFoundError(f"scenes {missing} not found under {root} (found {sorted(names)})")
    dirs = [d for d in dirs if (not cfg.scenes or d.name in cfg.scenes)]
    dirs = [d for d in dirs if d.name not in cfg.exclude_scenes]
    if not dirs:
        raise FileNotFoundError(f"no {cfg.format} scenes selected under {root}")
    return dirs


def load_frames(cfg: DatasetConfig) -> list[PosedFrame]:
    """All frames of the selected scenes and split, subsampled per ``max_frames_per_scene``."""
    frames: list[PosedFrame] = []
    for scene_dir in scene_dirs(cfg):
        if cfg.format == "seven_scenes":
            scene_frames = read_seven_scenes(scene_dir, cfg.split)
        else:
            splits = ("train", "test") if cfg.split == "all" else (cfg.split,)
            scene_frames = [f for s in splits for f in read_cambridge(scene_dir, s)]
        frames.extend(subsample(scene_frames, cfg.max_frames_per_scene))
    logger.info("%d frames from %s (%s split)", len(frames), cfg.root, cfg.split)
    return frames


def subsample(frames: Sequence[PosedFrame], max_frames: int) -> list[PosedFrame]:
    """Evenly spaced subset of at most ``max_frames`` frames (all when 0)."""
    if max_frames <= 0 or len(frames) <= max_frames:
        return list(frames)
    idx = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
    return [frames[i] for i in np.unique(idx)]


def load_pair_file_frames(cfg: DatasetConfig) -> list[tuple[PosedFrame, PosedFrame]]:
    """(query, reference) frames of ``cfg.pair_file`` (column a is the query, b the reference).

    The rotation convention follows ``cfg.format``: lists of Cambridge Landmarks carry its
    world-to-camera quaternions, those of 7-Scenes (and the renderer) camera-to-world.
    """
    if cfg.pair_file is None:
        raise ValueError("the dataset config names no pair_file")
    records = read_pair_file(cfg.pair_file)
    rotation = "cam_from_world" if cfg.format == "cambridge" else "world_from_cam"
    # Rows of scenes left out are not resolved: their images need not be on disk.
    keep = [r for r in records if not cfg.scenes or r.scene_a in cfg.scenes]
    keep = [r for r in keep if r.scene_a not in cfg.exclude_scenes]
    return [frames_from_record(r, cfg.root, rotation) for r in keep]
