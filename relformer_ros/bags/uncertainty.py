"""Does the stated covariance mean something? σ against the actual error, per pose and overall.

Conventions (those of ``pose_with_covariance``, see ``ros/conversions.py``): the 6×6 covariance
is in ROS order (x, y, z, rotation about the map's X, Y, Z; metres and radians); a rotation
error is the small rotation δ about the map axes with ``R_est = exp([δ]) R_true``, i.e.
``δ = log(R_est R_trueᵀ)`` (the perturbation the localizer's fusion and Gauss–Newton
covariances use).

Per pose:

- stated σ: **the RMS of the per-axis σ**, ``sqrt(trace(Σ_block) / 3)``, of the position block
  (metres) and of the rotation block (degrees). The expected error norm of a Gaussian with that
  covariance is about ``√3 σ``.
- error: the distance of the camera centres (m) and the angle of ``R_estᵀ R_true`` (deg).
- Mahalanobis distances ``sqrt(eᵀ Σ⁻¹ e)`` of the position error under the 3×3 position block,
  of δ under the rotation block (3 dof each) and of both under the full 6×6 (6 dof).

Summaries: Spearman's rank correlation of stated σ with the error (position, rotation), the
share inside the 95 % ellipsoid (χ², 3 or 6 dof), the median squared 6-dof Mahalanobis
distance (``CALIBRATED_MEDIAN_D2``, 5.35, for an honest Gaussian; smaller: the covariance is
wider than the errors, by that ratio in variance for the typical pose) and the poses "beyond
5σ": position or rotation Mahalanobis distance above ``gross_sigmas`` (5 by default: under an
honest Gaussian that happens to about 3 poses in 100,000).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import chi2, spearmanr

from relformer_ros.geometry.rotations import matrix_to_axis_angle

logger = logging.getLogger(__name__)

GROSS_SIGMAS = 5.0
COVERAGE = 0.95
CALIBRATED_MEDIAN_D2 = float(chi2.median(6))
"""The median squared 6-dof Mahalanobis distance of poses drawn from their stated Gaussian."""
GEOMETRIC_METHODS = ("absolute", "relative")


@dataclasses.dataclass(frozen=True)
class PoseUncertainty:
    """Per pose (N,) arrays: errors, stated σ and Mahalanobis distances (module docstring)."""

    position_error_m: np.ndarray
    rotation_error_deg: np.ndarray
    position_sigma_m: np.ndarray
    rotation_sigma_deg: np.ndarray
    position_mahalanobis: np.ndarray
    rotation_mahalanobis: np.ndarray
    mahalanobis: np.ndarray
    stamps_ns: np.ndarray | None = None  # the poses' stamps (int64), where known

    def __len__(self) -> int:
        return int(self.position_error_m.shape[0])

    def subset(self, keep: np.ndarray) -> PoseUncertainty:
        """The poses where ``keep`` (bool (N,) or indices) holds."""
        values = (getattr(self, f.name) for f in dataclasses.fields(self))
        return PoseUncertainty(*(None if v is None else v[keep] for v in values))


def _mahalanobis(e: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(N,) sqrt(eᵀ Σ⁻¹ e) of (N, d) errors under (N, d, d) covariances; a singular covariance
    gives inf for an error outside its support, a non-finite one (no claim) gives 0."""
    out = np.empty(len(e))
    for i, (ei, ci) in enumerate(zip(e, cov, strict=True)):
        if not np.all(np.isfinite(ci)):
            out[i] = 0.0
            continue
        w, v = np.linalg.eigh(0.5 * (ci + ci.T))
        proj = v.T @ ei
        tiny = w <= 1e-30
        if np.any(tiny & (np.abs(proj) > 1e-15)):
            out[i] = np.inf
            continue
        out[i] = math.sqrt(float(np.sum(proj[~tiny] ** 2 / w[~tiny])))
    return out


