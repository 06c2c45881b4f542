"""The hybrid's fallback to Relformer: a wider covariance after a failed geometric stage, and
the gross-error gate when a self-consistent geometric pose contradicts the prior."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from relformer_ros.geometry.poses import make_pose
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.localizer.fallback import disagreement, fallback_covariance
from relformer_ros.localizer.fusion import FusedPose
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.stage import GeometricFailure


def _fused(sigma_p=0.6, sigma_r_deg=8.0) -> FusedPose:
    cov = np.diag([sigma_p**2] * 3 + [np.radians(sigma_r_deg) ** 2] * 3)
    pose = make_pose(np.eye(3), np.array([1.0, 2.0, 0.5]))
    return FusedPose(pose, cov, pose[None], np.ones(1, bool), "single", None, 0.0, 0.0)


def _mahalanobis(cov: np.ndarray, d: np.ndarray) -> float:
    return float(np.sqrt(d @ np.linalg.solve(cov, d)))


def test_without_the_geometric_stage_the_covariance_is_fusions():
    fused = _fused()
    assert fallback_covariance(fused, None, GeometryConfig()) is fused.covariance


def test_a_failed_geometric_stage_widens_the_covariance_by_the_fallback_scale():
    fused = _fused()
    failure = GeometricFailure("absolute: 8 inliers < 20", 8, 40)
    for scale in (1.0, 4.0, 9.0):
        cov = fallback_covariance(fused, failure, GeometryConfig(fallback_covariance_scale=scale))
        np.testing.assert_allclose(cov, fused.covariance * scale)


def test_the_gate_refuses_a_planted_gross_disagreement():
    """Geometry verified a pose 2 m and 90° from the prior (~3σ / ~11σ of a 0.6 m / 8° prior)."""
    fused = _fused()
    other = make_pose(
        np.asarray(axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))),
        fused.world_from_cam[:3, 3] + [2.0, 0.0, 0.0],
    )
    failure = GeometricFailure(
        "absolute: 90.0° from the Relformer prior (> 6.0 σ = 48.0°)", 300, 400, other
    )
    why = fallback_covariance(fused, failure, GeometryConfig(conflict="refuse"))
    assert isinstance(why, str)
    assert why.startswith("geometry and Relformer disagree") and "90.0° from the Relformer" in why


def test_inflating_covers_the_disagreement_and_grows_with_it():
    fused = _fused()
    cfg = GeometryConfig(conflict="inflate", fallback_covariance_scale=4.0)
    traces = []
    for angle_deg, shift_m in ((10.0, 0.3), (45.0, 1.0), (120.0, 3.0)):
        other = make_pose(
            np.asarray(axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(angle_deg)]))),
            fused.world_from_cam[:3, 3] + [shift_m, 0.0, 0.0],
        )
        cov = fallback_covariance(fused, GeometricFailure("…", 300, 400, other), cfg)
        d = np.array([shift_m, 0.0, 0.0, 0.0, 0.0, np.radians(angle_deg)])
        assert _mahalanobis(cov, d) <= 1.0 + 1e-9  # the other pose is inside 1σ
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        traces.append(np.trace(cov))
    assert traces[0] < traces[1] < traces[2]


def test_disagreement_is_the_outer_product_of_the_pose_difference():
    a = _fused().world_from_cam
    b = make_pose(
        np.asarray(axis_angle_to_matrix(np.array([0.1, 0.0, 0.0]))), a[:3, 3] + [0, 0.5, 0]
    )
    np.testing.assert_allclose(
        disagreement(a, b), np.outer(*[np.array([0, 0.5, 0, 0.1, 0, 0])] * 2), atol=1e-12
    )


def test_the_conflict_setting_is_checked():
    with pytest.raises(Exception, match="conflict"):
        dataclasses.replace(GeometryConfig(), conflict="ignore")
