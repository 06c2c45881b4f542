"""Fusing per-anchor pose candidates into one pose with an honest 6×6 covariance.

Candidates are world_from_query_i = world_from_anchor_i ∘ (predicted ref_from_query_i).
Rotation: robust chordal mean (outliers rejected). Position: the robust mean of the candidate
centres, or the least-squares intersection of the rays from each anchor centre along its
predicted translation direction, which uses only the directions the model predicts and takes
the scale from the anchors' known spacing (as Reloc3r does); ``auto`` intersects whenever the
ray geometry is well conditioned. The default is the mean: the shipped models' translation
directions are too far off for rays to help (test/localizer/test_fusion_quality.py measures it:
rays lose to the mean with the shipped model).

Covariance (ROS order x, y, z, rot_x, rot_y, rot_z; rotations as small angles about the map
axes) = the spread of the inlier candidates + the model's own calibrated error + a floor, so
it never collapses to the floor when only one anchor is used or when candidates agree by luck.
The model's error is scaled by the retrieval similarity of the anchors: Relformer's error grows
steeply as the anchors look less like the frame (on the calibration scenes log error fell by
~6 per unit of mean cosine similarity, Spearman −0.4…−0.5), while the spread of 2–3 candidates
says next to nothing about it (docs/results.md, "Uncertainty").
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from relformer_ros.config import ConfigError
from relformer_ros.geometry.averaging import (
    intersect_rays,
    robust_mean_position,
    robust_mean_rotation,
)
from relformer_ros.geometry.poses import apply_relative_pose, make_pose
from relformer_ros.geometry.rotations import matrix_to_axis_angle


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Fusion and covariance settings.

    mode: ``mean`` (robust mean of the candidate centres), ``rays`` (ray intersection; an
        ill-conditioned one is an error) or ``auto`` (rays when well conditioned, else mean).
    rotation_inlier_deg / position_inlier_m: robust averaging thresholds.
    max_ray_condition: largest accepted condition number of the ray intersection.
    min_inlier_fraction: below this share of agreeing candidates (with >= 3 candidates) the
        frame is not localized ("candidates disagree").
    model_position_sigma_m / model_rotation_sigma_deg: 1σ error of one prediction of the model
        (calibrated on held-out scenes), added to the covariance.
    floor_position_m / floor_rotation_deg: smallest reported 1σ.
    similarity_gain / similarity_reference: the model's σ is multiplied by
        ``exp(similarity_gain × (similarity_reference − s))``, s the mean retrieval similarity
        of the fused anchors, clipped to ``SIMILARITY_FACTOR_RANGE`` (gain 0: off). Calibrated
        on synthetic scenes 2000–2003 (benchmarks/bench_uncertainty.py), not on the demo room.
    """

    mode: Literal["auto", "mean", "rays"] = "mean"
    rotation_inlier_deg: float = 15.0
    position_inlier_m: float = 0.5
    max_ray_condition: float = 50.0
    min_inlier_fraction: float = 0.5
    model_position_sigma_m: float = 0.3
    model_rotation_sigma_deg: float = 8.0
    floor_position_m: float = 0.02
    floor_rotation_deg: float = 0.5
    similarity_gain: float = 6.0
    similarity_reference: float = 0.88

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "mean", "rays"):
            raise ConfigError(f"fusion.mode must be 'auto', 'mean' or 'rays', got {self.mode!r}")


SIMILARITY_FACTOR_RANGE = (0.5, 4.0)
"""Bounds of the similarity factor on the model's σ (outside the calibration's range of
similarities, 0.65–0.96, the fit says nothing)."""


def similarity_factor(similarities: np.ndarray | None, cfg: FusionConfig) -> float:
    """The factor on the model's 1σ for candidates of these retrieval similarities."""
    if similarities is None or len(similarities) == 0 or cfg.similarity_gain == 0.0:
        return 1.0
    s = float(np.mean(np.asarray(similarities, dtype=np.float64)))
    factor = float(np.exp(cfg.similarity_gain * (cfg.similarity_reference - s)))
    return float(np.clip(factor, *SIMILARITY_FACTOR_RANGE))


@dataclasses.dataclass(frozen=True)
class FusedPose:
    """world_from_cam (4, 4), covariance (6, 6), which candidates agreed, and how.

    sigma_factor: the similarity factor on the model's σ in ``covariance``; gate_covariance:
    the covariance without it (what the geometric stage's prior gates were tuned with).
    """

    world_from_cam: np.ndarray
    covariance: np.ndarray
    candidates: np.ndarray
    inliers: np.ndarray
    position_method: str
    ray_condition: float | None
    rotation_spread_deg: float
    position_spread_m: float
    sigma_factor: float = 1.0
    gate_covariance: np.ndarray | None = None


class FusionError(ValueError):
    """Candidates cannot be fused (they disagree); the message says how."""


