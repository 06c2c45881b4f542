"""The previous frame's geometric fix as the next frame's prior (tracking).

A camera streaming at 10–30 Hz moves little between frames. When the previous frame verified a
geometric pose, that pose — widened by how far the camera can have moved since — is a prior for
the geometric stage at least as tight as Relformer's fused pose, so a tracked frame runs no
network at all: its local features are matched to the anchors the previous fix rests on
(``tracked_candidates``: those its inliers came from, most map points in its view first) and
solved against that prior (a ``metric`` one: its position gate has no scene-depth allowance). A
frame whose geometric pose does not verify against the tracked prior goes the untracked way
with the same local features (backbone, retrieval, Relformer's relative poses and fusion, the
geometric stage against the retrieved anchors and Relformer's prior, then the fallback), so
tracking never makes a frame fail that would have verified; it only skips the network where
geometry answers.

The prior holds only for frames stamped after the fix and within ``max_age_s`` of it: stamps
are what tell how far the camera can have gone (``speed_m_s``, ``turn_rate_deg_s``), so a
frame without a stamp (0) is never tracked.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from relformer_ros.config import ConfigError
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.triangulation import project, projection_matrix
from relformer_ros.localizer.geometric.anchor_map import AnchorMap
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
    """A verified geometric pose: world_from_cam (4, 4), its stamp and its 1σ (largest axes);
    the anchors its inliers came from and the camera of its local features."""

    world_from_cam: np.ndarray
    stamp_ns: int
    position_sigma_m: float
    rotation_sigma_deg: float
    anchor_ids: tuple[int, ...] = ()
    camera: Intrinsics | None = None

    @classmethod
    def of(
        cls,
        world_from_cam: np.ndarray,
        covariance: np.ndarray,
        stamp_ns: int,
        anchor_ids: tuple[int, ...] = (),
        camera: Intrinsics | None = None,
    ) -> Fix:
        own = Prior.from_covariance(world_from_cam, covariance)
        return cls(
            world_from_cam,
            int(stamp_ns),
            own.position_sigma_m,
            own.rotation_sigma_deg,
            tuple(anchor_ids),
            camera,
        )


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
        metric=True,
    )


def tracked_candidates(fix: Fix, anchor_map: AnchorMap, n: int) -> list[int]:
    """Up to ``n`` anchors to match a tracked frame with: of the anchors the fix's inliers came
    from (still in the map), those with the most map points inside the fix's image and in front
    of its camera (ties in the fix's order). Empty without a camera or such anchors.

    Only the fix's own anchors: adding their neighbours in the anchor map (anchors matched to
    them) verified more wrong poses on the synthetic test scenes (8 of 160 geometric poses
    more than 0.5 m or 5° off, against 3 of 160; bench_hybrid.py --stamped)."""
    pool = [i for i in fix.anchor_ids if i in anchor_map]
    if fix.camera is None or not pool:
        return []
    cam = fix.camera
    P = projection_matrix(cam.K, fix.world_from_cam)
    seen = []
    for i in pool:
        X = anchor_map.points(i)
        X = X[np.isfinite(X[:, 0])]
        uv, depth = project(P, X)
        with np.errstate(invalid="ignore"):
            inside = (
                (depth > 0)
                & (uv[:, 0] >= 0)
                & (uv[:, 0] <= cam.width)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= cam.height)
            )
        seen.append(int(inside.sum()))
    order = np.argsort(-np.asarray(seen), kind="stable")
    return [pool[k] for k in order[:n] if seen[k] > 0]
