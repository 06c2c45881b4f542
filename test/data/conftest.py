"""Shared fixtures of the data tests: small, fast synthetic scenes."""

from __future__ import annotations

import pytest

from relformer_ros.data.synthetic.generate import RenderConfig
from relformer_ros.data.synthetic.scene import SceneConfig

SMALL_SCENE = SceneConfig(texture_size=64)


@pytest.fixture(scope="session")
def small_render_config() -> RenderConfig:
    """64x48 images, 2 sequences of 12 frames, cheap textures."""
    return RenderConfig(
        width=64, height=48, num_sequences=2, frames_per_sequence=12, scene=SMALL_SCENE
    )


@pytest.fixture(scope="session")
def rendered_scene(tmp_path_factory, small_render_config):
    """A small scene written by ``render_scene`` (read-only for tests)."""
    from relformer_ros.data.synthetic.generate import render_scene

    return render_scene(small_render_config, tmp_path_factory.mktemp("synth") / "synth-007", 7)
