"""Training runs end to end on rendered scenes: outputs, determinism, resume, config errors."""

from __future__ import annotations

import csv
import json
import re
import shutil

import pytest
import torch

from relformer_ros.config import ConfigError
from relformer_ros.model.checkpoint import CheckpointError, load_checkpoint
from relformer_ros.resources import config_path
from relformer_ros.tools.train import main as train_main
from relformer_ros.training import trainer
from relformer_ros.training.config import load_train_config, train_config_from_dict
from relformer_ros.training.train_state import ResumeError
from relformer_ros.training.trainer import RunExistsError, train, warmup_factor


def _cfg(root, out, **kw):
    data = {
        "model": {"preset": "tiny", "backbone": {"freeze": True}},
        "train_data": {"root": str(root), "split": "train",
                       "mining": {"num_neighbors": 5, "max_distance": None,
                                  "max_angle_deg": None}},
        "val_data": {"root": str(root), "split": "all"},
        "epochs": 2,
        "val_pairs": 8,
        "val_overlap": [6.0, 60.0],
        "feature_copies": 2,
        "output_dir": str(out),
        "threads": 1,
    }  # fmt: skip
    data.update(kw)
    return train_config_from_dict(data)


def test_training_writes_checkpoints_logs_and_is_deterministic(tiny_scenes_root, tmp_path):
    cfg = _cfg(tiny_scenes_root, tmp_path / "a")
    result = train(cfg, progress=False)
    out = tmp_path / "a"
    for name in ("last.pt", "best.pt", "last.state.pt", "history.json", "config.yaml"):
        assert (out / name).is_file(), name
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    for key in ("val_median_position_m", "val_median_rotation_deg", "nearest_median_rotation_deg"):
        assert key in history[-1]
    # 20 train-split frames (10 per scene), batch 8 -> 2 steps per epoch
    assert result.steps == 4
    rows = list(csv.reader((out / "train_log.csv").open()))
    assert rows[0][:4] == ["step", "epoch", "lr", "loss"]
    assert [r[:2] for r in rows[1:]] == [["2", "1"], ["4", "2"]]  # each epoch's last step too

    _model, mcfg, meta = load_checkpoint(out / "last.pt")
    assert mcfg == cfg.model
    assert json.loads(meta["extra"]["metrics"])["step"] == 4

    again = train(_cfg(tiny_scenes_root, tmp_path / "b"), progress=False)
    fp_a = load_checkpoint(result.last_checkpoint)[2]["fingerprint"]
    fp_b = load_checkpoint(again.last_checkpoint)[2]["fingerprint"]
    assert fp_a == fp_b, "training with the same seed on CPU must be deterministic"


def test_symmetric_validation_scores_the_same_training_differently(tiny_scenes_root, tmp_path):
    plain = train(_cfg(tiny_scenes_root, tmp_path / "a"), progress=False)
    sym = train(_cfg(tiny_scenes_root, tmp_path / "s", val_symmetric=True), progress=False)
    # validation does not touch the training: the same weights ...
    fp = [load_checkpoint(r.last_checkpoint)[2]["fingerprint"] for r in (plain, sym)]
    assert fp[0] == fp[1]
    # ... scored on other predictions (the baseline's numbers are the same pairs')
    h_plain = json.loads((tmp_path / "a" / "history.json").read_text())[-1]
    h_sym = json.loads((tmp_path / "s" / "history.json").read_text())[-1]
    assert h_sym["nearest_median_rotation_deg"] == h_plain["nearest_median_rotation_deg"]
    assert h_sym["val_median_rotation_deg"] != h_plain["val_median_rotation_deg"]


def test_resume_continues_exactly(tiny_scenes_root, tmp_path):
    full = train(_cfg(tiny_scenes_root, tmp_path / "full", epochs=3), progress=False)
    part = _cfg(tiny_scenes_root, tmp_path / "part", epochs=1)
    train(part, progress=False)
    resumed = train(
        _cfg(tiny_scenes_root, tmp_path / "part", epochs=3), resume=True, progress=False
    )
    assert resumed.steps == full.steps
    fp_full = load_checkpoint(full.last_checkpoint)[2]["fingerprint"]
    fp_resumed = load_checkpoint(resumed.last_checkpoint)[2]["fingerprint"]
    assert fp_full == fp_resumed
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3]