def pose_uncertainty(
    world_from_est: np.ndarray, covariance: np.ndarray, world_from_true: np.ndarray
) -> PoseUncertainty:
    """Errors, stated σ and Mahalanobis distances of N poses.

    Args:
        world_from_est: (N, 4, 4) estimated camera poses.
        covariance: (N, 6, 6) their covariances (ROS order, module docstring).
        world_from_true: (N, 4, 4) ground truth.
    """
    est = np.asarray(world_from_est, dtype=np.float64).reshape(-1, 4, 4)
    true = np.asarray(world_from_true, dtype=np.float64).reshape(-1, 4, 4)
    cov = np.asarray(covariance, dtype=np.float64).reshape(-1, 6, 6)
    if not (len(est) == len(true) == len(cov)):
        raise ValueError(
            f"expected as many poses as truths and covariances, got {len(est)}, {len(true)}, "
            f"{len(cov)}"
        )
    dp = est[:, :3, 3] - true[:, :3, 3]
    dr = np.asarray(
        matrix_to_axis_angle(est[:, :3, :3] @ np.swapaxes(true[:, :3, :3], 1, 2)),
        dtype=np.float64,
    ).reshape(-1, 3)
    angle = np.degrees(np.linalg.norm(dr, axis=1))
    trace_p = np.trace(cov[:, :3, :3], axis1=1, axis2=2)
    trace_r = np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)
    return PoseUncertainty(
        position_error_m=np.linalg.norm(dp, axis=1),
        rotation_error_deg=angle,
        position_sigma_m=np.sqrt(np.maximum(trace_p, 0.0) / 3.0),
        rotation_sigma_deg=np.degrees(np.sqrt(np.maximum(trace_r, 0.0) / 3.0)),
        position_mahalanobis=_mahalanobis(dp, cov[:, :3, :3]),
        rotation_mahalanobis=_mahalanobis(dr, cov[:, 3:, 3:]),
        mahalanobis=_mahalanobis(np.concatenate([dp, dr], axis=1), cov),
    )


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rank correlation (ties get their mean rank); None with fewer than 3 values or
    when either side is constant."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


@dataclasses.dataclass(frozen=True)
class UncertaintyMetrics:
    """How well the stated σ of a set of poses describes their errors.

    Attributes:
        count: poses.
        spearman_position / spearman_rotation: rank correlation of stated σ with the error
            (None: fewer than 3 poses or a constant side).
        beyond: poses whose position or rotation Mahalanobis distance exceeds ``gross_sigmas``.
        gross_sigmas: that bound.
        coverage / coverage_position / coverage_rotation: share of poses whose truth lies
            inside the stated 95 % ellipsoid (6, 3 and 3 dof).
        median_d2: the median squared 6-dof Mahalanobis distance (``CALIBRATED_MEDIAN_D2``
            when honest).
        median_position_sigma_m / median_rotation_sigma_deg: of the stated σ.
        median_position_error_m / median_rotation_error_deg: of the errors.
        max_position_mahalanobis / max_rotation_mahalanobis: the worst pose's distances.
    """

    count: int
    spearman_position: float | None
    spearman_rotation: float | None
    beyond: int
    gross_sigmas: float
    coverage: float | None
    coverage_position: float | None
    coverage_rotation: float | None
    median_d2: float | None
    median_position_sigma_m: float | None
    median_rotation_sigma_deg: float | None
    median_position_error_m: float | None
    median_rotation_error_deg: float | None
    max_position_mahalanobis: float | None
    max_rotation_mahalanobis: float | None

    def to_dict(self) -> dict:
        """JSON-ready dict (inf as the string "inf")."""
        return {
            k: ("inf" if isinstance(v, float) and math.isinf(v) else v)
            for k, v in dataclasses.asdict(self).items()
        }

    def line(self) -> str:
        """One human-readable line: Spearman, beyond 5σ, coverage, median d²."""

        def f(v: float | None, fmt: str) -> str:
            return "-" if v is None else format(v, fmt)

        return (
            f"Spearman(σ, error) position {f(self.spearman_position, '.2f')}, rotation "
            f"{f(self.spearman_rotation, '.2f')}; beyond {self.gross_sigmas:g}σ: {self.beyond} "
            f"of {self.count}; in 95 % ellipsoid {f(self.coverage, '.0%')} (position "
            f"{f(self.coverage_position, '.0%')}, rotation {f(self.coverage_rotation, '.0%')}); "
            f"median d² {f(self.median_d2, '.2f')} ({CALIBRATED_MEDIAN_D2:.2f} if calibrated)"
        )


def uncertainty_metrics(
    u: PoseUncertainty, gross_sigmas: float = GROSS_SIGMAS
) -> UncertaintyMetrics:
    """The summary of ``u`` (module docstring)."""
    n = len(u)

    def med(a: np.ndarray) -> float | None:
        return float(np.median(a)) if n else None

    def share(d: np.ndarray, dof: int) -> float | None:
        return float(np.mean(d**2 <= chi2.ppf(COVERAGE, dof))) if n else None

    beyond = (u.position_mahalanobis > gross_sigmas) | (u.rotation_mahalanobis > gross_sigmas)
    return UncertaintyMetrics(
        count=n,
        spearman_position=spearman(u.position_sigma_m, u.position_error_m),
        spearman_rotation=spearman(u.rotation_sigma_deg, u.rotation_error_deg),
        beyond=int(beyond.sum()),
        gross_sigmas=float(gross_sigmas),
        coverage=share(u.mahalanobis, 6),
        coverage_position=share(u.position_mahalanobis, 3),
        coverage_rotation=share(u.rotation_mahalanobis, 3),
        median_d2=med(u.mahalanobis**2),
        median_position_sigma_m=med(u.position_sigma_m),
        median_rotation_sigma_deg=med(u.rotation_sigma_deg),
        median_position_error_m=med(u.position_error_m),
        median_rotation_error_deg=med(u.rotation_error_deg),
        max_position_mahalanobis=float(np.max(u.position_mahalanobis)) if n else None,
        max_rotation_mahalanobis=float(np.max(u.rotation_mahalanobis)) if n else None,
    )


