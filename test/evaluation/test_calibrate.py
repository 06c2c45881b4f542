"""relformer-calibrate: a model's measured error goes into its checkpoint and the localizer's
covariance; the weights (and fingerprint) stay; bad input gives a clear error."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from relformer_ros.evaluation.calibrate import calibrate, write_calibration
from relformer_ros.evaluation.evaluate import EvalConfig, evaluate
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.calibration import CALIBRATION_KEY, Calibration, read_calibration
from relformer_ros.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import build_model
from relformer_ros.tools.calibrate import main as calibrate_main
from relformer_ros.training.config import DatasetConfig


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("cal") / "tiny.pt"
    save_checkpoint(path, build_model(preset("tiny")).eval(), extra={"note": "kept"})
    return path


def _cfg(root, tmp_path):
    return EvalConfig(
        data=DatasetConfig(root=str(root)),
        models={},
        output_dir=str(tmp_path / "eval"),
        max_queries_per_scene=6,
        threads=1,
    )


def test_sigma_is_the_per_axis_rms_of_isotropic_errors():
    from relformer_ros.model.calibration import sigma_from_errors

    assert sigma_from_errors(np.array([np.sqrt(3.0)])) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    e = np.linalg.norm(rng.normal(0, 0.2, size=(20000, 3)), axis=1)
    assert sigma_from_errors(e) == pytest.approx(0.2, rel=0.02)
    with pytest.raises(ValueError, match="no errors"):
        sigma_from_errors(np.array([]))


def test_calibration_matches_the_evaluation_errors_and_reaches_the_localizer(
    tiny_scenes_root, tiny_checkpoint, tmp_path
):
    torch.set_num_threads(1)
    model, _, meta = load_checkpoint(tiny_checkpoint)
    cal = calibrate(model.eval(), _cfg(tiny_scenes_root, tmp_path))
    forward = calibrate(model.eval(), _cfg(tiny_scenes_root, tmp_path), symmetric=False)
    assert cal.symmetric and not forward.symmetric
    # the same pairs as relformer-eval: its per-pair errors give the same sigmas, the symmetric
    # calibration those of the symmetric rows, the forward one those of the forward rows
    cfg = _cfg(tiny_scenes_root, tmp_path)
    report = evaluate(dataclasses.replace(cfg, models={"tiny": str(tiny_checkpoint)}))
    for c, name in ((cal, "tiny, symmetric"), (forward, "tiny")):
        pos = np.concatenate([report.errors[name][s][0] for s in report.errors[name]])
        rot = np.concatenate([report.errors[name][s][1] for s in report.errors[name]])
        assert c.pairs == len(pos) == 12
        assert c.position_sigma_m == pytest.approx(np.sqrt(np.mean(pos**2) / 3))
        assert c.rotation_sigma_deg == pytest.approx(
            np.degrees(np.sqrt(np.mean(np.radians(rot) ** 2) / 3))
        )
        assert c.median_rotation_deg == pytest.approx(np.median(rot))
    assert forward.median_rotation_deg != pytest.approx(cal.median_rotation_deg)

    out = write_calibration(tiny_checkpoint, cal, tmp_path / "calibrated.pt")
    _, _, new_meta = load_checkpoint(out)
    assert new_meta["fingerprint"] == meta["fingerprint"]  # same weights
    assert new_meta["extra"]["note"] == "kept"
    assert read_calibration(new_meta["extra"]) == cal
    loc = Localizer.from_checkpoint(out, LocalizerConfig(threads=1))
    assert loc.calibration == cal
    assert loc.cfg.fusion.model_position_sigma_m == cal.position_sigma_m
    assert loc.cfg.fusion.model_rotation_sigma_deg == cal.rotation_sigma_deg
    # ... unless the configured values are asked for
    fixed = Localizer.from_checkpoint(out, LocalizerConfig(threads=1, use_model_calibration=False))
    assert fixed.calibration is None
    assert (
        fixed.cfg.fusion.model_position_sigma_m == LocalizerConfig().fusion.model_position_sigma_m
    )
    # an uncalibrated checkpoint falls back to the configured values
    plain = Localizer.from_checkpoint(tiny_checkpoint, LocalizerConfig(threads=1))
    assert plain.calibration is None


def test_the_cli_calibrates_in_place_atomically_and_reports_bad_input(
    tiny_scenes_root, tiny_checkpoint, tmp_path, capsys
):
    path = tmp_path / "model.pt"
    shutil.copy(tiny_checkpoint, path)
    before = path.read_bytes()
    assert calibrate_main([str(path), "--root", str(tmp_path / "nowhere"), "--threads", "1"]) == 1
    assert "relformer-calibrate: error:" in capsys.readouterr().err
    assert path.read_bytes() == before  # a failed run leaves the file as it was
    args = [str(path), "--root", str(tiny_scenes_root), "--references", "retrieval"]
    assert calibrate_main([*args, "--max-queries", "4", "--threads", "1"]) == 0
    assert "1σ per axis" in capsys.readouterr().out
    cal = read_calibration(load_checkpoint(path)[2]["extra"])
    assert cal is not None and cal.pairs == 8 and cal.references == "retrieval" and cal.symmetric
    assert calibrate_main([*args, "--max-queries", "4", "--threads", "1", "--forward-only"]) == 0
    assert "forward predictions" in capsys.readouterr().out
    assert not read_calibration(load_checkpoint(path)[2]["extra"]).symmetric
    assert not list(tmp_path.glob("*.tmp*"))


def test_an_invalid_stored_calibration_is_refused():
    good = Calibration(0.3, 8.0, 10, ("a",), "root", "overlap", 0.2, 5.0).to_dict()
    assert read_calibration({}) is None
    assert read_calibration({CALIBRATION_KEY: good}).rotation_sigma_deg == 8.0
    # written before symmetric inference existed: a forward-pass calibration
    older = {k: v for k, v in good.items() if k != "symmetric"}
    assert read_calibration({CALIBRATION_KEY: older}).symmetric is False
    for bad in ({**good, "position_sigma_m": -1.0}, {**good, "rotation_sigma_deg": float("nan")},
                {k: v for k, v in good.items() if k != "pairs"}, {**good, "extra": 1}):  # fmt: skip
        with pytest.raises(CheckpointError, match="calibration is invalid"):
            read_calibration({CALIBRATION_KEY: bad})