def test_a_crash_between_last_pt_and_its_state_still_resumes_exactly(tiny_scenes_root, tmp_path):
    # epoch 2 wrote last.pt, then the process died before last.state.pt: the state of epoch 1
    # (with its own weights) is what is left, and resuming from it must give the same run
    full = train(_cfg(tiny_scenes_root, tmp_path / "full", epochs=3), progress=False)
    out = tmp_path / "crashed"
    train(_cfg(tiny_scenes_root, out, epochs=1), progress=False)
    state_epoch_1 = (out / "last.state.pt").read_bytes()
    train(_cfg(tiny_scenes_root, out, epochs=2), resume=True, progress=False)
    (out / "last.state.pt").write_bytes(state_epoch_1)
    resumed = train(_cfg(tiny_scenes_root, out, epochs=3), resume=True, progress=False)
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3]
    fingerprint = load_checkpoint(resumed.last_checkpoint)[2]["fingerprint"]
    assert fingerprint == load_checkpoint(full.last_checkpoint)[2]["fingerprint"]


def test_a_resume_after_a_kill_logs_each_step_once(tiny_scenes_root, tmp_path, monkeypatch):
    """A run killed after logging steps its state does not hold (here: the state of epoch 1
    put back after epoch 2, and a torn last row): the resumed log equals the uninterrupted
    run's, each step once (every step logged: these runs have 2 steps an epoch)."""
    monkeypatch.setattr(trainer, "LOG_EVERY", 1)
    full = tmp_path / "full"
    train(_cfg(tiny_scenes_root, full, epochs=3), progress=False)
    out = tmp_path / "killed"
    train(_cfg(tiny_scenes_root, out, epochs=1), progress=False)
    state_epoch_1 = (out / "last.state.pt").read_bytes()
    train(_cfg(tiny_scenes_root, out, epochs=2), resume=True, progress=False)
    (out / "last.state.pt").write_bytes(state_epoch_1)
    with (out / "train_log.csv").open("a") as f:
        f.write("5,2,0.00")  # a row cut by the kill
    train(_cfg(tiny_scenes_root, out, epochs=3), resume=True, progress=False)
    rows = list(csv.reader((out / "train_log.csv").open()))
    expected = list(csv.reader((full / "train_log.csv").open()))
    assert [r[0] for r in expected] == ["step", "1", "2", "3", "4", "5", "6"]
    assert [r[0] for r in rows] == [r[0] for r in expected]  # each step once, in order
    assert rows == expected


