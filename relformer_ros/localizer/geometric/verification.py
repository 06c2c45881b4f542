"""Is a geometric pose to be trusted? Inliers, their share and spread, residuals, σ, rivals,
the prior."""

from __future__ import annotations

import dataclasses

import numpy as np

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.localizer.geometric.config import GeometryConfig


@dataclasses.dataclass(frozen=True)
class Prior:
    """A prior pose and its 1σ (the largest axis of its covariance): Relformer's fused pose, or
    the previous geometric fix widened by the motion since (tracking).

    metric: the σ is a geometric fix's own plus a motion bound (tracking), so the position
    gate is ``prior_gate_sigmas`` σ alone; Relformer's (False) also allows the inliers' median
    depth, since its position error scales with the scene.
    """

    world_from_cam: np.ndarray
    position_sigma_m: float
    rotation_sigma_deg: float
    metric: bool = False

    @classmethod
    def from_covariance(cls, world_from_cam: np.ndarray, covariance: np.ndarray) -> Prior:
        sp = float(np.sqrt(np.max(np.linalg.eigvalsh(covariance[:3, :3]))))
        sr = float(np.degrees(np.sqrt(np.max(np.linalg.eigvalsh(covariance[3:, 3:])))))
        return cls(world_from_cam, sp, sr)


@dataclasses.dataclass(frozen=True)
class Evidence:
    """What a geometric pose rests on."""

    world_from_cam: np.ndarray
    num_inliers: int
    num_matches: int
    rms_px: float
    inlier_uv: np.ndarray  # (n, 2) query pixels of the inliers
    image_diagonal_px: float
    median_depth_m: float  # of the inlier points in the query camera
    covariance: np.ndarray  # (6, 6) the pose would state
    rival_inliers: int = 0  # of the best second pose among the other matches (0: not searched)


def spread(uv: np.ndarray, diagonal: float) -> float:
    """Diagonal of the inliers' 5–95 % box as a share of the image diagonal."""
    if len(uv) < 2:
        return 0.0
    lo, hi = np.percentile(uv, [5, 95], axis=0)
    return float(np.linalg.norm(hi - lo) / diagonal)


def rejection(
    ev: Evidence, prior: Prior | None, cfg: GeometryConfig, strict_prior: bool = False
) -> str | None:
    """Why ``ev`` is not a verified pose, or None when it is (``strict_prior``: the tighter
    ``relative_prior_gate_sigmas`` of the relative pose)."""
    if ev.num_inliers < cfg.min_inliers:
        return f"{ev.num_inliers} inliers < {cfg.min_inliers}"
    ratio = ev.num_inliers / max(ev.num_matches, 1)
    if ratio < cfg.min_inlier_ratio:
        return f"inlier ratio {ratio:.2f} < {cfg.min_inlier_ratio}"
    if not np.isfinite(ev.rms_px) or ev.rms_px > cfg.max_rms_px:
        return f"reprojection RMS {ev.rms_px:.2f} px > {cfg.max_rms_px}"
    s = spread(ev.inlier_uv, ev.image_diagonal_px)
    if s < cfg.min_inlier_spread:
        return f"inliers span {s:.2f} of the image < {cfg.min_inlier_spread}"
    sigma_p = float(np.sqrt(max(np.max(np.linalg.eigvalsh(ev.covariance[:3, :3])), 0.0)))
    if not np.isfinite(sigma_p) or sigma_p > cfg.max_sigma_depth_ratio * ev.median_depth_m:
        return (
            f"position σ {sigma_p:.3f} m > {cfg.max_sigma_depth_ratio} of the scene depth "
            f"{ev.median_depth_m:.2f} m"
        )
    if cfg.max_rival_share > 0 and ev.rival_inliers >= cfg.max_rival_share * ev.num_inliers:
        return (
            f"ambiguous: a second pose fits {ev.rival_inliers} of the other matches, "
            f"≥ {cfg.max_rival_share} of this one's {ev.num_inliers} inliers"
        )
    if prior is None:
        return None
    n = cfg.relative_prior_gate_sigmas if strict_prior else cfg.prior_gate_sigmas
    rot = float(rotation_error_deg(ev.world_from_cam[:3, :3], prior.world_from_cam[:3, :3]))
    if rot > n * prior.rotation_sigma_deg:
        return (
            f"{rot:.1f}° from the Relformer prior (> {n} σ = {n * prior.rotation_sigma_deg:.1f}°)"
        )
    dist = float(np.linalg.norm(ev.world_from_cam[:3, 3] - prior.world_from_cam[:3, 3]))
    gate = n * prior.position_sigma_m + (0.0 if prior.metric else ev.median_depth_m)
    if dist > gate:
        return f"{dist:.2f} m from the Relformer prior (> {gate:.2f} m)"
    return None
