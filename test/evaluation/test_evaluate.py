"""relformer-eval on rendered scenes: same pairs for every method, honest baseline, outputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from relformer_ros.data.datasets import DatasetConfig
from relformer_ros.data.pair_file import record_from_frames, write_pair_file
from relformer_ros.evaluation.evaluate import (
    NEAREST,
    SYMMETRIC_SUFFIX,
    EvalConfig,
    build_pairs,
    evaluate,
    report_rows,
    trajectory_methods,
)
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.tools.evaluate import main as eval_main
from relformer_ros.training.config import train_config_from_dict
from relformer_ros.training.trainer import train


@pytest.fixture(scope="module")
def tiny_checkpoint(tiny_scenes_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny_run")
    cfg = train_config_from_dict({
        "model": {"preset": "tiny", "backbone": {"freeze": True}},
        "train_data": {"root": str(tiny_scenes_root),
                       "mining": {"max_distance": None, "max_angle_deg": None}},
        "epochs": 1, "feature_copies": 1, "output_dir": str(out), "threads": 1,
    })  # fmt: skip
    return train(cfg, progress=False).last_checkpoint


def test_every_method_is_scored_on_the_same_pairs(tiny_scenes_root, tiny_checkpoint, tmp_path):
    cfg = EvalConfig(
        data=DatasetConfig(root=str(tiny_scenes_root)),
        models={"tiny": str(tiny_checkpoint)},
        output_dir=str(tmp_path / "eval"),
        max_queries_per_scene=6,
        threads=1,
    )
    pairs = build_pairs(cfg)
    report = evaluate(cfg)
    sym = "tiny" + SYMMETRIC_SUFFIX
    assert set(report.results) == {NEAREST, "tiny", sym}  # pair_orders "both" by default
    for sp in pairs:
        assert len(sp.queries) == 6 and all(r.scene == sp.scene for r in sp.references)
        assert all(q.sequence == "seq-02" for q in sp.queries)  # the test split
        assert all(r.sequence == "seq-01" for r in sp.references)  # the database
        # the baseline's numbers are the query-reference pose differences themselves
        gt = np.stack([f.world_from_cam for f in sp.queries])
        ref = np.stack([f.world_from_cam for f in sp.references])
        pos, rot = pose_errors(ref, gt)
        s = report.results[NEAREST][sp.scene]
        assert s.median_position_m == pytest.approx(np.median(pos))
        assert s.median_rotation_deg == pytest.approx(np.median(rot))
        assert report.results["tiny"][sp.scene].count == report.results[sym][sp.scene].count == 6
        assert report.results["tiny"][sp.scene] != report.results[sym][sp.scene]
    out = tmp_path / "eval"
    payload = json.loads((out / "results.json").read_text())
    assert set(payload["results"]) == {NEAREST, "tiny", sym}
    md = (out / "results.md").read_text()
    assert md.count("| tiny |") == 2 and md.count(f"| {sym} |") == 2
    assert (out / "error_cdf.png").stat().st_size > 0
    # one order only: one row per model; the symmetric row is the same as in "both"
    for orders, name in (("forward", "tiny"), ("symmetric", "tiny")):
        one = evaluate(
            dataclasses.replace(cfg, pair_orders=orders, output_dir=str(tmp_path / orders))
        )
        assert set(one.results) == {NEAREST, name}
        expect = report.results["tiny" if orders == "forward" else sym]
        assert one.results[name] == expect
    assert (out / "error_cdf.png").stat().st_size > 0
    assert len(list(out.glob("trajectory_*.png"))) == 2


def test_pair_file_replaces_retrieval_and_cli_prints_the_table(
    tiny_scenes_root, tiny_checkpoint, tmp_path, capsys
):
    cfg = EvalConfig(
        data=DatasetConfig(root=str(tiny_scenes_root)), models={}, max_queries_per_scene=4
    )
    pairs = build_pairs(cfg)
    records = [
        record_from_frames(q, r)
        for sp in pairs
        for q, r in zip(sp.queries, sp.references, strict=True)
    ]
    pair_file = tmp_path / "pairs.csv"
    write_pair_file(pair_file, records)
    rc = eval_main([
        "--root", str(tiny_scenes_root), "--pair-file", str(pair_file),
        "--model", f"tiny={tiny_checkpoint}", "--output-dir", str(tmp_path / "cli"),
        "--threads", "1", "--log-level", "WARNING",
    ])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "| Method |" in text and "| tiny |" in text and NEAREST in text
    assert "median position [m] / orientation [deg]" in text  # the cells' units, on stdout too
    got = json.loads((tmp_path / "cli" / "results.json").read_text())["results"][NEAREST]
    assert sum(s["count"] for s in got["scenes"].values()) == len(records)


def test_the_cli_names_a_bad_checkpoint_or_dataset_in_one_line(tiny_scenes_root, tmp_path, capsys):
    """Before: a traceback, and a bad checkpoint only after every descriptor was computed."""
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    afile, gpu = tmp_path / "afile", tmp_path / "gpu.yaml"
    afile.write_text("")
    gpu.write_text("device: gpu\n")
    base = ["--output-dir", str(tmp_path / "out"), "--threads", "1", "--log-level", "WARNING"]
    root = ["--root", str(tiny_scenes_root)]
    for args, message in [
        # checked before any work (the folder was refused only after it, the device as a
        # traceback, a name given twice kept the second model without a word)
        ([*root, "--output-dir", str(afile)], "output_dir: " + f"{afile} is a file, not a folder"),
        ([*root, "--config", str(gpu)], "device must be cpu, cuda or cuda:N, got 'gpu'"),
        ([*root, "--model", f"m={junk}", "--model", f"m={junk}"], "--model 'm' given twice"),
        (["--root", str(tiny_scenes_root), "--model", f"x={junk}"], "junk.pt: unreadable"),
        (["--root", str(tmp_path / "none")], "none"),
        (["--root", str(tiny_scenes_root), "--model", "no-equals-sign"], "NAME=PATH"),
        (["--root", str(tiny_scenes_root), "--max-queries", "-3"], "max_queries_per_scene must"),
    ]:
        assert eval_main([*base, *args]) == 1, args
        err = capsys.readouterr().err
        assert err.startswith("relformer-eval: error: ") and message in err, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_a_damaged_image_is_named_not_its_scene_silently_skipped(
    tiny_scenes_root, tmp_path, capsys
):
    """A truncated colour image of one scene: the error names the file, exit 1. Before, the
    scene was skipped with "no query has an overlapping reference" and the run exited 0 with
    the other scene's table."""
    import shutil

    root = tmp_path / "scenes"
    shutil.copytree(tiny_scenes_root, root)
    image = sorted((root / sorted(p.name for p in root.iterdir())[1]).rglob("*.color.png"))[3]
    image.write_bytes(image.read_bytes()[:40])
    argv = ["--root", str(root), "--max-queries-per-scene", "0", "--threads", "1"]
    assert eval_main([*argv, "--output-dir", str(tmp_path / "out"), "--log-level", "ERROR"]) == 1
    err = capsys.readouterr().err
    assert image.name in err and "not readable" in err, err
    assert not (tmp_path / "out" / "results.json").exists()


