"""Evaluate models and the nearest-anchor baseline on the same retrieved query/reference pairs.

Per scene, every query (the ``query_split`` frames) is paired with its top-1 reference from the
``database_split`` frames of the same scene, retrieved by cosine similarity of the pretrained
backbone's global descriptor — the same pairs for every method, so the comparison is fair. A
pair file can replace retrieval. The query pose is recovered from the reference's known pose and
the predicted relative pose; the nearest-anchor baseline takes the reference's pose as it is.
"""

from __future__ import annotations

import dataclasses
import logging
import pathlib
import re
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch

from relformer_ros.atomic import atomic_write_text, output_problem
from relformer_ros.config import ConfigError, to_dict
from relformer_ros.data.datasets import DatasetConfig, load_frames, load_pair_file_frames, subsample
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.pairs import PairMiningConfig, mine_pairs
from relformer_ros.evaluation.metrics import ErrorSummary, summarize
from relformer_ros.evaluation.plots import plot_error_cdfs, plot_trajectories
from relformer_ros.evaluation.report import median_table, results_to_json, threshold_table
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.geometry.poses import apply_relative_pose
from relformer_ros.model.calibration import TranslationShrink, read_calibration
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import Relformer, build_model
from relformer_ros.training.feature_bank import FeatureBank, compute_bank, predict_on_bank

logger = logging.getLogger(__name__)

