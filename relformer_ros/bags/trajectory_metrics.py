"""Pure trajectory metrics: match poses by stamp, position/rotation error statistics, rate."""

from __future__ import annotations

import dataclasses

import numpy as np

from relformer_ros.bags.trajectory import Trajectory
from relformer_ros.evaluation.metrics import threshold_key
from relformer_ros.geometry.errors import pose_errors

DEFAULT_THRESHOLDS = ((0.05, 5.0), (0.25, 10.0), (0.5, 15.0))
"""(metres, degrees) pairs reported as the share of ground-truth frames localized within both."""


@dataclasses.dataclass(frozen=True)
class Matches:
    """Index pairs of estimate and ground-truth poses with (nearly) the same stamp, one to one.

    Attributes:
        estimate: (M,) indices into the estimated trajectory, increasing.
        ground_truth: (M,) indices into the ground-truth trajectory.
        dt_ns: (M,) stamp differences estimate - ground truth.
    """

    estimate: np.ndarray
    ground_truth: np.ndarray
    dt_ns: np.ndarray

    def __len__(self) -> int:
        return int(self.estimate.shape[0])


@dataclasses.dataclass(frozen=True)
class ErrorStats:
    """Summary of a set of non-negative errors."""

    median: float
    mean: float
    p90: float
    p95: float
    max: float
    rmse: float

    @classmethod
    def of(cls, values: np.ndarray) -> ErrorStats | None:
        """The statistics of ``values`` (None when empty)."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.size == 0:
            return None
        return cls(
            median=float(np.median(values)),
            mean=float(np.mean(values)),
            p90=float(np.percentile(values, 90)),
            p95=float(np.percentile(values, 95)),
            max=float(np.max(values)),
            rmse=float(np.sqrt(np.mean(values**2))),
        )


@dataclasses.dataclass(frozen=True)
class TrajectoryMetrics:
    """What ``relformer-bag eval`` reports.

    Attributes:
        num_ground_truth: ground-truth poses (frames that should be localized).
        num_estimates: estimated poses.
        num_matched: estimates matched to a ground-truth stamp.
        localized_fraction: num_matched / num_ground_truth.
        position_m: position error statistics in metres over the matches.
        rotation_deg: rotation error statistics in degrees over the matches.
        latency_ms: receive time minus header stamp of the matched estimates, if known.
        rate_hz: estimates per second (over receive times if known, else stamps).
        within: share of ground-truth frames localized within each (metres, degrees) threshold,
            keyed ``"0.05m_5deg"``.
    """

    num_ground_truth: int
    num_estimates: int
    num_matched: int
    localized_fraction: float
    position_m: ErrorStats | None
    rotation_deg: ErrorStats | None
    latency_ms: ErrorStats | None
    rate_hz: float | None
    within: dict[str, float]

    def to_dict(self) -> dict:
        """JSON-ready nested dict."""
        return dataclasses.asdict(self)


def match_by_stamp(
    estimate_ns: np.ndarray, ground_truth_ns: np.ndarray, tolerance_ns: int = 0
) -> Matches:
    """Pair each estimate with the nearest ground-truth stamp within ``tolerance_ns``.

    A ground-truth pose is used at most once (by the nearest estimate; ties go to the earlier).

    Args:
        estimate_ns: (N,) sorted int stamps.
        ground_truth_ns: (G,) sorted int stamps.
        tolerance_ns: largest accepted |stamp difference|; 0 means exact.
    """
    est = np.asarray(estimate_ns, dtype=np.int64).reshape(-1)
    gt = np.asarray(ground_truth_ns, dtype=np.int64).reshape(-1)
    if tolerance_ns < 0:
        raise ValueError(f"tolerance must be non-negative, got {tolerance_ns} ns")
    empty = np.zeros(0, dtype=np.int64)
    if est.size == 0 or gt.size == 0:
        return Matches(empty, empty, empty)
    right = np.clip(np.searchsorted(gt, est), 0, gt.size - 1)
    left = np.clip(right - 1, 0, gt.size - 1)
    use_left = np.abs(est - gt[left]) <= np.abs(est - gt[right])
    nearest = np.where(use_left, left, right)
    dt = est - gt[nearest]
    ok = np.abs(dt) <= tolerance_ns
    est_idx, gt_idx, dt = np.nonzero(ok)[0], nearest[ok], dt[ok]
    # one to one: for each ground-truth index keep the estimate with the smallest |dt|
    order = np.lexsort((est_idx, np.abs(dt), gt_idx))
    first = np.concatenate([[True], np.diff(gt_idx[order]) != 0]) if order.size else order
    keep = np.sort(order[first.astype(bool)]) if order.size else order
    return Matches(est_idx[keep], gt_idx[keep], dt[keep])


def output_rate_hz(trajectory: Trajectory) -> float | None:
    """Poses per second over the receive times (header stamps if unknown); None if < 2 poses."""
    times = trajectory.receive_ns if trajectory.receive_ns is not None else trajectory.stamps_ns
    if len(times) < 2:
        return None
    span = float(np.max(times) - np.min(times))
    return (len(times) - 1) * 1e9 / span if span > 0 else None


def evaluate_trajectories(
    estimate: Trajectory,
    ground_truth: Trajectory,
    tolerance_ns: int = 0,
    thresholds: tuple[tuple[float, float], ...] = DEFAULT_THRESHOLDS,
) -> tuple[Matches, TrajectoryMetrics]:
    """Match ``estimate`` to ``ground_truth`` by stamp and compute the metrics.

    Raises:
        ValueError: the two trajectories are in different world frames.
    """
    if estimate.frame_id != ground_truth.frame_id:
        raise ValueError(
            f"estimate is in frame {estimate.frame_id!r}, ground truth in "
            f"{ground_truth.frame_id!r}: not comparable"
        )
    matches = match_by_stamp(estimate.stamps_ns, ground_truth.stamps_ns, tolerance_ns)
    est = estimate.world_from_cam[matches.estimate]
    gt = ground_truth.world_from_cam[matches.ground_truth]
    pos, rot = pose_errors(est, gt) if len(matches) else (np.zeros(0), np.zeros(0))
    latency = None
    if estimate.receive_ns is not None and len(matches):
        lag = estimate.receive_ns[matches.estimate] - estimate.stamps_ns[matches.estimate]
        latency = ErrorStats.of(lag / 1e6)
    n_gt = len(ground_truth)
    within = {
        threshold_key(m, d): (float(np.sum((pos <= m) & (rot <= d))) / n_gt if n_gt else 0.0)
        for m, d in thresholds
    }
    metrics = TrajectoryMetrics(
        num_ground_truth=n_gt,
        num_estimates=len(estimate),
        num_matched=len(matches),
        localized_fraction=len(matches) / n_gt if n_gt else 0.0,
        position_m=ErrorStats.of(pos),
        rotation_deg=ErrorStats.of(rot),
        latency_ms=latency,
        rate_hz=output_rate_hz(estimate),
        within=within,
    )
    return matches, metrics