def metrics_by_method(
    u: PoseUncertainty, methods: Sequence[str] | None = None, gross_sigmas: float = GROSS_SIGMAS
) -> dict[str, UncertaintyMetrics]:
    """``{"all": …}`` and, with per-pose ``methods`` (``absolute``, ``relative``, ``relformer``;
    "" when unknown), ``"geometric"`` (absolute and relative together) and each method seen."""
    out = {"all": uncertainty_metrics(u, gross_sigmas)}
    if methods is None:
        return out
    m = np.asarray(list(methods), dtype=object)
    if len(m) != len(u):
        raise ValueError(f"{len(m)} methods for {len(u)} poses")
    geometric = np.isin(m, GEOMETRIC_METHODS)
    if geometric.any():
        out["geometric"] = uncertainty_metrics(u.subset(geometric), gross_sigmas)
    for name in sorted({str(x) for x in m}):
        key = name or "unknown"
        if key in out:
            continue
        out[key] = uncertainty_metrics(u.subset(m == name), gross_sigmas)
    return out


def states_uncertainty(cov: np.ndarray) -> bool:
    """True for a (6, 6) covariance that claims something: finite, symmetric, positive
    semi-definite with a positive diagonal (not ROS's "unknown", -1 first, nor all zeros)."""
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        return False
    scale = float(np.max(np.abs(cov)))
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12 * scale):
        return False
    return float(np.linalg.eigvalsh(0.5 * (cov + cov.T)).min()) >= -1e-9 * scale


def read_covariances(bag, topic: str) -> dict[int, np.ndarray]:
    """{header stamp ns: (6, 6) covariance} of the PoseWithCovarianceStamped messages on
    ``topic`` (empty when the topic holds another pose type; the first of a repeated stamp).
    Covariances that claim nothing (``states_uncertainty``) are left out, with a warning: their
    poses are scored for their error but not for their stated uncertainty."""
    from relformer_ros.bags import messages
    from relformer_ros.bags.trajectory import iter_messages

    out: dict[int, np.ndarray] = {}
    unusable = 0
    for _, msgtype, _, msg in iter_messages(bag, (topic,)):
        if msgtype != messages.POSE_WITH_COVARIANCE_STAMPED:
            return {}
        stamp = messages.stamp_ns_of(msg)
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        if not states_uncertainty(cov):
            unusable += 1
        elif stamp not in out:
            out[stamp] = cov
    if unusable:
        logger.warning(
            "%s: %d covariances on %s claim nothing (non-finite, not positive semi-definite, "
            "or unknown): their poses are not scored for uncertainty",
            bag,
            unusable,
            topic,
        )
    return out


def score_covariances(
    estimate,
    covariances: dict[int, np.ndarray],
    ground_truth,
    *,
    methods: dict[int, str] | None = None,
    tolerance_ns: int = 0,
    gross_sigmas: float = GROSS_SIGMAS,
) -> tuple[PoseUncertainty, dict[str, UncertaintyMetrics]]:
    """Per-pose uncertainty and its summaries (``metrics_by_method``) of the poses of the
    ``estimate`` trajectory that have a covariance and a ground-truth pose matched by stamp.

    Args:
        estimate / ground_truth: ``Trajectory`` objects in the same frame.
        covariances: {stamp ns: (6, 6)} of the estimate's poses (``read_covariances``).
        methods: {stamp ns: method} (the node's ``localization_info``), for the per-method rows.
    """
    from relformer_ros.bags.trajectory_metrics import match_by_stamp

    matches = match_by_stamp(estimate.stamps_ns, ground_truth.stamps_ns, tolerance_ns)
    stamps = estimate.stamps_ns[matches.estimate]
    has = np.array([int(s) in covariances for s in stamps], dtype=bool)
    est_idx, gt_idx = matches.estimate[has], matches.ground_truth[has]
    cov = np.array([covariances[int(s)] for s in stamps[has]]).reshape(-1, 6, 6)
    u = pose_uncertainty(estimate.world_from_cam[est_idx], cov, ground_truth.world_from_cam[gt_idx])
    u = dataclasses.replace(u, stamps_ns=estimate.stamps_ns[est_idx])
    per_pose = None
    if methods is not None:
        per_pose = [methods.get(int(s), "") for s in estimate.stamps_ns[est_idx]]
    return u, metrics_by_method(u, per_pose, gross_sigmas)
