"""The feature cache key: what the stored maps depend on, and nothing else."""

import dataclasses

from relformer_ros.config import replace
from relformer_ros.model.config import preset
from relformer_ros.training.config import DatasetConfig
from relformer_ros.training.feature_bank import bank_key
from relformer_ros.training.frames import load_frames


def test_key_follows_the_stored_maps_not_the_heads(tiny_scenes_root):
    frames = load_frames(DatasetConfig(root=str(tiny_scenes_root), split="train"))
    cfg = preset("tiny")
    key = bank_key(cfg, frames, 1, 0)
    # same backbone maps: the conv ablation and other rotation parameters share the cache
    assert bank_key(replace(cfg, variant="conv"), frames, 1, 0) == key
    assert bank_key(replace(cfg, rotation_repr="quat"), frames, 1, 0) == key
    # no maps (baseline), other pooling, views, seed or images: another cache
    pooled = dataclasses.replace(cfg, rot=dataclasses.replace(cfg.rot, pool=2))
    others = [
        bank_key(replace(cfg, variant="baseline"), frames, 1, 0),
        bank_key(pooled, frames, 1, 0),
        bank_key(cfg, frames, 2, 0),
        bank_key(cfg, frames, 2, 1),
        bank_key(cfg, frames[:-1], 1, 0),
    ]
    assert key not in others and len(set(others)) == len(others)


def test_key_changes_when_a_dataset_is_written_again_in_place(tiny_scenes_root, tmp_path):
    import shutil

    import numpy as np

    root = tmp_path / "copy"
    shutil.copytree(tiny_scenes_root, root)
    frames = load_frames(DatasetConfig(root=str(root), split="train"))
    cfg = preset("tiny")
    key = bank_key(cfg, frames, 1, 0)
    assert bank_key(cfg, load_frames(DatasetConfig(root=str(root), split="train")), 1, 0) == key
    # another trajectory at the same paths: the poses differ
    moved = [dataclasses.replace(frames[0], world_from_cam=np.eye(4)), *frames[1:]]
    assert bank_key(cfg, moved, 1, 0) != key
    # an image rewritten with other content
    with open(frames[0].image_path, "ab") as f:
        f.write(b"\0")
    assert bank_key(cfg, frames, 1, 0) != key