def candidate_poses(
    world_from_anchor: np.ndarray, R_rel: np.ndarray, t_rel: np.ndarray, frame: str
) -> np.ndarray:
    """(k, 4, 4) query poses implied by each anchor and its predicted relative pose."""
    return np.asarray(apply_relative_pose(world_from_anchor, R_rel, t_rel, frame=frame))


def ray_directions(world_from_anchor: np.ndarray, t_rel: np.ndarray, frame: str) -> np.ndarray:
    """(k, 3) world-frame directions from each anchor centre towards the query."""
    if frame == "reference":
        return np.einsum("kij,kj->ki", world_from_anchor[:, :3, :3], t_rel)
    return np.asarray(t_rel, dtype=np.float64)


def fuse(
    world_from_anchor: np.ndarray,
    R_rel: np.ndarray,
    t_rel: np.ndarray,
    frame: str,
    weights: np.ndarray | None = None,
    cfg: FusionConfig | None = None,
    similarities: np.ndarray | None = None,
) -> FusedPose:
    """Fuse k >= 1 candidates; raises FusionError when they disagree.

    similarities: (k,) retrieval similarities of the anchors, for the covariance
    (``similarity_factor``; None: the model's σ unscaled).
    """
    cfg = cfg or FusionConfig()
    world_from_anchor = np.asarray(world_from_anchor, dtype=np.float64)
    R_rel = np.asarray(R_rel, dtype=np.float64)
    t_rel = np.asarray(t_rel, dtype=np.float64)
    k = world_from_anchor.shape[0]
    w = (
        np.ones(k)
        if weights is None
        else np.clip(np.asarray(weights, dtype=np.float64), 1e-6, None)
    )
    cands = candidate_poses(world_from_anchor, R_rel, t_rel, frame)
    R, rot_in = robust_mean_rotation(cands[:, :3, :3], w, threshold_deg=cfg.rotation_inlier_deg)
    t_mean, pos_in = robust_mean_position(cands[:, :3, 3], w, threshold_m=cfg.position_inlier_m)
    inliers = rot_in & pos_in
    if k >= 3 and inliers.mean() < cfg.min_inlier_fraction:
        raise FusionError(
            f"candidates disagree: {int(inliers.sum())}/{k} within "
            f"{cfg.rotation_inlier_deg}° and {cfg.position_inlier_m} m"
        )
    if not inliers.any():
        inliers = rot_in

    method, condition, t = ("single" if k == 1 else "mean"), None, t_mean
    if cfg.mode in ("auto", "rays") and k >= 2:
        dirs = ray_directions(world_from_anchor, t_rel, frame)
        norms = np.linalg.norm(dirs, axis=1)
        ok = norms > 1e-6
        if ok.sum() >= 2:
            ri = intersect_rays(world_from_anchor[ok, :3, 3], dirs[ok] / norms[ok, None], w[ok])
            condition = float(ri.condition)
            if np.isfinite(condition) and condition <= cfg.max_ray_condition:
                method, t = "rays", np.asarray(ri.point, dtype=np.float64)
    if cfg.mode == "rays" and method != "rays":
        raise FusionError(f"ray intersection ill-conditioned (condition {condition})")

    pose = make_pose(R, t)
    factor = similarity_factor(similarities, cfg)
    cov, rot_spread, pos_spread = _covariance(cands[inliers], pose, w[inliers], cfg, factor)
    gate = _covariance(cands[inliers], pose, w[inliers], cfg)[0] if factor != 1.0 else cov
    return FusedPose(
        pose, cov, cands, inliers, method, condition, rot_spread, pos_spread, factor, gate
    )


def _covariance(
    cands: np.ndarray, pose: np.ndarray, w: np.ndarray, cfg: FusionConfig, factor: float = 1.0
) -> tuple[np.ndarray, float, float]:
    n = cands.shape[0]
    w = w / w.sum()
    dp = cands[:, :3, 3] - pose[:3, 3]
    # small rotations about the map axes: R_i = exp([δ_i]) R  =>  δ_i = log(R_i Rᵀ)
    dr = np.asarray(matrix_to_axis_angle(cands[:, :3, :3] @ pose[:3, :3].T), dtype=np.float64)
    cov_p = np.einsum("n,ni,nj->ij", w, dp, dp) * (n / (n - 1) if n > 1 else 1.0)
    cov_r = np.einsum("n,ni,nj->ij", w, dr, dr) * (n / (n - 1) if n > 1 else 1.0)
    sp = (factor * cfg.model_position_sigma_m) ** 2 + cfg.floor_position_m**2
    sr = np.deg2rad(factor * cfg.model_rotation_sigma_deg) ** 2
    sr += np.deg2rad(cfg.floor_rotation_deg) ** 2
    cov = np.zeros((6, 6))
    cov[:3, :3] = cov_p + sp * np.eye(3)
    cov[3:, 3:] = cov_r + sr * np.eye(3)
    rot_spread = float(np.degrees(np.sqrt(np.mean(np.sum(dr**2, axis=1)))))
    pos_spread = float(np.sqrt(np.mean(np.sum(dp**2, axis=1))))
    return cov, rot_spread, pos_spread
