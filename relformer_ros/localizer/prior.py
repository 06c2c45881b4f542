"""A pose prior (an operator's "the robot is about here", RViz's initial pose): which anchors a
frame may be localized against while it holds.

An anchor is consistent with the prior when its camera centre lies within the prior's position
uncertainty plus ``radius_m``, the distance from which an anchor still shares the view of a
camera at the prior (the Mahalanobis distance under ``Σ_pos + radius_m² I`` at most
``gate_sigmas``). Orientation is not gated: an initial pose usually gives the robot's heading,
not the camera's.

The prior holds until a geometric fix (a verified absolute or relative pose) localizes a frame:
from then on the localizer tracks without it, as AMCL re-initialises once from an initial pose.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class PosePrior:
    """The camera's position in the map (3,), its (3, 3) covariance, and the gate."""

    position: np.ndarray
    position_covariance: np.ndarray
    radius_m: float
    gate_sigmas: float
    stamp_ns: int = 0

    def __post_init__(self) -> None:
        p = np.asarray(self.position, np.float64)
        cov = np.asarray(self.position_covariance, np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"prior position must be 3 finite numbers, got {p.tolist()}")
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError("prior position covariance must be a finite (3, 3) matrix")
        if np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) < -1e-12):
            raise ValueError("prior position covariance is not positive semi-definite")
        if self.radius_m <= 0 or self.gate_sigmas <= 0:
            raise ValueError("prior radius_m and gate_sigmas must be positive")

    def distances(self, positions: np.ndarray) -> np.ndarray:
        """(N,) Mahalanobis distances of camera centres (N, 3) from the prior (in gate units
        of ``Σ_pos + radius_m² I``)."""
        d = np.asarray(positions, np.float64).reshape(-1, 3) - self.position
        cov = self.position_covariance + self.radius_m**2 * np.eye(3)
        return np.sqrt(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d))

    def consistent(self, positions: np.ndarray) -> np.ndarray:
        """(N,) bool: which camera centres lie within the gate."""
        return self.distances(positions) <= self.gate_sigmas
