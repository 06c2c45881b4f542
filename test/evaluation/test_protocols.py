"""Protocols on rendered scenes: leave-one-scene-out folds, merged tables, resume; seen via CLI."""

from __future__ import annotations

import json
import logging
import shutil

import pytest
import yaml

from relformer_ros.data.datasets import DatasetConfig
from relformer_ros.evaluation.evaluate import NEAREST, SYMMETRIC_SUFFIX, EvalConfig
from relformer_ros.evaluation.metrics import ErrorSummary, average_of_medians
from relformer_ros.evaluation.protocols import leave_one_scene_out, training_scenes
from relformer_ros.evaluation.report import results_from_json
from relformer_ros.tools.protocol import main as protocol_main
from relformer_ros.training.config import train_config_from_dict


def _train_dict(root, **kw):
    data = {
        "model": {"preset": "tiny", "backbone": {"freeze": True}},
        "train_data": {"root": str(root), "split": "train",
                       "mining": {"num_neighbors": 5, "max_distance": None,
                                  "max_angle_deg": None}},
        "val_data": {"root": str(root), "split": "all"},
        "epochs": 2, "max_steps": 1, "val_pairs": 4, "val_overlap": [6.0, 60.0],
        "feature_copies": 1, "threads": 1,
    }  # fmt: skip
    data.update(kw)
    return data


def _eval_cfg(**kw):
    args = {"data": DatasetConfig(), "models": {}, "max_queries_per_scene": 4, "threads": 1}
    return EvalConfig(**{**args, **kw})


@pytest.fixture(scope="module")
def loso(tiny_scenes_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("loso")
    train_cfg = train_config_from_dict(_train_dict(tiny_scenes_root))
    report = leave_one_scene_out(train_cfg, _eval_cfg(), output_dir=out, progress=False)
    return report, out, train_cfg


def _fold_results(out, scene):
    return results_from_json((out / f"fold-{scene}" / "eval" / "results.json").read_text())


def test_each_fold_trains_without_its_scene_and_is_evaluated_on_it(loso, tiny_scenes_root):
    report, out, train_cfg = loso
    scenes = training_scenes(train_cfg)
    assert len(scenes) == 2 and report.scenes == scenes
    assert [f.scene for f in report.folds] == scenes
    for fold in report.folds:
        saved = yaml.safe_load((fold.train_dir / "config.yaml").read_text())
        assert saved["train_data"]["exclude_scenes"] == [fold.scene]
        assert saved["val_data"]["exclude_scenes"] == [fold.scene]  # same root: excluded too
        assert saved["max_steps"] == 1
        assert fold.checkpoint == fold.train_dir / "best.pt" and fold.checkpoint.is_file()
        results, meta = _fold_results(out, fold.scene)
        assert meta["protocol"] == "unseen"
        assert meta["config"]["data"]["scenes"] == [fold.scene]
        assert meta["config"]["models"] == {"relformer": str(fold.checkpoint)}
        assert set(results) == {NEAREST, "relformer", "relformer" + SYMMETRIC_SUFFIX}
        assert all(list(per) == [fold.scene] for per in results.values())


def test_merged_table_and_json_hold_every_fold(loso):
    report, out, _ = loso
    scenes = report.scenes
    md = (out / "results.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| Method |"))
    assert header == f"| Method | {scenes[0]} | {scenes[1]} | Avg. |"
    assert "| relformer |" in md and f"| {NEAREST} |" in md
    payload = json.loads((out / "results.json").read_text())
    assert payload["meta"]["protocol"] == "unseen"
    assert payload["meta"]["folds"][scenes[0]]["excluded_from_training"] == scenes[0]
    merged, _ = results_from_json((out / "results.json").read_text())
    assert set(merged) == {NEAREST, "relformer", "relformer" + SYMMETRIC_SUFFIX}
    for method, per_scene in merged.items():
        assert list(per_scene) == scenes
        for scene in scenes:
            assert per_scene[scene] == _fold_results(out, scene)[0][method][scene]
        avg = payload["results"][method]["average_of_medians"]
        assert (avg["position_m"], avg["rotation_deg"]) == pytest.approx(
            average_of_medians(per_scene)
        )
        assert all(isinstance(s, ErrorSummary) and s.count == 4 for s in per_scene.values())
    assert report.results == merged
    assert (out / "error_cdf.png").stat().st_size > 0


