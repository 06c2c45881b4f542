"""Scoring the demo's passes against ground truth, beside the nearest-anchor baseline."""

from __future__ import annotations

import logging
import pathlib
from collections import Counter

import numpy as np

from relformer_ros.bags import layout
from relformer_ros.bags.evaluation import EvalReport, evaluate_bag, only_segments
from relformer_ros.bags.trajectory import Trajectory, read_trajectory
from relformer_ros.bags.trajectory_metrics import evaluate_trajectories
from relformer_ros.ros.demo.config import (
    METHOD_ROWS,
    POSE_TOPIC,
    DemoConfig,
    RunFiles,
    Scene,
    Scored,
)
from relformer_ros.ros.demo.passes import QueryPass

logger = logging.getLogger(__name__)


def method_counts(infos: dict[int, str], stamps_ns: np.ndarray) -> dict[str, int]:
    """Query frames per ``METHOD_ROWS`` entry, from the node's reports keyed by image stamp."""
    counts = Counter(
        "not processed" if int(s) not in infos else (infos[int(s)] or "not localized")
        for s in stamps_ns
    )
    return {m: counts.get(m, 0) for m in METHOD_ROWS}


def score_pass(
    p: QueryPass, out_dir: pathlib.Path, query_bag: pathlib.Path, query_stamps: np.ndarray
) -> tuple[EvalReport, Scored]:
    evaluation = evaluate_bag(
        p.estimate_bag,
        out_dir,
        ground_truth_bag=query_bag,
        estimate_topic=POSE_TOPIC,
        covariances=p.covariances,
        methods=p.infos,
    )
    methods = method_counts(p.infos, query_stamps)
    scored = Scored(
        p.name,
        evaluation.metrics,
        evaluation.estimate_tum,
        methods,
        p.counters,
        evaluation.uncertainty,
    )
    return evaluation, scored


def score_baseline(
    cfg: DemoConfig,
    model_path: pathlib.Path,
    anchor_file: pathlib.Path,
    query_bag: pathlib.Path,
    estimate: Trajectory,
    ground_truth: Trajectory,
    run_dir: pathlib.Path,
) -> Scored:
    """The nearest-anchor baseline on the frames the node localized, with the node's anchors."""
    from relformer_ros.bags.baseline import retrieval_baseline
    from relformer_ros.bags.tum import write_tum
    from relformer_ros.localizer.localizer import Localizer, LocalizerConfig

    # one thread: on a CPU shared with other work, two torch threads are several times slower
    localizer = Localizer.from_checkpoint(model_path, LocalizerConfig(top_k=cfg.top_k, threads=1))
    localizer.load(anchor_file)
    retrieved = retrieval_baseline(localizer, query_bag, estimate.stamps_ns, progress=True)
    _, metrics = evaluate_trajectories(retrieved, ground_truth)
    tum = write_tum(retrieved, run_dir / "nearest_anchor.tum")
    return Scored("nearest anchor (pose of the top retrieved anchor)", metrics, tum)


def score_passes(cfg, model_path, scene: Scene, run: RunFiles, passes):
    """7. Each pass's poses and the nearest-anchor baseline against ground truth: (the first
    pass's evaluation, the table rows)."""
    logger.info("scoring the node's poses against ground truth")
    query = scene.bags.query
    truth = read_trajectory(query, layout.GROUND_TRUTH_TOPIC)
    ground_truth = only_segments(truth, scene.query_segments, "query")
    stamps = ground_truth.stamps_ns
    evaluation, node_row = score_pass(passes[0], run.dir, query, stamps)
    rows = [node_row]
    if len(passes) > 1:
        rows.append(score_pass(passes[1], run.dir / "depth", query, stamps)[1])
    estimate = read_trajectory(run.estimate_bag, POSE_TOPIC)
    estimate = only_segments(estimate, scene.query_segments, "query")
    logger.info("nearest-anchor baseline: retrieval with the same model and the node's anchors")
    rows.append(
        score_baseline(cfg, model_path, run.anchor_file, query, estimate, ground_truth, run.dir)
    )
    return evaluation, rows
