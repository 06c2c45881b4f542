"""relformer-calibrate: a model's measured error goes into its checkpoint and the localizer's
covariance; the weights (and fingerprint) stay; bad input gives a clear error."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from relformer_ros.data.datasets import DatasetConfig
from relformer_ros.evaluation.calibrate import calibrate, write_calibration
from relformer_ros.evaluation.evaluate import EvalConfig, evaluate
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.calibration import CALIBRATION_KEY, Calibration, read_calibration
from relformer_ros.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import build_model
from relformer_ros.tools.calibrate import main as calibrate_main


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

    # a calibration the localizer could not read back is never written
    with pytest.raises(ValueError, match="position_sigma_m must be a positive number"):
        write_calibration(
            tiny_checkpoint, dataclasses.replace(cal, position_sigma_m=float("nan")),
            tmp_path / "nan.pt",
        )  # fmt: skip
    assert not (tmp_path / "nan.pt").exists()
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
    # a shrink needs at least 50 pairs: 8 are refused, the file stays as it was
    before = path.read_bytes()
    assert calibrate_main([*args, "--max-queries", "4", "--threads", "1", "--shrink-root",
                           str(tiny_scenes_root)]) == 1  # fmt: skip
    assert "too few to fit a translation shrink" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert calibrate_main([*args, "--max-queries", "4", "--threads", "1", "--forward-only"]) == 0
    assert "forward predictions" in capsys.readouterr().out
    assert not read_calibration(load_checkpoint(path)[2]["extra"]).symmetric
    assert not list(tmp_path.glob("*.tmp*"))
    # an --output that is a folder: refused before the calibration runs (it ran, then named
    # the temp file it could not rename)
    folder = tmp_path / "emptyd"
    folder.mkdir()
    assert calibrate_main([*args, "--threads", "1", "--output", str(folder)]) == 1
    err = capsys.readouterr().err
    assert f"{folder} is a folder, not a file" in err and "descriptors" not in err, err


def test_the_fitted_shrink_lowers_the_median_error_where_the_orders_disagree():
    from relformer_ros.evaluation.calibrate import fit_translation_shrink

    rng = np.random.default_rng(0)
    t_true = rng.normal(0, 0.3, size=(400, 3))
    # half the pairs: both orders agree and are right; half: they disagree and are noise
    noisy = np.arange(400) % 2 == 1
    t = np.where(noisy[:, None], rng.normal(0, 0.3, size=(400, 3)), t_true)
    d = np.where(noisy, 0.6, 0.01)
    shrink = fit_translation_shrink(t, d, t_true)
    assert shrink.disagreement_m is not None  # the disagreement matters here
    f = shrink.factor(d)
    assert f[0] > 0.9 and f[1] < 0.5
    err = lambda x: np.median(np.linalg.norm(x - t_true, axis=1))  # noqa: E731
    assert err(f[:, None] * t) < err(t)
    # predictions that are right everywhere are not shrunk
    assert fit_translation_shrink(t_true, d, t_true).factor(d) == pytest.approx(np.ones(400))
    with pytest.raises(ValueError, match="too few"):
        fit_translation_shrink(t[:10], d[:10], t_true[:10])


def test_a_calibration_with_a_shrink_matches_relformer_eval_and_reaches_the_localizer(
    tiny_scenes_root, tiny_checkpoint, tmp_path
):
    torch.set_num_threads(1)
    model, _, _ = load_checkpoint(tiny_checkpoint)
    cfg = _cfg(tiny_scenes_root, tmp_path)
    # the shrink fitted on the same scenes twice (24 pooled pairs, enough for this test's
    # minimum), the error measured on them once
    cal = calibrate(model.eval(), cfg, shrink_on=[cfg, cfg], min_shrink_pairs=20)
    assert cal.pairs == 12 and cal.translation_shrink.pairs == 24
    assert cal.translation_shrink.root == str(tiny_scenes_root)
    out = write_calibration(tiny_checkpoint, cal, tmp_path / "shrunk.pt")
    assert read_calibration(load_checkpoint(out)[2]["extra"]) == cal
    # relformer-eval applies the checkpoint's shrink to its symmetric rows: the same errors
    report = evaluate(dataclasses.replace(cfg, models={"tiny": str(out)}))
    pos = np.concatenate([e[0] for e in report.errors["tiny, symmetric"].values()])
    assert cal.position_sigma_m == pytest.approx(np.sqrt(np.mean(pos**2) / 3))
    assert cal.median_position_m == pytest.approx(np.median(pos))
    # no shrink is on the grid: the fitted one is never worse on the pairs it was fitted on
    assert cal.median_position_m <= calibrate(model.eval(), cfg).median_position_m + 1e-12
    loc = Localizer.from_checkpoint(out, LocalizerConfig(threads=1))
    assert loc.translation_shrink == cal.translation_shrink
    assert (
        Localizer.from_checkpoint(
            out, LocalizerConfig(threads=1, symmetric=False)
        ).translation_shrink
        is None
    )
    with pytest.raises(ValueError, match="symmetric predictions only"):
        calibrate(model.eval(), cfg, symmetric=False, shrink_on=[cfg])
    with pytest.raises(ValueError, match="too few"):
        calibrate(model.eval(), cfg, shrink_on=[cfg])  # 12 pairs


def test_too_few_shrink_pairs_are_refused_before_any_prediction(
    tiny_scenes_root, tiny_checkpoint, tmp_path, monkeypatch
):
    """The pairs are counted when built (poses only): the network ran over every pair first
    (on a real set, minutes) and then refused them."""
    import relformer_ros.evaluation.calibrate as calibrate_module

    predicted = []
    real_predict = calibrate_module._predict

    def counting_predict(*args, **kwargs):
        predicted.append(args[1])
        return real_predict(*args, **kwargs)

    monkeypatch.setattr(calibrate_module, "_predict", counting_predict)
    model, _, _ = load_checkpoint(tiny_checkpoint)
    cfg = _cfg(tiny_scenes_root, tmp_path)
    with pytest.raises(ValueError, match="12 pairs are too few to fit a translation shrink"):
        calibrate(model.eval(), cfg, shrink_on=[cfg])
    assert predicted == []
    cal = calibrate(model.eval(), cfg, shrink_on=[cfg, cfg], min_shrink_pairs=20)
    assert cal.translation_shrink.pairs == 24 and predicted == [cfg]  # once for both lists


def test_an_invalid_stored_calibration_is_refused():
    good = Calibration(0.3, 8.0, 10, ("a",), "root", "overlap", 0.2, 5.0).to_dict()
    assert read_calibration({}) is None
    assert read_calibration({CALIBRATION_KEY: good}).rotation_sigma_deg == 8.0
    # written before symmetric inference existed: a forward-pass calibration
    older = {k: v for k, v in good.items() if k != "symmetric"}
    assert read_calibration({CALIBRATION_KEY: older}).symmetric is False
    assert read_calibration({CALIBRATION_KEY: good}).translation_shrink is None
    shrink = {"scale": 0.8, "disagreement_m": 0.5}
    shrunk = {**good, "symmetric": True, "translation_shrink": shrink}
    assert read_calibration({CALIBRATION_KEY: shrunk}).translation_shrink.factor(0.5) == 0.4
    with_origin = {**good, "symmetric": True,
                   "translation_shrink": {**shrink, "pairs": 470, "root": "val"}}  # fmt: skip
    assert read_calibration({CALIBRATION_KEY: with_origin}).translation_shrink.pairs == 470
    for bad in ({**good, "position_sigma_m": -1.0}, {**good, "rotation_sigma_deg": float("nan")},
                {k: v for k, v in good.items() if k != "pairs"}, {**good, "extra": 1},
                {**shrunk, "translation_shrink": {"scale": 0.8}},
                {**shrunk, "translation_shrink": {"scale": 3.0, "disagreement_m": None}},
                {**shrunk, "translation_shrink": {**shrink, "origin": "x"}},
                {**shrunk, "symmetric": False}):  # fmt: skip
        with pytest.raises(CheckpointError, match="calibration is invalid"):
            read_calibration({CALIBRATION_KEY: bad})
