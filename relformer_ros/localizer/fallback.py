"""Relformer's pose when the geometric stage does not verify: its covariance, or the gate.

The hybrid falls back to Relformer's fused pose on the frames where geometry failed, and those
are the hard frames: on the calibration scenes (synthetic 2000–2003) Relformer's error there
was 2.5× (position) and 3.3× (rotation) its error on the other frames, so its covariance is
scaled by ``GeometryConfig.fallback_covariance_scale``. When the geometric stage found a pose
that verified on its own evidence and failed only the agreement with Relformer's prior, one of
the two is grossly wrong and nothing says which: the gross-error gate either refuses the frame
or widens the covariance by the disagreement (``GeometryConfig.conflict``).
"""

from __future__ import annotations

import numpy as np

from relformer_ros.geometry.rotations import matrix_to_axis_angle
from relformer_ros.localizer.fusion import FusedPose
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.stage import GeometricFailure


def disagreement(world_from_cam: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(6, 6) outer product of the difference of two (4, 4) poses in the covariance's convention
    (centre difference in the map, rotation about the map axes): added to a covariance of
    ``world_from_cam``, it puts ``other`` at Mahalanobis distance <= 1."""
    dp = other[:3, 3] - world_from_cam[:3, 3]
    dr = np.asarray(matrix_to_axis_angle(other[:3, :3] @ world_from_cam[:3, :3].T), np.float64)
    d = np.concatenate([dp, dr])
    return np.outer(d, d)


def fallback_covariance(
    fused: FusedPose, geometric: GeometricFailure | None, cfg: GeometryConfig
) -> np.ndarray | str:
    """The covariance to publish Relformer's pose with, or why it is not published.

    geometric: the geometric stage's failure (None: it did not run, the covariance is fusion's).
    """
    if geometric is None:
        return fused.covariance
    conflicting = geometric.conflicting_pose
    if conflicting is not None and cfg.conflict == "refuse":
        return f"geometry and Relformer disagree (geometry: {geometric.reason})"
    covariance = fused.covariance * cfg.fallback_covariance_scale
    if conflicting is not None:
        covariance = covariance + disagreement(fused.world_from_cam, conflicting)
    return covariance