def test_a_fresh_run_in_a_used_folder_is_refused_unless_it_overwrites(tiny_scenes_root, tmp_path):
    """Before, a run without --resume in a used folder replaced its last.pt and best.pt without
    a word and left the old run's epoch checkpoints beside the new ones."""
    out = tmp_path / "used"
    out.mkdir()
    old = {"best.pt": b"a previous run's best", "epoch-003.pt": b"a previous run's epoch 3"}
    for name, data in old.items():
        (out / name).write_bytes(data)
    cfg = _cfg(tiny_scenes_root, out, epochs=1, val_data=None)
    with pytest.raises(RunExistsError, match=r"holds a run \(best\.pt, epoch-003\.pt\)"):
        train(cfg, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old  # nothing computed or written
    result = train(cfg, progress=False, overwrite=True)
    assert load_checkpoint(result.best_checkpoint)[2]["fingerprint"]
    assert not (out / "epoch-003.pt").exists()


def test_a_resume_that_would_train_differently_is_refused_before_any_work(
    tiny_scenes_root, tmp_path
):
    """Before, --resume with another learning rate trained on at the stored one while
    config.yaml and last.pt recorded the new one; a refused resume computed the features first."""
    out = tmp_path / "run"
    train(_cfg(tiny_scenes_root, out, epochs=1), progress=False)
    shutil.rmtree(out / "cache")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    changed = _cfg(tiny_scenes_root, out, epochs=2, optim={"lr": 0.5}, pairs_per_epoch=4)
    with pytest.raises(ResumeError, match=r"optim\.lr: 0\.0001 -> 0\.5; pairs_per_epoch: 0 -> 4"):
        train(changed, resume=True, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no cache, no config
    # what a resume may change: how long, where and on what it runs
    longer = _cfg(tiny_scenes_root, out, epochs=2, threads=2, checkpoint_every_epochs=1)
    assert [h["epoch"] for h in train(longer, resume=True, progress=False).history] == [1, 2]


def test_a_resume_after_max_steps_cut_an_epoch_short_says_so(tiny_scenes_root, tmp_path, caplog):
    out = tmp_path / "short"
    first = train(_cfg(tiny_scenes_root, out, epochs=2, max_steps=1), progress=False)
    assert first.history[-1]["cut_short"] and first.steps == 1
    before = (out / "last.pt").read_bytes()
    with caplog.at_level("INFO", logger="relformer_ros.training.trainer"):
        again = train(_cfg(tiny_scenes_root, out, epochs=2, max_steps=1), resume=True,
                      progress=False)  # fmt: skip
    assert again.steps == 1 and (out / "last.pt").read_bytes() == before  # at the limit: no step
    assert "nothing to do" in caplog.text
    train(_cfg(tiny_scenes_root, out, epochs=2), resume=True, progress=False)
    assert "epoch 1 of this run was cut short by max_steps at step 1" in caplog.text


def test_the_cli_names_a_users_mistake_in_one_line_and_cleans_a_killed_writes_temp_file(
    tiny_scenes_root, tmp_path, capsys
):
    """relformer-train printed a traceback for a wrong recipe key, a missing dataset or a
    refused resume; a temp file a killed checkpoint write left stayed for good."""
    recipe = tmp_path / "r.yaml"
    recipe.write_text(f"model: {{preset: tiny, backbone: {{freeze: true}}}}\nepochs: 1\n"
                      f"train_data: {{root: {tiny_scenes_root}}}\nthreads: 1\n")  # fmt: skip
    out = tmp_path / "cli"
    out.mkdir()
    stale = out / f".last.state.pt.{_dead_pid()}.abcd1234.tmp"
    stale.write_bytes(b"half a state")
    args = [str(recipe), "--output-dir", str(out), "--no-progress", "--log-level", "WARNING"]
    assert train_main(args) == 0 and not stale.exists()
    capsys.readouterr()
    for extra, message in [
        (["--set", "optim.lrr=1"], "--set: optim: unknown key(s) ['lrr']"),
        (
            ["--set", "train_data.root=/nonexistent", "--output-dir", str(tmp_path / "b")],
            "/nonexistent",
        ),
        ([], "holds a run"),
        (["--resume", "--set", "optim.lr=0.5"], "cannot resume"),
    ]:
        assert train_main([*args, *extra]) == 1, extra
        err = capsys.readouterr().err
        assert err.startswith("relformer-train: error: ") and message in err, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stopped_run_says_what_it_left_and_sigterm_unwinds_like_ctrl_c(
    tiny_scenes_root, tmp_path, sig
):
    """SIGTERM (a cluster's preemption, kill) killed the run with no word (exit -15); Ctrl-C
    before the first epoch ended said "the last finished epoch is in last.pt" with no last.pt.
    Now both exit 128 + the signal and say what there is to resume."""
    import signal
    import subprocess
    import sys
    import time

    recipe, out = tmp_path / "r.yaml", tmp_path / "run"
    recipe.write_text(f"model: {{preset: tiny, backbone: {{freeze: true}}}}\nepochs: 500\n"
                      f"pairs_per_epoch: 64\ntrain_data: {{root: {tiny_scenes_root}}}\n"
                      "threads: 1\n")  # fmt: skip
    # SIGINT as from a terminal, whatever this process ignores (a suite run in the background)
    child = (
        "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "sys.argv[0] = 'relformer-train'; runpy.run_module('relformer_ros.tools.train', "
        "run_name='__main__')"
    )
    cmd = [sys.executable, "-c", child, str(recipe), "--output-dir", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "config.yaml").is_file():  # the run has begun
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + getattr(signal, sig), err
    last = err.strip().splitlines()[-1]
    if (out / "last.pt").is_file():
        assert "the last finished epoch is in" in last and "--resume" in last, err
    else:
        assert "interrupted before an epoch finished: nothing to resume" in last, err
    assert ("(SIGTERM)" in last) == (sig == "SIGTERM"), last


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=30)
    return child.pid


def test_resuming_a_finished_run_does_nothing_not_even_features(tiny_scenes_root, tmp_path):
    out = tmp_path / "done"
    first = train(_cfg(tiny_scenes_root, out, epochs=1), progress=False)
    shutil.rmtree(out / "cache")  # a feature computation would write it again
    before = {p.name: p.read_bytes() for p in out.glob("*.pt")}
    again = train(_cfg(tiny_scenes_root, out, epochs=1), resume=True, progress=False)
    assert not (out / "cache").exists()
    assert {p.name: p.read_bytes() for p in out.glob("*.pt")} == before
    assert (again.steps, again.history) == (first.steps, first.history)
    # a different model in the same folder is refused, not silently reported as done
    conv = {"preset": "tiny", "variant": "conv", "backbone": {"freeze": True}}
    other = _cfg(tiny_scenes_root, out, epochs=1, model=conv)
    config = (out / "config.yaml").read_text()
    with pytest.raises(CheckpointError, match="does not match"):
        train(other, resume=True, progress=False)
    assert (out / "config.yaml").read_text() == config  # the refused resume kept the run's


def test_a_state_without_its_own_weights_is_refused_and_left_as_it_was(tiny_scenes_root, tmp_path):
    out = tmp_path / "old"
    train(_cfg(tiny_scenes_root, out, epochs=1), progress=False)
    state = torch.load(out / "last.state.pt", weights_only=True)
    del state["model"]  # what versions before the state carried its weights wrote
    torch.save(state, out / "last.state.pt")
    before = {p.name: p.read_bytes() for p in out.glob("*.pt")}
    with pytest.raises(ResumeError, match="no weights of its own"):
        train(_cfg(tiny_scenes_root, out, epochs=2), resume=True, progress=False)
    assert {p.name: p.read_bytes() for p in out.glob("*.pt")} == before


def test_resume_without_a_run_fails_clearly(tiny_scenes_root, tmp_path):
    with pytest.raises(FileNotFoundError, match="cannot resume"):
        train(_cfg(tiny_scenes_root, tmp_path / "none"), resume=True, progress=False)


def test_a_missing_validation_root_is_named_before_any_feature_or_folder(
    tiny_scenes_root, tmp_path
):
    """It was found after the whole training feature bank was computed (and left an empty run
    folder)."""
    cfg = _cfg(
        tiny_scenes_root,
        tmp_path / "run",
        val_data={"root": str(tmp_path / "nope"), "split": "all"},
        feature_cache_dir=str(tmp_path / "cache"),
    )
    with pytest.raises(FileNotFoundError, match=r"dataset root not found: .*nope"):
        train(cfg, progress=False)
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


def test_config_presets_overrides_and_errors(tmp_path):
    cfg = train_config_from_dict({"model": {"preset": "paper", "variant": "conv",
                                            "backbone": {"freeze": True}}})  # fmt: skip
    assert cfg.model.variant == "conv" and cfg.model.trans.transformer.d_model == 512
    assert cfg.optim.lr == 1e-4 and cfg.optim.eps == 1e-10 and cfg.optim.batch_size == 8
    with pytest.raises(ConfigError, match=r"max_steps must be >= 0 \(0: all epochs\), got -5"):
        train_config_from_dict({"model": {"backbone": {"freeze": True}}, "max_steps": -5})
    with pytest.raises(ConfigError, match="model: unknown key 'varient'"):
        train_config_from_dict({"model": {"varient": "conv"}})
    with pytest.raises(ConfigError, match="freeze"):
        train_config_from_dict({"model": {"backbone": {"freeze": False}}})
    f = tmp_path / "t.yaml"
    f.write_text("epochs: 3\nbogus: 1\n")
    with pytest.raises(ConfigError, match="bogus"):
        load_train_config(f)


@pytest.mark.parametrize(
    ("assignment", "said"),
    [
        ("optim.step_epochs=0", "optim.step_epochs must be >= 1, got 0"),  # modulo by 0, late
        ("val_every_epochs=0", "val_every_epochs must be >= 1, got 0"),  # the same
        ("val_pairs=0", "val_pairs must be >= 1, got 0"),  # an IndexError traceback
        ("seed=-1", "seed must be >= 0, got -1"),  # numpy's words, after the feature pass
        ("optim.lr=-1", "optim.lr must be >= 0 (0: the weights stay as they start), got -1.0"),
        ("optim.eps=-1", "optim.eps must be > 0"),
        ("optim.gamma=-2", "optim.gamma must be > 0"),  # a negative lr from the 2nd step
        ("pairs_per_epoch=-5", "pairs_per_epoch must be >= 0"),
        ("checkpoint_every_epochs=-1", "checkpoint_every_epochs must be >= 0"),
        ("optim.warmup_steps=-10", "optim.warmup_steps must be >= 0"),
        ("threads=-2", "threads must be >= 0"),
        ("num_workers=-1", "num_workers must be >= 0"),
    ],
)
def test_a_value_out_of_range_is_refused_when_the_recipe_is_read(assignment, said):
    """Each was accepted (and some failed only after the feature pass, without the key)."""
    with pytest.raises(ConfigError, match=re.escape(said)):
        load_train_config(config_path("train", "default.yaml"), [assignment])


def test_warmup_ramps_the_learning_rate_then_leaves_the_epoch_schedule_alone_and_epoch_checkpoints(
    tiny_scenes_root, tmp_path
):
    assert [warmup_factor(s, 4) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert warmup_factor(0, 0) == 1.0
    optim = {"lr": 1e-3, "step_epochs": 1, "gamma": 0.5}
    cfg = _cfg(
        tiny_scenes_root,
        tmp_path / "w",
        optim={**optim, "warmup_steps": 3},
        checkpoint_every_epochs=1,
    )
    warm = train(cfg, progress=False)
    history = json.loads((tmp_path / "w" / "history.json").read_text())
    assert [h["lr"] for h in history] == pytest.approx([5e-4, 2.5e-4])
    epochs = sorted(p.name for p in (tmp_path / "w").glob("epoch-*.pt"))
    assert epochs == ["epoch-001.pt", "epoch-002.pt"]
    fp_epoch = load_checkpoint(tmp_path / "w" / "epoch-002.pt")[2]["fingerprint"]
    assert fp_epoch == load_checkpoint(warm.last_checkpoint)[2]["fingerprint"]
    shared = str(tmp_path / "w" / "cache")
    cold_cfg = _cfg(tiny_scenes_root, tmp_path / "c", optim=optim, feature_cache_dir=shared)
    cold = train(cold_cfg, progress=False)
    assert not (tmp_path / "c" / "cache").exists(), "the shared feature cache must be used"
    fp = [load_checkpoint(r.last_checkpoint)[2]["fingerprint"] for r in (warm, cold)]
    assert fp[0] != fp[1], "the warm-up must change the first updates"


def test_dotted_overrides_replace_nested_keys_and_reject_typos(tmp_path):
    path = tmp_path / "t.yaml"
    # values unlike the cpu preset's (rot: pool 4, pair_kernel 3), so ignoring them would show
    path.write_text("model: {preset: cpu, backbone: {freeze: true}, rot: {pool: 2}}\nepochs: 3\n")
    cfg = load_train_config(
        path, ["model.variant=conv", "model.rot.pair_kernel=5", "optim.lr=2e-3", "epochs=5"]
    )
    assert (cfg.model.variant, cfg.model.rot.pair_kernel, cfg.model.rot.pool) == ("conv", 5, 2)
    assert cfg.optim.lr == 2e-3 and cfg.epochs == 5
    with pytest.raises(ConfigError, match="variantt"):
        load_train_config(path, ["model.variantt=conv"])
    with pytest.raises(ConfigError, match="epochs is not a section"):
        load_train_config(path, ["epochs.x=1"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_train_config(path, ["model.variant"])


def test_init_checkpoint_starts_from_its_weights_and_must_match_the_model(
    tiny_scenes_root, tmp_path
):
    base = train(_cfg(tiny_scenes_root, tmp_path / "base", epochs=1), progress=False)
    start = load_checkpoint(base.last_checkpoint)[0]
    # learning rate 0 (no warm-up, no weight decay step): the weights stay the initial ones
    frozen = _cfg(
        tiny_scenes_root,
        tmp_path / "ft",
        epochs=1,
        init_checkpoint=str(base.last_checkpoint),
        optim={"lr": 0.0},
    )
    tuned = load_checkpoint(train(frozen, progress=False).last_checkpoint)[0]
    for (name, a), b in zip(start.state_dict().items(), tuned.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    other = _cfg(
        tiny_scenes_root,
        tmp_path / "bad",
        init_checkpoint=str(base.last_checkpoint),
        model={"preset": "tiny", "variant": "conv", "backbone": {"freeze": True}},
    )
    with pytest.raises(CheckpointError, match="config"):
        train(other, progress=False)


def test_turned_views_train_and_need_copies(tiny_scenes_root, tmp_path):
    turn = {"max_yaw_deg": 8.0, "max_pitch_deg": 1.0, "max_roll_deg": 1.0}
    with pytest.raises(ConfigError, match="feature_copies >= 2"):
        _cfg(tiny_scenes_root, tmp_path / "x", feature_copies=1, view_rotation=turn)
    plain = train(_cfg(tiny_scenes_root, tmp_path / "plain", epochs=1), progress=False)
    turned = train(
        _cfg(tiny_scenes_root, tmp_path / "turned", epochs=1, view_rotation=turn), progress=False
    )
    # other views and labels: other weights; the run is recorded in its config
    fp = [load_checkpoint(r.last_checkpoint)[2]["fingerprint"] for r in (plain, turned)]
    assert fp[0] != fp[1]
    assert load_train_config(tmp_path / "turned" / "config.yaml").view_rotation.max_yaw_deg == 8.0


def test_the_paper_random_crop_reaches_training(tiny_scenes_root, tmp_path):
    """crop_shift: null (the paper's random crop) gives the train bank its own cache and other
    weights than the default centred crop."""
    centred = train(_cfg(tiny_scenes_root, tmp_path / "centred", epochs=1), progress=False)
    random_crop = train(
        _cfg(tiny_scenes_root, tmp_path / "random", epochs=1, crop_shift=None), progress=False
    )
    banks = [sorted(p.name for p in (tmp_path / d / "cache").glob("features-*.pt")) for d in
             ("centred", "random")]  # fmt: skip
    # the validation bank (one copy, always centred) is shared; the train banks differ
    assert len(banks[0]) == len(banks[1]) == 2 and len(set(banks[0]) & set(banks[1])) == 1
    fp = [load_checkpoint(r.last_checkpoint)[2]["fingerprint"] for r in (centred, random_crop)]
    assert fp[0] != fp[1]
    assert load_train_config(tmp_path / "random" / "config.yaml").crop_shift is None


def test_extra_training_datasets_are_mined_apart_and_trained_on_together(
    tiny_scenes_root, tmp_path
):
    scenes = sorted(p.name for p in tiny_scenes_root.iterdir() if p.is_dir())
    mining = {"num_neighbors": 5, "max_distance": None, "max_angle_deg": None}

    def part(scene, **m):
        return {"root": str(tiny_scenes_root), "split": "train", "scenes": [scene],
                "mining": {**mining, **m}}  # fmt: skip

    whole = train(_cfg(tiny_scenes_root, tmp_path / "whole", feature_copies=1), progress=False)
    # the same frames in two datasets, in the same order: the same pools, pairs and weights
    split = _cfg(
        tiny_scenes_root,
        tmp_path / "split",
        feature_copies=1,
        train_data=part(scenes[0]),
        extra_train_data=[part(scenes[1])],
    )
    assert split.extra_train_data[0].scenes == (scenes[1],)
    both = train(split, progress=False)
    assert both.steps == whole.steps
    # the backbone ran on other batches of images (float rounding), so equal up to rounding
    a, b = (json.loads((tmp_path / n / "history.json").read_text()) for n in ("whole", "split"))
    for key in ("train_loss_t", "train_loss_rot", "val_median_position_m", "val_score"):
        assert [h[key] for h in a] == pytest.approx([h[key] for h in b], rel=1e-4), key
    # each dataset keeps its own mining bounds, and a dataset without pairs is named
    empty = _cfg(
        tiny_scenes_root,
        tmp_path / "empty",
        train_data=part(scenes[0]),
        extra_train_data=[part(scenes[1], max_distance=1e-6)],
    )
    with pytest.raises(ValueError, match=r"extra_train_data\[0\]\.mining"):
        train(empty, progress=False)


def test_bf16_trains_in_fp32_on_a_cpu_without_native_bf16(
    tiny_scenes_root, tmp_path, monkeypatch, caplog
):
    """Emulated bf16 autocast is many times slower than fp32 (docs/results.md), so a bf16
    config trains in fp32 there, with a warning; where the CPU has bf16, autocast runs."""
    from relformer_ros.training import trainer

    def fingerprint(name, precision):
        cfg = _cfg(tiny_scenes_root, tmp_path / name, epochs=1, precision=precision)
        return load_checkpoint(train(cfg, progress=False).last_checkpoint)[2]["fingerprint"]

    monkeypatch.setattr(trainer, "cpu_bf16_flags", lambda: ())
    fp32 = fingerprint("fp32", "fp32")
    with caplog.at_level("WARNING", logger="relformer_ros.training.trainer"):
        assert fingerprint("fallback", "bf16") == fp32
    assert "no native bf16" in caplog.text
    monkeypatch.setattr(trainer, "cpu_bf16_flags", lambda: ("amx_bf16",))
    assert fingerprint("native", "bf16") != fp32