NEAREST = "nearest anchor"


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """An evaluation run.

    data: the scenes (``split`` is ignored: queries and database come from the splits below).
    models: display name -> checkpoint path (each is evaluated on the same pairs).
    max_queries_per_scene: evenly spaced subset of the queries (0: all).
    protocol: label written into the report (``seen`` / ``unseen``).
    references: ``retrieval`` (top-1 by descriptor, what a robot can do) or ``overlap`` (top-1
        by descriptor among database frames within ``overlap_distance_m`` and
        ``overlap_angle_deg`` of the query's true pose, like a published pair list: it measures
        the regressor on pairs that overlap, and uses ground truth to build them).
    pair_orders: how each model is run: ``forward`` (query, reference) as trained;
        ``symmetric`` both orders averaged (``model.symmetric``, the localizer's default);
        ``both``: one row each, the symmetric one named ``<name>, symmetric``.
    trajectory_methods: the report rows drawn in the top-down trajectory plots (each must be a
        row of the report). Empty: every model row up to ``MAX_TRAJECTORY_METHODS`` (beyond
        that the symmetric rows, then the first of those); a plot with more is unreadable.
    """

    data: DatasetConfig
    models: Mapping[str, str]
    output_dir: str = "runs/eval"
    query_split: str = "test"
    database_split: str = "train"
    max_queries_per_scene: int = 0
    protocol: str = "unseen"
    device: str = "cpu"
    threads: int = 0
    references: Literal["retrieval", "overlap"] = "retrieval"
    overlap_distance_m: float = 1.0
    overlap_angle_deg: float = 30.0
    pair_orders: Literal["forward", "symmetric", "both"] = "both"
    trajectory_methods: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.protocol not in ("seen", "unseen"):
            raise ConfigError(f"protocol must be seen or unseen, got {self.protocol!r}")
        if not re.fullmatch(r"cpu|cuda(:\d+)?", self.device):
            raise ConfigError(f"device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError("device cuda: this torch has no CUDA device (a CPU build?)")
        if self.max_queries_per_scene < 0:
            raise ConfigError(
                f"max_queries_per_scene must be >= 0 (0: all), got {self.max_queries_per_scene}"
            )


@dataclasses.dataclass(frozen=True)
class ScenePairs:
    """The evaluation pairs of one scene: queries and their retrieved references."""

    scene: str
    queries: list[PosedFrame]
    references: list[PosedFrame]


@dataclasses.dataclass
class EvalReport:
    """Per method and scene: summaries, raw errors and estimated positions; output paths."""

    results: dict[str, dict[str, ErrorSummary]]
    errors: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
    positions: dict[str, dict[str, np.ndarray]]
    files: dict[str, pathlib.Path] = dataclasses.field(default_factory=dict)

    def markdown(self) -> str:
        return median_table(self.results) + "\n\n" + threshold_table(self.results)


def _retrieval_model() -> Relformer:
    # Only the pretrained backbone's global descriptor is used; the branches are irrelevant.
    cfg = preset("cpu")
    return build_model(cfg).eval()


class NoReferencesError(ValueError):
    """No query of a scene has a reference (its scene is skipped, the others evaluated)."""


def retrieve_pairs(
    queries: Sequence[PosedFrame],
    database: Sequence[PosedFrame],
    device: str = "cpu",
    bounds: tuple[float, float] | None = None,
) -> tuple[list[PosedFrame], list[PosedFrame]]:
    """(queries, references): the top-1 database frame per query by backbone descriptor.

    bounds: (metres, degrees) to consider only database frames that overlap the query's true
        pose; queries with no such frame are dropped. None: pure retrieval, no pose used.
    """
    if not database:
        raise NoReferencesError("its database split has no frames")
    model = _retrieval_model().to(device)
    q_desc = compute_bank(model, queries, device=device, desc="query descriptors").descriptors()
    d_desc = compute_bank(model, database, device=device, desc="database descriptors").descriptors()
    if bounds is None:
        cfg = PairMiningConfig(num_neighbors=1, max_distance=None, max_angle_deg=None)
    else:
        cfg = PairMiningConfig(num_neighbors=len(database), max_distance=bounds[0],
                               max_angle_deg=bounds[1])  # fmt: skip
    pool = mine_pairs(queries, q_desc, database, d_desc, cfg=cfg)
    kept = [i for i, n in enumerate(pool.neighbours) if len(n)]
    if not kept:
        raise NoReferencesError(
            f"no query has a database frame within {bounds[0]:g} m and {bounds[1]:g}° of its "
            "pose (overlap_distance_m, overlap_angle_deg)"
            if bounds is not None
            else "no query found a reference in its scene's database"
        )
    return [queries[i] for i in kept], [database[int(pool.neighbours[i][0])] for i in kept]


def build_pairs(cfg: EvalConfig) -> list[ScenePairs]:
    """Evaluation pairs per scene (from the pair file, or by retrieval)."""
    if cfg.data.pair_file:
        by_scene: dict[str, ScenePairs] = {}
        for q, r in load_pair_file_frames(cfg.data):
            sp = by_scene.setdefault(q.scene, ScenePairs(q.scene, [], []))
            sp.queries.append(q)
            sp.references.append(r)
        return list(by_scene.values())
    queries = load_frames(dataclasses.replace(cfg.data, split=cfg.query_split))
    database = load_frames(
        dataclasses.replace(cfg.data, split=cfg.database_split, max_frames_per_scene=0)
    )
    out = []
    for scene in dict.fromkeys(f.scene for f in queries):
        q = subsample([f for f in queries if f.scene == scene], cfg.max_queries_per_scene)
        d = [f for f in database if f.scene == scene]
        bounds = None
        if cfg.references == "overlap":
            bounds = (cfg.overlap_distance_m, cfg.overlap_angle_deg)
        try:
            q, r = retrieve_pairs(q, d, cfg.device, bounds)
        except NoReferencesError as e:  # a damaged frame is an error (DataFormatError), not this
            logger.warning("scene %s skipped: %s", scene, e)
            continue
        out.append(ScenePairs(scene, q, r))
    return out


UNITS = "median position [m] / orientation [deg]"
"""What the cells of the median table are (``position/orientation``)."""
SYMMETRIC_SUFFIX = ", symmetric"
MAX_TRAJECTORY_METHODS = 4


def report_rows(cfg: EvalConfig) -> list[str]:
    """The report's method rows, in order: the nearest anchor, then each model's."""
    suffixes = {"forward": [""], "symmetric": [""], "both": ["", SYMMETRIC_SUFFIX]}
    return [NEAREST] + [m + s for m in cfg.models for s in suffixes[cfg.pair_orders]]


def trajectory_methods(cfg: EvalConfig, rows: Sequence[str]) -> list[str]:
    """The model rows drawn in the trajectory plots (see ``EvalConfig.trajectory_methods``)."""
    if cfg.trajectory_methods:
        unknown = [m for m in cfg.trajectory_methods if m not in rows]
        if unknown:
            raise ValueError(
                f"trajectory_methods {unknown} are not report rows; rows: {list(rows)}"
            )
        return list(cfg.trajectory_methods)
    models = [m for m in rows if m != NEAREST]
    if len(models) <= MAX_TRAJECTORY_METHODS:
        return models
    symmetric = [m for m in models if m.endswith(SYMMETRIC_SUFFIX)] or models
    chosen = symmetric[:MAX_TRAJECTORY_METHODS]
    logger.info("trajectory plots draw %s (set trajectory_methods to choose)", chosen)
    return chosen


def scene_bank(
    model: Relformer, pairs: ScenePairs, device: str = "cpu"
) -> tuple[FeatureBank, np.ndarray, np.ndarray]:
    """The backbone features (float32) of a scene's pair frames, each frame once, and the bank
    rows of its queries and references."""
    frames = list(dict.fromkeys([*pairs.queries, *pairs.references]))
    index = {id(f): i for i, f in enumerate(frames)}
    bank = compute_bank(model, frames, dtype=torch.float32, device=device, desc=pairs.scene)
    qi = np.array([index[id(f)] for f in pairs.queries])
    ri = np.array([index[id(f)] for f in pairs.references])
    return bank, qi, ri


def predict_query_poses(
    model: Relformer,
    pairs: ScenePairs,
    device: str = "cpu",
    symmetric: bool | None = False,
    shrink: TranslationShrink | None = None,
) -> np.ndarray | dict[bool, np.ndarray]:
    """(N, 4, 4) query poses recovered from the model's relative poses.

    symmetric: average both pair orders (``model.symmetric``); None: both ways, returned as
    {False: forward poses, True: symmetric poses} (the backbone features computed once).
    shrink: the translation shrink of the symmetric predictions (the model's calibration's, as
    the localizer applies it); the forward ones never shrink.
    """
    bank, qi, ri = scene_bank(model, pairs, device)
    world_from_ref = np.stack([f.world_from_cam for f in pairs.references])
    out = {}
    for sym in (False, True) if symmetric is None else (symmetric,):
        t, R = predict_on_bank(
            model, bank, qi, ri, device, symmetric=sym, shrink=shrink if sym else None
        )
        frame = model.cfg.translation_frame
        out[sym] = np.asarray(apply_relative_pose(world_from_ref, R, t, frame=frame))
    return out if symmetric is None else out[symmetric]


def evaluate(cfg: EvalConfig, allow_empty: bool = False) -> EvalReport:
    """Run every method on every scene's pairs; write results.{md,json} and plots.

    ValueError when no scene has a query with a reference (nothing to evaluate), unless
    ``allow_empty`` (a protocol's fold reports such a scene as having no results)."""
    if problem := output_problem(cfg.output_dir, folder=True):  # before the work, not after
        raise ValueError(f"output_dir: {problem}")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    if cfg.trajectory_methods:  # fail before the long run, not after it
        trajectory_methods(cfg, report_rows(cfg))
    methods: dict[str, Relformer | None] = {NEAREST: None}
    shrinks: dict[str, TranslationShrink | None] = {}
    for name, path in cfg.models.items():  # a bad checkpoint fails before the retrieval
        model, _, meta = load_checkpoint(path, map_location=cfg.device)
        methods[name] = model
        cal = read_calibration(meta["extra"])
        shrinks[name] = cal.translation_shrink if cal is not None else None
        if shrinks[name] is not None and cfg.pair_orders != "forward":
            logger.info("%s: symmetric rows with its calibrated %s", name, shrinks[name])
    scene_pairs = build_pairs(cfg)
    if not scene_pairs and not allow_empty:
        raise ValueError(
            f"no query of {cfg.data.root} ({cfg.query_split} split) has a reference in the "
            f"{cfg.database_split} split (references: {cfg.references}): nothing to evaluate"
        )
    report = EvalReport({}, {}, {})
    orders = {"forward": False, "symmetric": True, "both": None}[cfg.pair_orders]
    for sp in scene_pairs:
        gt = np.stack([f.world_from_cam for f in sp.queries])
        estimates: dict[str, np.ndarray] = {}
        for name, model in methods.items():
            if model is None:
                estimates[name] = np.stack([f.world_from_cam for f in sp.references])
                continue
            est = predict_query_poses(model, sp, cfg.device, orders, shrinks[name])
            if orders is None:
                estimates[name], estimates[name + SYMMETRIC_SUFFIX] = est[False], est[True]
            else:
                estimates[name] = est
        for name, est in estimates.items():
            pos, rot = pose_errors(est, gt)
            report.results.setdefault(name, {})[sp.scene] = summarize(pos, rot)
            report.errors.setdefault(name, {})[sp.scene] = (pos, rot)
            report.positions.setdefault(name, {})[sp.scene] = est[:, :3, 3]
        logger.info(
            "scene %s: %s",
            sp.scene,
            {m: round(report.results[m][sp.scene].median_rotation_deg, 2) for m in estimates},
        )
    _write(cfg, report, scene_pairs)
    return report


def _write(cfg: EvalConfig, report: EvalReport, scene_pairs: Sequence[ScenePairs]) -> None:
    out = pathlib.Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"protocol": cfg.protocol, "config": to_dict(cfg)}
    title = f"## {cfg.protocol} scenes: {UNITS}"
    md = f"{title}\n\n{report.markdown()}\n"
    atomic_write_text(out / "results.md", md)
    atomic_write_text(out / "results.json", results_to_json(report.results, extra=meta))
    pooled = {
        m: tuple(np.concatenate([e[i] for e in per.values()]) for i in (0, 1))
        for m, per in report.errors.items()
    }
    report.files["results.md"] = out / "results.md"
    report.files["results.json"] = out / "results.json"
    report.files["cdf"] = plot_error_cdfs(
        pooled, out / "error_cdf.png", f"{cfg.protocol} scenes", paired_suffix=SYMMETRIC_SUFFIX
    )
    drawn = trajectory_methods(cfg, list(report.positions))
    for stale in out.glob("trajectory_*.png"):  # an earlier run's scenes: not beside this one's
        stale.unlink()
    for sp in scene_pairs:
        gt = np.stack([f.position for f in sp.queries])
        refs = np.stack([f.position for f in sp.references])
        est = {m: report.positions[m][sp.scene] for m in drawn}
        report.files[f"trajectory/{sp.scene}"] = plot_trajectories(
            gt, est, out / f"trajectory_{sp.scene}.png", anchors=refs, title=sp.scene
        )
