"""Evaluate estimated poses in a bag against ground truth: TUM files, JSON metrics, a PNG plot."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import pathlib

import numpy as np

from relformer_ros.atomic import atomic_write_text, check_writable, remove_stale_temp_files_in
from relformer_ros.bags import layout
from relformer_ros.bags.plot import plot_evaluation
from relformer_ros.bags.trajectory import Trajectory, read_segments, read_trajectory
from relformer_ros.bags.trajectory_metrics import TrajectoryMetrics, evaluate_trajectories
from relformer_ros.bags.tum import read_tum, write_tum
from relformer_ros.bags.uncertainty import UncertaintyMetrics, read_covariances, score_covariances

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class EvalReport:
    """What ``evaluate_bag`` wrote and computed."""

    metrics: TrajectoryMetrics
    estimate_tum: pathlib.Path
    ground_truth_tum: pathlib.Path
    metrics_json: pathlib.Path
    plot_png: pathlib.Path
    scored: str = "all poses"  # which poses count: "all poses" or "<role> segments"
    uncertainty: dict[str, UncertaintyMetrics] | None = None  # with stated covariances
    uncertainty_json: pathlib.Path | None = None  # per-pose errors and σ, with covariances
    estimates_read: int | None = None  # the estimate's poses before the segments kept some
    tolerance_ns: int = 0  # how far from a ground-truth stamp an estimate's may be

    def nothing_scored(self) -> str:
        """Why no estimate was scored, in words; "" when some were."""
        m = self.metrics
        if m.num_matched:
            return ""
        if self.estimates_read == 0 or (self.estimates_read is None and not m.num_estimates):
            return "no estimate was scored: the estimate topic holds no poses"
        if m.num_estimates == 0:
            return (
                f"no estimate was scored: none of the {self.estimates_read} estimates is stamped "
                f"in the {self.scored} of the ground truth (a run on another clock, or of "
                "another bag? --role all scores every pose)"
            )
        est, truth = read_tum(self.estimate_tum), read_tum(self.ground_truth_tum)
        spans = f"estimates {_span(est)}, ground truth {_span(truth)}"
        if self.tolerance_ns:
            within = f"is within {self.tolerance_ns / 1e6:g} ms of"
            return (
                f"no estimate was scored: none of the {len(est)} estimates' stamps {within} a "
                f"ground-truth stamp ({spans})"
            )
        return (
            f"no estimate was scored: none of the {len(est)} estimates' stamps equals a "
            f"ground-truth stamp ({spans}; stamps of their own: --tolerance-ms)"
        )

    @property
    def files(self) -> tuple[pathlib.Path, ...]:
        """Every file written, ``metrics.json`` (written last) last."""
        extra = () if self.uncertainty_json is None else (self.uncertainty_json,)
        return (self.estimate_tum, self.ground_truth_tum, self.plot_png, *extra, self.metrics_json)


def _span(trajectory: Trajectory) -> str:
    stamps = trajectory.stamps_ns
    return f"{stamps[0] / 1e9:.3f} to {stamps[-1] / 1e9:.3f} s" if len(stamps) else "none"


ALIGNMENT = "none"
"""What ``metrics.json`` says of alignment: errors are in the map frame as published (a
localizer's poses are meant to be used as they are; no Umeyama/SE(3) fit, unlike ``evo_ape -a``)."""


def only_segments(
    trajectory: Trajectory, segments: list[layout.Segment], role: str, margin_ns: int = 0
) -> Trajectory:
    """The poses of ``trajectory`` inside the segments of ``role`` (widened by ``margin_ns`` on
    either side: an estimate stamped within the matching tolerance of a segment's first or last
    ground-truth pose is that pose's).

    Raises:
        ValueError: no segment has that role (scoring every pose instead would silently count
            the mapping frames as queries).
    """
    chosen = [s for s in segments if s.role == role]
    if not chosen:
        found = sorted({s.role for s in segments}) or "no segments"
        raise ValueError(f"no {role} segment in the bag's metadata (it has {found})")
    keep = np.zeros(len(trajectory), dtype=bool)
    for s in chosen:
        stamps = trajectory.stamps_ns
        keep |= (stamps >= s.start_ns - margin_ns) & (stamps <= s.end_ns + margin_ns)
    receive = None if trajectory.receive_ns is None else trajectory.receive_ns[keep]
    return Trajectory(
        trajectory.stamps_ns[keep], trajectory.world_from_cam[keep], trajectory.frame_id, receive
    )


RESULT_FILES = (
    "metrics.json",
    "uncertainty.json",
    "estimate.tum",
    "ground_truth.tum",
    "trajectory.png",
)
"""What ``evaluate`` writes into its folder."""


def check_out_dir(out_dir: str | pathlib.Path, inputs: tuple = ()) -> None:
    """ValueError when ``out_dir`` cannot take ``evaluate``'s results: a file, a bag folder, or
    a folder in which one of ``inputs`` (a ground-truth TUM file) is a result file, which the
    run would remove or overwrite before reading it."""
    out = pathlib.Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"the output folder {out} is a file; choose a folder")
    if (out / "metadata.yaml").exists():
        raise ValueError(f"the output folder {out} is a bag; choose a folder of its own")
    folder = out  # the folder, or the nearest existing one above it (made when written)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        check_writable(folder / "metrics.json")
    except OSError as exc:
        raise ValueError(
            f"the output folder {out} cannot be written ({exc.strerror or exc} in {folder})"
        ) from None
    results = {(out / name).resolve(): name for name in RESULT_FILES}
    for path in inputs:
        if path is not None and pathlib.Path(path).resolve() in results:
            name = results[pathlib.Path(path).resolve()]
            raise ValueError(
                f"{path} is where the evaluation writes its {name}: it would be replaced before "
                "it is read; choose another output folder or move the file"
            )