def test_overlap_references_stay_within_the_pose_bounds(tiny_scenes_root):
    from relformer_ros.data.pairs import rotation_angle_deg

    # the tiny scenes' two sequences are 3-5 m apart: loose bounds pair every query,
    # tight ones leave no overlapping reference and the scenes are skipped
    loose = EvalConfig(
        data=DatasetConfig(root=str(tiny_scenes_root)), models={}, references="overlap",
        overlap_distance_m=6.0, overlap_angle_deg=60.0,
    )  # fmt: skip
    pairs = build_pairs(loose)
    assert [len(sp.queries) for sp in pairs] == [10, 10]
    for sp in pairs:
        for q, r in zip(sp.queries, sp.references, strict=True):
            assert np.linalg.norm(q.position - r.position) <= 6.0
            assert rotation_angle_deg(q.world_from_cam, r.world_from_cam) <= 60.0
    tight = dataclasses.replace(loose, overlap_distance_m=1.0)
    assert build_pairs(tight) == []


def test_no_scene_with_a_pair_is_an_error_not_an_empty_report(tiny_scenes_root, tmp_path, capsys):
    """Before: exit 0, results.json with no results and a table whose rows did not line up."""
    out = tmp_path / "out"
    argv = ["--root", str(tiny_scenes_root), "--references", "overlap", "--max-queries", "3"]
    argv += ["--output-dir", str(out), "--threads", "1", "--log-level", "ERROR"]
    config = tmp_path / "eval.yaml"
    config.write_text("overlap_distance_m: 1.0\n")  # the tiny scenes' sequences are 3-5 m apart
    assert eval_main([*argv, "--config", str(config)]) == 1
    err = capsys.readouterr().err
    assert "relformer-eval: error: " in err and "nothing to evaluate" in err, err  # after tqdm's
    assert not (out / "results.json").exists()


def test_a_rerun_leaves_no_trajectory_plot_of_another_runs_scenes(tiny_scenes_root, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory_synth-0.png").write_bytes(b"an earlier run's scene")
    cfg = EvalConfig(
        data=DatasetConfig(root=str(tiny_scenes_root)), models={}, max_queries_per_scene=3,
        output_dir=str(out), threads=1,
    )  # fmt: skip
    report = evaluate(cfg)
    drawn = sorted(p.name for p in out.glob("trajectory_*.png"))
    assert drawn == sorted(f"trajectory_{scene}.png" for scene in report.results[NEAREST])


def test_trajectory_plots_draw_a_readable_selection_of_rows(tiny_scenes_root):
    models = {f"m{i}": f"m{i}.pt" for i in range(5)}
    cfg = EvalConfig(data=DatasetConfig(root=str(tiny_scenes_root)), models=models)
    rows = report_rows(cfg)
    assert rows[0] == NEAREST and len(rows) == 11 and rows[2] == "m0" + SYMMETRIC_SUFFIX
    # ten model rows: the first four symmetric ones
    assert trajectory_methods(cfg, rows) == [f"m{i}{SYMMETRIC_SUFFIX}" for i in range(4)]
    few = dataclasses.replace(cfg, models={"a": "a.pt"})
    assert trajectory_methods(few, report_rows(few)) == ["a", "a" + SYMMETRIC_SUFFIX]
    chosen = dataclasses.replace(cfg, trajectory_methods=("m3", NEAREST))
    assert trajectory_methods(chosen, rows) == ["m3", NEAREST]
    # a misspelt row fails at once, before any pair is built or checkpoint read
    bad = dataclasses.replace(cfg, trajectory_methods=("m9, symmetric",))
    with pytest.raises(ValueError, match=r"\['m9, symmetric'\] are not report rows"):
        evaluate(bad)
