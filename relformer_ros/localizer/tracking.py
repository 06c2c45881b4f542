"""The previous frame's geometric fix as the next frame's prior (tracking).

A camera streaming at 10–30 Hz moves little between frames. When the previous frame verified a
geometric pose, that pose — widened by how far the camera can have moved since — is a prior for
the geometric stage at least as tight as Relformer's fused pose, so a tracked frame runs no
relative-pose branches: backbone, retrieval, local features, matching, the pose solvers. A
frame whose geometric pose does not verify against the tracked prior goes the untracked way
(Relformer's relative poses and fusion, the geometric stage again against that prior, then the
fallback), so tracking never makes a frame fail that would have verified; it only skips
Relformer where geometry answers.

The prior holds only for frames stamped after the fix and within ``max_age_s`` of it: stamps
are what tell how far the camera can have gone (``speed_m_s``, ``turn_rate_deg_s``), so a
frame without a stamp (0) is never tracked.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from relformer_ros.config import ConfigError
from relformer_ros.localizer.geometric.verification import Prior


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """When the previous fix stands in for Relformer's prior.

    max_age_s: the longest a fix serves as the prior (by image stamps); 0: never (every frame
        runs Relformer's relative poses).
    speed_m_s / turn_rate_deg_s: how fast the camera may move: the prior's 1σ grows by these
        times the age, on top of the fix's own σ (the geometric stage's gate allows
        ``prior_gate_sigmas`` of them).
    """

    max_age_s: float = 0.5
    speed_m_s: float = 1.0
    turn_rate_deg_s: float = 60.0

    def __post_init__(self) -> None:
        bad = {
            k: getattr(self, k)
            for k in ("max_age_s", "speed_m_s", "turn_rate_deg_s")
            if not getattr(self, k) >= 0.0
        }
        if bad:
            raise ConfigError(f"tracking: invalid value(s) {bad} (each must be >= 0)")


@dataclasses.dataclass(frozen=True)
class Fix:
    """A verified geometric pose: world_from_cam (4, 4), its stamp and its 1σ (largest axes)."""

    world_from_cam: np.ndarray
    stamp_ns: int
    position_sigma_m: float
    rotation_sigma_deg: float

    @classmethod
    def of(cls, world_from_cam: np.ndarray, covariance: np.ndarray, stamp_ns: int) -> Fix:
        own = Prior.from_covariance(world_from_cam, covariance)
        return cls(world_from_cam, int(stamp_ns), own.position_sigma_m, own.rotation_sigma_deg)


def tracked_prior(fix: Fix | None, stamp_ns: int, cfg: TrackingConfig) -> Prior | None:
    """The prior ``fix`` gives a frame stamped ``stamp_ns``, or None (no fix, no stamp, a frame
    not after the fix, or one older than ``max_age_s``)."""
    if fix is None or stamp_ns <= 0 or cfg.max_age_s <= 0:
        return None
    age_s = (stamp_ns - fix.stamp_ns) * 1e-9
    if not 0.0 < age_s <= cfg.max_age_s:
        return None
    return Prior(
        fix.world_from_cam,
        fix.position_sigma_m + cfg.speed_m_s * age_s,
        fix.rotation_sigma_deg + cfg.turn_rate_deg_s * age_s,
    )