def remove_results(out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """Remove an earlier run's ``RESULT_FILES`` from ``out_dir`` (e.g. before a live run
    records into it, so that a run stopped on the way leaves none of another's); the removed."""
    removed = []
    for name in RESULT_FILES:
        path = pathlib.Path(out_dir) / name
        if path.is_file():
            path.unlink()
            removed.append(path)
    return removed


def evaluate(
    estimate: Trajectory,
    ground_truth: Trajectory,
    out_dir: str | pathlib.Path,
    *,
    tolerance_ns: int = 0,
    plane: str = "xy",
    title: str = "",
    scored: str = "all poses",
    covariances: dict[int, np.ndarray] | None = None,
    methods: dict[int, str] | None = None,
) -> EvalReport:
    """Metrics of ``estimate`` vs ``ground_truth``; writes the TUM files, JSON and PNG.

    Each file is written atomically and ``metrics.json`` last, after removing an earlier run's
    results first (``remove_results``) and the temporary files of a killed one: a
    ``metrics.json`` is always beside the files of its own run (a run that fails or is killed
    on the way leaves none of either run's).

    scored: which poses the trajectories hold (recorded in metrics.json).
    covariances: {stamp ns: (6, 6)} of the estimate's poses: their stated uncertainty is scored
        too (``bags.uncertainty``; per method with ``methods``, {stamp ns: method}).
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics_json = out / "metrics.json"
    remove_results(out)
    remove_stale_temp_files_in(out)
    matches, metrics = evaluate_trajectories(estimate, ground_truth, tolerance_ns)
    est_tum = write_tum(estimate, out / "estimate.tum")
    gt_tum = write_tum(ground_truth, out / "ground_truth.tum")
    payload = {
        "scored": scored,
        "tolerance_ns": int(tolerance_ns),
        "alignment": ALIGNMENT,
        **metrics.to_dict(),
    }
    uncertainty = uncertainty_json = None
    if covariances:
        per_pose, uncertainty = score_covariances(
            estimate, covariances, ground_truth, methods=methods, tolerance_ns=tolerance_ns
        )
        payload["uncertainty"] = {k: v.to_dict() for k, v in uncertainty.items()}
        poses = {"stamp_ns": [int(s) for s in per_pose.stamps_ns]}  # exact: no float
        for f in dataclasses.fields(per_pose):
            if f.name != "stamps_ns":
                poses[f.name] = _json_values(getattr(per_pose, f.name))
        uncertainty_json = out / "uncertainty.json"
        atomic_write_text(uncertainty_json, json.dumps(poses, allow_nan=False) + "\n")
    png = plot_evaluation(estimate, ground_truth, matches, out / "trajectory.png", plane, title)
    atomic_write_text(metrics_json, json.dumps(payload, indent=2, allow_nan=False) + "\n")
    logger.info("evaluation written to %s", out)
    return EvalReport(
        metrics,
        est_tum,
        gt_tum,
        metrics_json,
        png,
        scored,
        uncertainty,
        uncertainty_json,
        tolerance_ns=int(tolerance_ns),
    )


def _json_values(values: np.ndarray) -> list:
    """``values`` as strict-JSON values: inf as the string "inf" (as ``to_dict`` writes it)."""
    return ["inf" if math.isinf(v) else v for v in np.asarray(values, dtype=np.float64).tolist()]


def evaluate_bag(
    estimate_bag: str | pathlib.Path,
    out_dir: str | pathlib.Path,
    *,
    ground_truth_bag: str | pathlib.Path | None = None,
    ground_truth_tum: str | pathlib.Path | None = None,
    estimate_topic: str = layout.ESTIMATE_TOPIC,
    ground_truth_topic: str = layout.GROUND_TRUTH_TOPIC,
    tolerance_ns: int = 0,
    role: str | None = "auto",
    plane: str = "xy",
    covariances: dict[int, np.ndarray] | None = None,
    methods: dict[int, str] | None = None,
) -> EvalReport:
    """Read both trajectories from one bag (or two) and ``evaluate`` them (a
    PoseWithCovarianceStamped ``estimate_topic``: their stated covariances too).

    ground_truth_tum: take the ground truth from this TUM file instead of a bag topic (a user's
        own recording with a motion-capture or SLAM trajectory); its poses are not filtered by
        segments, and ``role="auto"`` scores every pose.
    role: only poses stamped inside the ground-truth bag's segments of this role count, on both
        sides (mapping frames are anchors, not queries); ``"auto"``: the query segments if the
        bag's metadata has any, else every pose; None: every pose.
    covariances / methods: as for ``evaluate`` (None: the covariances of a
        PoseWithCovarianceStamped ``estimate_topic``, if it is one).

    Raises:
        ValueError: ``role`` names a role the bag has no segment of.
    """
    if ground_truth_tum is not None and ground_truth_bag is not None:
        raise ValueError("give the ground truth as a bag or as a TUM file, not both")
    check_out_dir(out_dir, (ground_truth_tum,))
    estimate = read_trajectory(estimate_bag, estimate_topic)
    estimates_read = len(estimate)
    if covariances is None:
        covariances = read_covariances(estimate_bag, estimate_topic)
    if ground_truth_tum is not None:
        if role not in (None, "auto"):
            raise ValueError(f"role {role!r} needs a bag's segments; a TUM file has none")
        ground_truth, role = read_tum(ground_truth_tum, estimate.frame_id), None
        truth_name = str(ground_truth_tum)
    else:
        gt_bag = pathlib.Path(ground_truth_bag or estimate_bag)
        ground_truth, estimate, role = _bag_ground_truth(
            estimate, gt_bag, ground_truth_topic, role, tolerance_ns
        )
        truth_name = ground_truth_topic
    if len(ground_truth) == 0:
        where = "" if role is None else f" in the {role} segments"
        raise ValueError(f"{truth_name}: no ground-truth poses{where} to score against")
    report = evaluate(
        estimate,
        ground_truth,
        out_dir,
        tolerance_ns=tolerance_ns,
        plane=plane,
        title=f"{pathlib.Path(estimate_bag).name}: {estimate_topic} vs {truth_name}",
        scored="all poses" if role is None else f"{role} segments",
        covariances=covariances,
        methods=methods,
    )
    return dataclasses.replace(report, estimates_read=estimates_read)


def _bag_ground_truth(
    estimate: Trajectory, gt_bag: pathlib.Path, topic: str, role: str | None, tolerance_ns: int
) -> tuple[Trajectory, Trajectory, str | None]:
    """(ground truth, estimate, role) with both kept to ``role``'s segments of ``gt_bag``
    (``"auto"``: the query segments if it has any, else every pose, role None); the
    estimate's within ``tolerance_ns`` of them."""
    ground_truth = read_trajectory(gt_bag, topic)
    segments = read_segments(gt_bag) if role is not None else []
    if role == "auto":
        role = "query" if any(s.role == "query" for s in segments) else None
        if role is None:
            logger.info("%s has no query segments in its metadata: scoring every pose", gt_bag)
    if role is not None:
        ground_truth = only_segments(ground_truth, segments, role)
        estimate = only_segments(estimate, segments, role, tolerance_ns)
    return ground_truth, estimate, role
