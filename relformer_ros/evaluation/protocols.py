"""Evaluation protocols: seen (held-out test sequences) and unseen (leave-one-scene-out).

``leave_one_scene_out`` trains one model per held-out scene on all the other training scenes
and evaluates it on the held-out scene only; the folds' results are merged into one paper-style
table. Layout of its ``output_dir``::

    fold-<scene>/train/   the fold's training run (``train``'s outputs, config.yaml included)
    fold-<scene>/eval/    ``evaluate``'s outputs on <scene>, plus errors.npz (per-query errors)
    results.md, results.json, error_cdf.png   the merged protocol report

The job is long and resumable: a fold whose evaluation is on disk is not redone, a fold whose
training finished is only evaluated, and an interrupted training run resumes from its last
checkpoint. Delete a fold's folder (or pass ``resume=False``) to redo it.

``seen`` evaluates a trained model on the test sequences of its own training scenes.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from relformer_ros.atomic import atomic_write, atomic_write_text
from relformer_ros.config import load_yaml, to_dict
from relformer_ros.data.datasets import scene_dirs
from relformer_ros.evaluation.evaluate import NEAREST, SYMMETRIC_SUFFIX, EvalConfig, evaluate
from relformer_ros.evaluation.metrics import ErrorSummary
from relformer_ros.evaluation.plots import plot_error_cdfs
from relformer_ros.evaluation.report import (
    median_table,
    results_from_json,
    results_to_json,
    threshold_table,
)
from relformer_ros.training.config import TrainConfig
from relformer_ros.training.train_state import ResumeError, recipe_changes
from relformer_ros.training.trainer import train

logger = logging.getLogger(__name__)

DEFAULT_MODEL_NAME = "relformer"
ERRORS_FILE = "errors.npz"

# Settings that may change between runs of a fold without changing what it computes (the
# protocol folder may move, and more epochs or steps is what resuming is for).

Errors = dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
"""method -> scene -> (position errors (N,), rotation errors (N,))."""


@dataclasses.dataclass(frozen=True)
class Fold:
    """One leave-one-scene-out fold: trained without ``scene``, evaluated on it alone.

    reused: its evaluation was already on disk, so nothing was trained or evaluated this run.
    """

    scene: str
    train_dir: pathlib.Path
    eval_dir: pathlib.Path
    checkpoint: pathlib.Path
    reused: bool


@dataclasses.dataclass
class ProtocolReport:
    """Per method and scene: summaries and raw errors; the folds (unseen only); output paths."""

    protocol: str
    scenes: list[str]
    results: dict[str, dict[str, ErrorSummary]]
    errors: Errors
    folds: list[Fold] = dataclasses.field(default_factory=list)
    files: dict[str, pathlib.Path] = dataclasses.field(default_factory=dict)

    def markdown(self) -> str:
        if not self.results:
            return "(no results: no query of any scene had a reference)"
        return median_table(self.results, self.scenes) + "\n\n" + threshold_table(self.results)


def training_scenes(train_cfg: TrainConfig) -> list[str]:
    """Names of the scenes ``train_cfg.train_data`` selects (sorted)."""
    return [d.name for d in scene_dirs(train_cfg.train_data)]


def loso_scenes(train_cfg: TrainConfig, scenes: Sequence[str] | None = None) -> list[str]:
    """The held-out scene of each fold: ``scenes`` (default: every training scene), checked."""
    found = training_scenes(train_cfg)
    if len(found) < 2:
        raise ValueError(
            f"leave-one-scene-out needs at least two training scenes; "
            f"{train_cfg.train_data.root!r} selects {found}"
        )
    if scenes is None:
        return found
    chosen = list(dict.fromkeys(scenes))
    if not chosen:
        raise ValueError("no scenes to hold out")
    unknown = [s for s in chosen if s not in found]
    if unknown:
        raise ValueError(
            f"held-out scene(s) {unknown} are not training scenes under "
            f"{train_cfg.train_data.root!r}; valid scenes: {found}"
        )
    return chosen


def model_name(eval_cfg: EvalConfig) -> str:
    """The name the fold models are reported under: the one key of ``eval_cfg.models``, if any."""
    names = list(eval_cfg.models)
    if len(names) > 1:
        raise ValueError(
            f"leave-one-scene-out trains one model per fold; eval_cfg.models names {names}"
        )
    name = names[0] if names else DEFAULT_MODEL_NAME
    if name == NEAREST:
        raise ValueError(f"model name {name!r} is taken by the baseline")
    return name


def _same_root(a: str, b: str) -> bool:
    return pathlib.Path(a).resolve() == pathlib.Path(b).resolve()


def fold_train_config(
    train_cfg: TrainConfig, scene: str, train_dir: str | pathlib.Path
) -> TrainConfig:
    """``train_cfg`` without ``scene`` in its training data (and its validation data, when that
    reads the same root), writing into ``train_dir``."""
    td = train_cfg.train_data
    changes: dict[str, Any] = {
        "train_data": dataclasses.replace(td, exclude_scenes=(*td.exclude_scenes, scene)),
        "output_dir": str(train_dir),
    }
    vd = train_cfg.val_data
    if vd is not None and vd.format == td.format and _same_root(vd.root, td.root):
        changes["val_data"] = dataclasses.replace(vd, exclude_scenes=(*vd.exclude_scenes, scene))
    return dataclasses.replace(train_cfg, **changes)


def fold_eval_config(
    eval_cfg: EvalConfig,
    train_cfg: TrainConfig,
    scene: str,
    checkpoint: str | pathlib.Path,
    eval_dir: str | pathlib.Path,
) -> EvalConfig:
    """Evaluate ``checkpoint`` on ``scene`` alone (``eval_cfg.data.root`` empty: training root)."""
    td = train_cfg.train_data
    data = eval_cfg.data
    if not data.root:
        data = dataclasses.replace(data, root=td.root, format=td.format)
    data = dataclasses.replace(data, scenes=(scene,), exclude_scenes=())
    return dataclasses.replace(
        eval_cfg,
        data=data,
        models={model_name(eval_cfg): str(checkpoint)},
        output_dir=str(eval_dir),
        protocol="unseen",
    )


def _config_drift(saved: pathlib.Path, cfg: TrainConfig) -> list[str]:
    """The settings (``key: saved -> new``) in which the run saved at ``saved`` differs from
    ``cfg``, those a resume may change left out (``train_state.recipe_changes``)."""
    if not saved.is_file():
        return []
    return recipe_changes(load_yaml(saved), to_dict(cfg))  # a key twice: refused


def _refuse_drift(train_dir: pathlib.Path, cfg: TrainConfig) -> None:
    """ResumeError when the fold in ``train_dir`` was trained with other settings than ``cfg``
    (its results would be reported under this recipe)."""
    if drift := _config_drift(train_dir / "config.yaml", cfg):
        raise ResumeError(
            f"{train_dir} was trained with other settings ({', '.join(drift)}): delete it, "
            "choose another --output-dir, or --no-resume to redo every fold"
        )


def _training_finished(train_dir: pathlib.Path, cfg: TrainConfig) -> bool:
    history_file = train_dir / "history.json"
    if not ((train_dir / "last.pt").is_file() and history_file.is_file()):
        return False
    history = json.loads(history_file.read_text())
    if not history:
        return False
    last = history[-1]
    return last["epoch"] >= cfg.epochs or bool(cfg.max_steps and last["step"] >= cfg.max_steps)


def _train_fold(cfg: TrainConfig, resume: bool, progress: bool) -> pathlib.Path:
    """Train (or finish training) a fold; the checkpoint to evaluate (best, else last)."""
    out = pathlib.Path(cfg.output_dir)
    if resume:
        _refuse_drift(out, cfg)
    if resume and _training_finished(out, cfg):
        logger.info("training in %s already finished", out)
    else:
        again = resume and (out / "last.pt").is_file() and (out / "last.state.pt").is_file()
        if again:
            logger.info("resuming the interrupted training in %s", out)
        train(cfg, resume=again, progress=progress, overwrite=True)  # the fold's own folder
    best = out / "best.pt"
    return best if best.is_file() else out / "last.pt"


def _save_errors(path: pathlib.Path, errors: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
    arrays: dict[str, np.ndarray] = {"methods": np.array(list(errors), dtype=str)}
    for i, (pos, rot) in enumerate(errors.values()):
        arrays[f"pos_{i}"] = np.asarray(pos, dtype=np.float64)
        arrays[f"rot_{i}"] = np.asarray(rot, dtype=np.float64)
    atomic_write(path, lambda f: np.savez(f, **arrays))


def _load_errors(path: pathlib.Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    with np.load(path, allow_pickle=False) as data:
        methods = [str(m) for m in data["methods"]]
        return {m: (data[f"pos_{i}"], data[f"rot_{i}"]) for i, m in enumerate(methods)}


def _run_fold(
    train_cfg: TrainConfig,
    eval_cfg: EvalConfig,
    scene: str,
    fold_dir: pathlib.Path,
    resume: bool,
    progress: bool,
) -> tuple[Fold, dict[str, ErrorSummary], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """One fold: (fold, method -> summary on ``scene``, method -> errors on ``scene``)."""
    tcfg = fold_train_config(train_cfg, scene, fold_dir / "train")
    eval_dir = fold_dir / "eval"
    results_file, errors_file = eval_dir / "results.json", eval_dir / ERRORS_FILE
    train_dir = pathlib.Path(tcfg.output_dir)
    if resume and results_file.is_file() and errors_file.is_file():
        _refuse_drift(train_dir, tcfg)
        logger.info("fold %s: results found in %s, skipped", scene, eval_dir)
        results, meta = results_from_json(results_file.read_text())
        errors = _load_errors(errors_file)
        (old_name, path), *_ = meta["config"]["models"].items()
        checkpoint = train_dir / pathlib.Path(path).name  # still right if the folder moved
        if (name := model_name(eval_cfg)) != old_name:  # same fold model, new display name
            new = {old_name: name, old_name + SYMMETRIC_SUFFIX: name + SYMMETRIC_SUFFIX}
            results = {new.get(m, m): r for m, r in results.items()}
            errors = {new.get(m, m): e for m, e in errors.items()}
        reused = True
    else:
        checkpoint = _train_fold(tcfg, resume, progress)
        fold_cfg = fold_eval_config(eval_cfg, train_cfg, scene, checkpoint, eval_dir)
        report = evaluate(fold_cfg, allow_empty=True)
        results = report.results
        errors = {m: per[scene] for m, per in report.errors.items() if scene in per}
        _save_errors(errors_file, errors)
        reused = False
    summaries = {m: per[scene] for m, per in results.items() if scene in per}
    if not summaries:
        logger.warning("fold %s: no query had a reference; the scene has no results", scene)
    return Fold(scene, train_dir, eval_dir, checkpoint, reused), summaries, errors


def leave_one_scene_out(
    train_cfg: TrainConfig,
    eval_cfg: EvalConfig,
    scenes: Sequence[str] | None = None,
    output_dir: str | pathlib.Path = "runs/loso",
    resume: bool = True,
    progress: bool = True,
) -> ProtocolReport:
    """The unseen protocol: per held-out scene, train on the others and evaluate on it.

    Args:
        train_cfg: the training job of every fold (its ``output_dir`` is replaced per fold).
        eval_cfg: evaluation settings of every fold; ``models`` names the model (at most one
            key, its path is ignored), ``data.root`` empty means the training root, and
            ``output_dir`` is replaced per fold.
        scenes: the scenes to hold out (default: all training scenes); each must be one.
        resume: reuse finished folds and resume interrupted training; False redoes every fold.
    Returns:
        the merged report; also written to ``output_dir`` (see the module docstring).
    """
    held_out = loso_scenes(train_cfg, scenes)
    name = model_name(eval_cfg)
    out = pathlib.Path(output_dir)
    report = ProtocolReport("unseen", held_out, {}, {})
    for scene in tqdm(held_out, desc="leave-one-scene-out folds", disable=not progress):
        fold, summaries, errors = _run_fold(
            train_cfg, eval_cfg, scene, out / f"fold-{scene}", resume, progress
        )
        report.folds.append(fold)
        for method, summary in summaries.items():
            report.results.setdefault(method, {})[scene] = summary
        for method, err in errors.items():
            report.errors.setdefault(method, {})[scene] = err
    _write_merged(report, out, train_cfg, eval_cfg, name)
    return report


def _write_merged(
    report: ProtocolReport,
    out: pathlib.Path,
    train_cfg: TrainConfig,
    eval_cfg: EvalConfig,
    name: str,
) -> None:
    out.mkdir(parents=True, exist_ok=True)

    def rel(p: pathlib.Path) -> str:
        return str(p.relative_to(out)) if p.is_relative_to(out) else str(p)

    folds = {
        f.scene: {
            "excluded_from_training": f.scene,
            "train_dir": rel(f.train_dir),
            "eval_dir": rel(f.eval_dir),
            "checkpoint": rel(f.checkpoint),
        }
        for f in report.folds
    }
    meta = {
        "protocol": report.protocol,
        "split": "leave-one-scene-out",
        "model": name,
        "scenes": report.scenes,
        "folds": folds,
        "train_config": to_dict(train_cfg),
        "eval_config": to_dict(eval_cfg),
    }
    lines = [
        "## unseen scenes (leave-one-scene-out): median position [m] / orientation [deg]",
        "",
        report.markdown(),
        "",
        f"Each fold trains `{name}` on every training scene but the held-out one:",
        "",
        *(f"- {s}: `{f['checkpoint']}`" for s, f in folds.items()),
        "",
    ]
    atomic_write_text(out / "results.md", "\n".join(lines))
    atomic_write_text(out / "results.json", results_to_json(report.results, extra=meta))
    report.files["results.md"] = out / "results.md"
    report.files["results.json"] = out / "results.json"
    pooled = {
        m: tuple(np.concatenate([e[i] for e in per.values()]) for i in (0, 1))
        for m, per in report.errors.items()
        if per
    }
    if pooled:
        report.files["cdf"] = plot_error_cdfs(
            pooled,
            out / "error_cdf.png",
            title="unseen scenes (leave-one-scene-out)",
            paired_suffix=SYMMETRIC_SUFFIX,
        )


def seen_config(
    train_cfg: TrainConfig,
    eval_cfg: EvalConfig,
    output_dir: str | pathlib.Path = "runs/seen",
) -> EvalConfig:
    """The seen protocol's evaluation of ``eval_cfg.models`` on ``train_cfg``'s scenes.

    Queries are the test split and the database the train split of the scenes that
    ``train_cfg.train_data`` selects. ``eval_cfg.models`` empty: the run's own best checkpoint
    (``train_cfg.output_dir/best.pt``) as ``relformer``.
    """
    td = train_cfg.train_data
    if td.split != "train":
        raise ValueError(
            f"the seen protocol tests on sequences held out of training, but "
            f"train_data.split is {td.split!r}"
        )
    models = dict(eval_cfg.models)
    if not models:
        models = {DEFAULT_MODEL_NAME: str(pathlib.Path(train_cfg.output_dir) / "best.pt")}
    missing = {n: p for n, p in models.items() if not pathlib.Path(p).is_file()}
    if missing:
        raise FileNotFoundError(f"checkpoint(s) not found: {missing}")
    data = dataclasses.replace(
        eval_cfg.data,
        format=td.format,
        root=td.root,
        scenes=td.scenes,
        exclude_scenes=td.exclude_scenes,
    )
    return dataclasses.replace(
        eval_cfg,
        data=data,
        models=models,
        output_dir=str(output_dir),
        query_split="test",
        database_split="train",
        protocol="seen",
    )


def seen(
    train_cfg: TrainConfig,
    eval_cfg: EvalConfig,
    output_dir: str | pathlib.Path = "runs/seen",
) -> ProtocolReport:
    """The seen protocol (see ``seen_config``); writes ``evaluate``'s outputs to ``output_dir``."""
    ev = evaluate(seen_config(train_cfg, eval_cfg, output_dir))
    scenes: dict[str, None] = {}
    for per in ev.results.values():
        scenes.update(dict.fromkeys(per))
    return ProtocolReport("seen", list(scenes), ev.results, ev.errors, files=dict(ev.files))
