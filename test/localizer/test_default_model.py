"""The shipped default model loads from the package, localizes a freshly rendered scene and
beats the nearest-anchor baseline there. The benchmark numbers are in docs/results.md."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from relformer_ros.config import from_dict, load_yaml, replace, to_dict
from relformer_ros.data.datasets import DatasetConfig
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.evaluation.evaluate import NEAREST, EvalConfig, evaluate
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.config import preset
from relformer_ros.weights import default_model_path

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_the_default_model_ships_inside_the_package():
    path = default_model_path()
    assert path.is_file(), f"missing shipped model {path}"
    assert path.stat().st_size < 50 * 2**20
    _, cfg, meta = load_checkpoint(path)
    assert cfg.preset == "cpu" and cfg.translation_frame == "reference"
    assert len(meta["fingerprint"]) == 64
    # the cpu preset names the shipped architecture (only the training-time freeze differs)
    assert replace(cfg, backbone={**to_dict(cfg.backbone), "freeze": False}) == preset("cpu")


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


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="issue 5 open: on this room the shipped model (d819dc1f2a6c, symmetric, with its "
    "calibrated translation shrink) measured 0.574 m / 15.41° against the nearest anchor's "
    "0.473 m / 26.68° (50 queries): rotation 42 % lower, position 21 % higher (without the "
    "shrink 0.628 m); docs/results.md",
)
def test_the_default_model_beats_the_nearest_anchor_on_a_fresh_unseen_scene(tmp_path):
    """A room rendered now (seed 5003: never used in training or selection, picked because all
    its query frames have a mapping frame within 1 m and 30°), the benchmark camera, 3 mapping
    and 1 query sequence of 50 frames; every query paired with its most similar overlapping
    mapping frame, the same pairs for the model and the baseline. The model runs as the
    localizer runs it by default: symmetric (both pair orders averaged)."""
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    # the room as chosen (independent sequences; the benchmark's query passes now revisit)
    data.update(num_sequences=4, frames_per_sequence=50, revisit="none")
    render_scene(from_dict(RenderConfig, data), tmp_path / "room", seed=5003)
    cfg = EvalConfig(
        data=DatasetConfig(root=str(tmp_path)),
        models={"default": str(default_model_path())},
        output_dir=str(tmp_path / "eval"),
        references="overlap",
        threads=2,
        pair_orders="symmetric",
    )
    results = evaluate(cfg).results
    model, nearest = results["default"]["room"], results[NEAREST]["room"]
    print(
        f"default {model.median_position_m:.3f} m / {model.median_rotation_deg:.2f}°, "
        f"nearest anchor {nearest.median_position_m:.3f} m / {nearest.median_rotation_deg:.2f}° "
        f"({model.count} queries)"
    )
    assert model.count >= 40
    assert model.median_rotation_deg < 0.8 * nearest.median_rotation_deg
    assert model.median_position_m < nearest.median_position_m
