"""Localizer fixtures: a tiny model (random weights) and rendered anchor/query frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import build_model


@pytest.fixture(scope="session")
def tiny_model():
    torch.manual_seed(0)
    return build_model(preset("tiny")).eval()


@pytest.fixture(scope="session")
def tiny_frames(tiny_scenes_root):
    """(rgb images, world_from_cam poses, intrinsics) of one tiny scene, all sequences."""
    frames = read_seven_scenes(tiny_scenes_root / "synth-011", "all")
    images = [read_rgb(f.image_path) for f in frames]
    poses = np.stack([f.world_from_cam for f in frames])
    return images, poses, frames[0].intrinsics


@pytest.fixture
def localizer(tiny_model):
    # fp32: these tests compare the localizer's numbers with the model's own (test_inference.py
    # covers the other precisions)
    cfg = LocalizerConfig(top_k=3, threads=1, inference_precision="fp32")
    return Localizer(tiny_model, cfg, model_fingerprint="tiny-a")
