"""bags.uncertainty: stated σ against the error, on constructed poses whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from relformer_ros.bags.trajectory import Trajectory
from relformer_ros.bags.uncertainty import (
    CALIBRATED_MEDIAN_D2,
    metrics_by_method,
    pose_uncertainty,
    score_covariances,
    spearman,
    uncertainty_metrics,
)
from relformer_ros.geometry.rotations import axis_angle_to_matrix


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.asarray(axis_angle_to_matrix(rng.normal(size=(n, 3))), dtype=np.float64)
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


def _random_cov(rng: np.random.Generator, scale_p: float, scale_r: float) -> np.ndarray:
    A = rng.normal(size=(6, 6))
    C = A @ A.T / 6 + 0.1 * np.eye(6)
    D = np.diag([scale_p] * 3 + [scale_r] * 3)
    return D @ C @ D


def _perturbed(truth: np.ndarray, e: np.ndarray) -> np.ndarray:
    """truth moved by e = (δp, δr): p + δp, R = exp([δr]) R_true (the message's convention)."""
    est = truth.copy()
    est[:, :3, 3] += e[:, :3]
    est[:, :3, :3] = np.asarray(axis_angle_to_matrix(e[:, 3:]), dtype=np.float64) @ truth[:, :3, :3]
    return est


def test_errors_drawn_from_the_stated_covariance_are_covered_95_percent():
    rng = np.random.default_rng(0)
    n = 4000
    truth = _poses(rng, n)
    covs = np.stack([_random_cov(rng, 0.1, 0.02) for _ in range(n)])
    e = np.stack([rng.multivariate_normal(np.zeros(6), c) for c in covs])
    u = pose_uncertainty(_perturbed(truth, e), covs, truth)
    m = uncertainty_metrics(u)
    assert m.coverage == pytest.approx(0.95, abs=0.012)
    assert m.coverage_position == pytest.approx(0.95, abs=0.012)
    assert m.coverage_rotation == pytest.approx(0.95, abs=0.012)
    assert m.beyond <= 1  # P(χ₃ > 5) ≈ 1.5e-5 for each of the two blocks
    # Mahalanobis² of the 6-vector has the χ²₆ mean
    assert np.mean(u.mahalanobis**2) == pytest.approx(6.0, rel=0.05)


def test_sigma_is_rms_of_the_axis_sigmas_and_errors_are_exact():
    truth = np.eye(4)[None]
    cov = np.diag([0.01, 0.04, 0.09, *np.radians([1.0, 2.0, 2.0]) ** 2])[None]
    e = np.array([[0.3, 0.4, 0.0, 0.0, 0.0, np.radians(10.0)]])
    u = pose_uncertainty(_perturbed(truth, e), cov, truth)
    assert u.position_sigma_m[0] == pytest.approx(np.sqrt((0.01 + 0.04 + 0.09) / 3))
    assert u.rotation_sigma_deg[0] == pytest.approx(np.sqrt((1 + 4 + 4) / 3))
    assert u.position_error_m[0] == pytest.approx(0.5)
    assert u.rotation_error_deg[0] == pytest.approx(10.0)
    assert u.position_mahalanobis[0] == pytest.approx(np.hypot(3.0, 2.0))
    assert u.rotation_mahalanobis[0] == pytest.approx(5.0)  # 10° about z, σ_z = 2°
    assert u.mahalanobis[0] == pytest.approx(np.sqrt(13.0 + 25.0))


def test_rotation_error_is_about_the_map_axes():
    """δ about the map's axes, not the camera's: a camera turned 90° about x, perturbed about
    the map's z, is 5σ off under a covariance tight about map z only."""
    truth = np.eye(4)[None].copy()
    truth[0, :3, :3] = np.asarray(axis_angle_to_matrix(np.array([np.pi / 2, 0, 0])))
    small, big = np.radians(1.0) ** 2, np.radians(50.0) ** 2
    cov = np.diag([1.0, 1.0, 1.0, big, big, small])[None]
    e = np.array([[0, 0, 0, 0, 0, np.radians(5.0)]])
    u = pose_uncertainty(_perturbed(truth, e), cov, truth)
    assert u.rotation_mahalanobis[0] == pytest.approx(5.0, rel=1e-6)


def test_spearman_of_a_monotone_relation_is_one_and_ties_are_ranked():
    x = np.arange(10.0)
    assert spearman(x, np.exp(x)) == pytest.approx(1.0)
    assert spearman(x, -(x**3)) == pytest.approx(-1.0)
    assert spearman([1, 2, 2, 3], [1, 2, 2, 3]) == pytest.approx(1.0)
    assert spearman([1, 2], [1, 2]) is None
    assert spearman([1, 1, 1], [1, 2, 3]) is None


def test_sigma_that_tracks_the_error_has_spearman_one():
    rng = np.random.default_rng(1)
    n = 50
    truth = _poses(rng, n)
    scale = np.linspace(0.01, 1.0, n)
    covs = np.stack([np.diag([s**2] * 3 + [(0.1 * s) ** 2] * 3) for s in scale])
    e = np.concatenate([scale[:, None] * [1.0, 0, 0], 0.1 * scale[:, None] * [0, 1.0, 0]], 1)
    m = uncertainty_metrics(pose_uncertainty(_perturbed(truth, e), covs, truth))
    assert m.spearman_position == pytest.approx(1.0)
    assert m.spearman_rotation == pytest.approx(1.0)
    # constant σ: no correlation to speak of
    flat = np.stack([np.diag([0.3**2] * 3 + [0.03**2] * 3)] * n)
    assert (
        uncertainty_metrics(pose_uncertainty(_perturbed(truth, e), flat, truth)).spearman_position
        is None
    )


def test_a_planted_10_sigma_outlier_is_counted_per_method():
    rng = np.random.default_rng(2)
    n = 30
    truth = _poses(rng, n)
    cov = np.diag([0.01] * 3 + [1e-4] * 3)
    covs = np.stack([cov] * n)
    e = rng.normal(size=(n, 6)) * np.sqrt(np.diag(cov)) * 0.5
    e[7, :3] = [1.0, 0.0, 0.0]  # 10σ in position
    e[12, 3:] = [0.0, 0.12, 0.0]  # 12σ in rotation
    methods = ["absolute"] * 10 + ["relformer"] * 10 + ["relative"] * 10
    by = metrics_by_method(pose_uncertainty(_perturbed(truth, e), covs, truth), methods)
    assert by["all"].beyond == 2
    assert by["absolute"].beyond == 1 and by["relformer"].beyond == 1
    assert by["geometric"].beyond == 1 and by["geometric"].count == 20
    assert by["relative"].beyond == 0
    assert by["all"].max_position_mahalanobis == pytest.approx(10.0, rel=0.05)
    d = by["all"].to_dict()
    assert d["beyond"] == 2 and "beyond 5σ: 2 of 30" in by["all"].line()


def test_singular_covariance_is_infinitely_far_outside_its_support():
    truth = np.eye(4)[None]
    cov = np.diag([0.0, 1.0, 1.0, 1.0, 1.0, 1.0])[None]
    u = pose_uncertainty(_perturbed(truth, np.array([[0.1, 0, 0, 0, 0, 0]])), cov, truth)
    assert np.isinf(u.position_mahalanobis[0])
    assert uncertainty_metrics(u).beyond == 1
    assert uncertainty_metrics(u).to_dict()["max_position_mahalanobis"] == "inf"


def test_score_covariances_matches_by_stamp_and_skips_poses_without_one():
    rng = np.random.default_rng(3)
    truth = _poses(rng, 5)
    gt = Trajectory(np.arange(5) * 100, truth)
    est = Trajectory(np.array([100, 200, 300, 400]), truth[1:] + 0.0)
    est.world_from_cam[1, 0, 3] += 0.5  # stamp 200: 5σ·... off in x
    covs = {100: np.eye(6) * 0.01, 200: np.eye(6) * 0.0025, 400: np.eye(6)}
    u, by = score_covariances(est, covs, gt, methods={100: "absolute", 200: "relformer"})
    assert len(u) == 3  # 300 has no covariance
    assert u.stamps_ns.tolist() == [100, 200, 400]  # which pose each entry is
    assert u.position_mahalanobis[1] == pytest.approx(10.0)
    assert by["all"].beyond == 1 and by["relformer"].beyond == 1
    assert by["unknown"].count == 1  # stamp 400 has no method


def test_the_median_d2_tells_a_calibrated_covariance_from_one_four_times_too_wide():
    rng = np.random.default_rng(5)
    n = 4000
    truth = _poses(rng, n)
    cov = np.diag([0.01] * 3 + [1e-4] * 3)
    e = rng.normal(size=(n, 6)) * np.sqrt(np.diag(cov))
    est = _perturbed(truth, e)
    honest = uncertainty_metrics(pose_uncertainty(est, np.stack([cov] * n), truth))
    wide = uncertainty_metrics(pose_uncertainty(est, np.stack([4 * cov] * n), truth))
    assert honest.median_d2 == pytest.approx(CALIBRATED_MEDIAN_D2, rel=0.05)
    assert wide.median_d2 == pytest.approx(CALIBRATED_MEDIAN_D2 / 4, rel=0.05)
    assert f"median d² {wide.median_d2:.2f} (5.35 if calibrated)" in wide.line()
    # both hold the truth in the 95 % ellipsoid: coverage alone cannot tell them apart
    assert honest.coverage == pytest.approx(0.95, abs=0.02) and wide.coverage > 0.99
