"""The shipped default model loads from the package and localizes a freshly rendered scene.

This is a smoke test of the shipped file. Its accuracy against the nearest-anchor baseline
is measured by relformer-eval and reported in docs/results.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.models import default_model_path


def test_the_default_model_ships_inside_the_package():
    path = default_model_path()
    assert path.is_file(), f"missing shipped model {path}"
    assert path.stat().st_size < 50 * 2**20
    _, cfg, meta = load_checkpoint(path)
    assert cfg.preset == "cpu" and cfg.translation_frame == "reference"
    assert len(meta["fingerprint"]) == 64


@pytest.mark.slow
def test_the_default_model_localizes_an_unseen_scene(tiny_scenes_root):
    scene = tiny_scenes_root / "synth-012"
    mapping, queries = read_seven_scenes(scene, "train"), read_seven_scenes(scene, "test")
    loc = Localizer.from_checkpoint(default_model_path(), LocalizerConfig(threads=1))
    for f in mapping[::2]:
        loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
    results = [loc.localize(read_rgb(f.image_path), f.intrinsics, 7) for f in queries[:4]]
    localized = [r for r in results if r.localized]
    assert localized, [getattr(r, "reason", "") for r in results]
    for r in localized:
        assert r.stamp_ns == 7 and np.all(np.isfinite(r.world_from_cam))
        assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
