"""Fixtures shared across test folders: a tiny rendered multi-scene dataset."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_scenes_root(tmp_path_factory):
    """Two 80x64 synthetic scenes (seeds 11, 12), 2 sequences of 10 frames; read-only."""
    from relformer_ros.data.synthetic.generate import RenderConfig, render_dataset
    from relformer_ros.data.synthetic.scene import SceneConfig

    cfg = RenderConfig(
        width=80,
        height=64,
        num_sequences=2,
        frames_per_sequence=10,
        test_sequences=1,
        scene=SceneConfig(texture_size=64),
    )
    root = tmp_path_factory.mktemp("tiny_scenes")
    render_dataset(cfg, root, num_scenes=2, seed=11)
    return root
