"""Pose error metrics as in the paper's tables: median errors, threshold shares, mean of medians."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

PAPER_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
"""(metres, degrees) pairs: the share of queries within both is reported for each."""


def threshold_key(metres: float, degrees: float) -> str:
    """Stable name of a threshold pair, e.g. ``0.25m_2deg``."""
    return f"{metres:g}m_{degrees:g}deg"


@dataclasses.dataclass(frozen=True)
class ErrorSummary:
    """Summary of the pose errors of one method on one scene.

    Attributes:
        count: number of queries.
        median_position_m / median_rotation_deg: the paper's headline numbers.
        mean_position_m / mean_rotation_deg, p90_position_m / p90_rotation_deg: spread.
        within: share of queries within each (metres, degrees) threshold, by ``threshold_key``.
    """

    count: int
    median_position_m: float
    median_rotation_deg: float
    mean_position_m: float
    mean_rotation_deg: float
    p90_position_m: float
    p90_rotation_deg: float
    within: Mapping[str, float]


def summarize(
    position_m: np.ndarray,
    rotation_deg: np.ndarray,
    thresholds: Sequence[tuple[float, float]] = PAPER_THRESHOLDS,
) -> ErrorSummary:
    """Summarize per-query errors (N,) and (N,); N must be positive and errors finite."""
    pos = np.asarray(position_m, dtype=np.float64).reshape(-1)
    rot = np.asarray(rotation_deg, dtype=np.float64).reshape(-1)
    if pos.shape != rot.shape:
        raise ValueError(f"position and rotation errors differ in length: {pos.size} vs {rot.size}")
    if pos.size == 0:
        raise ValueError("cannot summarize zero queries")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
        raise ValueError("errors contain NaN or inf")
    within = {threshold_key(m, d): float(np.mean((pos <= m) & (rot <= d))) for m, d in thresholds}
    return ErrorSummary(
        count=int(pos.size),
        median_position_m=float(np.median(pos)),
        median_rotation_deg=float(np.median(rot)),
        mean_position_m=float(np.mean(pos)),
        mean_rotation_deg=float(np.mean(rot)),
        p90_position_m=float(np.percentile(pos, 90)),
        p90_rotation_deg=float(np.percentile(rot, 90)),
        within=within,
    )


def average_of_medians(per_scene: Mapping[str, ErrorSummary]) -> tuple[float, float]:
    """The paper's 'Avg.' column: the mean over scenes of the median position and rotation."""
    if not per_scene:
        raise ValueError("no scenes to average")
    pos = float(np.mean([s.median_position_m for s in per_scene.values()]))
    rot = float(np.mean([s.median_rotation_deg for s in per_scene.values()]))
    return pos, rot