def test_rerun_skips_finished_folds_and_finishes_interrupted_ones(loso, tmp_path, caplog):
    report, src, _ = loso
    out = tmp_path / "loso"
    shutil.copytree(src, out)
    scenes = report.scenes
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("fold-*/*/*") if p.is_file()}
    caplog.set_level(logging.INFO, logger="relformer_ros")
    cfg = loso[2]
    again = leave_one_scene_out(cfg, _eval_cfg(), output_dir=out, progress=False)
    assert all(f.reused for f in again.folds)
    assert [f.checkpoint for f in again.folds] == [out / f"fold-{s}/train/best.pt" for s in scenes]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert sum("results found" in r.getMessage() for r in caplog.records) == 2
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]  # moved, not changed
    assert again.results == report.results

    # a fold interrupted after training is evaluated, its training resumed when it is too
    # short; a finished fold is relabelled when the model gets another name, not recomputed
    shutil.rmtree(out / f"fold-{scenes[0]}" / "eval")
    longer = train_config_from_dict(_train_dict(cfg.train_data.root, max_steps=2))
    caplog.clear()
    resumed = leave_one_scene_out(
        longer, _eval_cfg(models={"tiny": ""}), output_dir=out, progress=False
    )
    assert [f.reused for f in resumed.folds] == [False, True]
    assert any("resuming" in r.getMessage() for r in caplog.records)
    history = json.loads((out / f"fold-{scenes[0]}" / "train" / "history.json").read_text())
    assert [h["step"] for h in history] == [1, 2]
    assert set(resumed.results) == {NEAREST, "tiny", "tiny" + SYMMETRIC_SUFFIX}
    assert list(resumed.results["tiny"]) == scenes


def test_a_bad_scene_name_fails_before_any_work(loso, tmp_path, capsys):
    _, _, cfg = loso
    with pytest.raises(ValueError, match=r"held-out scene\(s\) \['nope'\] are not training"):
        leave_one_scene_out(cfg, _eval_cfg(), scenes=["nope"], output_dir=tmp_path / "x")
    assert not (tmp_path / "x").exists()
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump(_train_dict(cfg.train_data.root)))
    rc = protocol_main(["loso", "--train-config", str(config), "--scenes", "nope",
                        "--log-level", "WARNING"])  # fmt: skip
    assert rc == 1
    err = capsys.readouterr().err
    assert "relformer-protocol: error:" in err and "valid scenes" in err
    assert "Traceback" not in err


def test_a_rerun_with_another_recipe_is_refused_not_reported_under_it(loso, tmp_path, capsys):
    """Finished folds trained at lr 1e-3, rerun with lr 1e-5: the folds were skipped with a
    warning and results.json claimed lr 1e-5 for them."""
    _, src, cfg = loso
    out = tmp_path / "loso"
    shutil.copytree(src, out)
    other = _train_dict(cfg.train_data.root, optim={"lr": cfg.optim.lr / 100})
    with pytest.raises(ValueError, match=r"was trained with other settings \(optim.lr: "):
        leave_one_scene_out(train_config_from_dict(other), _eval_cfg(), output_dir=out)
    config = tmp_path / "other.yaml"
    config.write_text(yaml.safe_dump(other))
    rc = protocol_main(["loso", "--train-config", str(config), "--output-dir", str(out),
                        "--log-level", "WARNING", "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and "--no-resume to redo every fold" in err and "Traceback" not in err


def test_a_truncated_checkpoint_is_one_line_not_a_traceback(loso, tmp_path, capsys):
    report, _, cfg = loso
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(report.folds[0].checkpoint.read_bytes()[:1000])
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump(_train_dict(cfg.train_data.root)))
    out = str(tmp_path / "seen")
    rc = protocol_main(["seen", "--train-config", str(config), "--model", f"t={truncated}",
                        "--output-dir", out, "--log-level", "WARNING"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("relformer-protocol: error:") and "Traceback" not in err


def test_cli_seen_evaluates_the_test_sequences_of_the_training_scenes(loso, tmp_path, capsys):
    report, _, cfg = loso
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump(_train_dict(cfg.train_data.root)))
    rc = protocol_main([
        "seen", "--train-config", str(config), "--model", f"tiny={report.folds[0].checkpoint}",
        "--output-dir", str(tmp_path / "seen"), "--max-queries", "3", "--threads", "1",
        "--log-level", "WARNING",
    ])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert f"| Method | {report.scenes[0]} | {report.scenes[1]} | Avg. |" in text
    assert "| tiny |" in text and NEAREST in text
    payload = json.loads((tmp_path / "seen" / "results.json").read_text())
    assert payload["meta"]["protocol"] == "seen"
    cfg_used = payload["meta"]["config"]
    assert (cfg_used["query_split"], cfg_used["database_split"]) == ("test", "train")
    assert all(s["count"] == 3 for s in payload["results"]["tiny"]["scenes"].values())
