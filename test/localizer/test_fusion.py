"""Fusion: robust candidates, ray intersection vs composition, covariance honesty."""

from __future__ import annotations

import numpy as np
import pytest

from relformer_ros.config import ConfigError
from relformer_ros.geometry.poses import invert, make_pose, relative_pose
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.localizer.fusion import (
    SIMILARITY_FACTOR_RANGE,
    FusionConfig,
    FusionError,
    candidate_poses,
    fuse,
    similarity_factor,
)


def _look_at(eye, target):
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), np.asarray(eye, float))


def _surrounding(n=4, radius=1.5):
    query = _look_at(np.array([0.0, 0.0, 1.5]), [3.0, 0.0, 1.5])
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    anchors = np.stack([_look_at(np.array([radius * np.cos(a), radius * np.sin(a), 1.5]),
                                 [3.0, 0.0, 1.5]) for a in angles])  # fmt: skip
    return query, anchors


def test_exact_predictions_give_the_exact_pose_by_both_methods():
    query, anchors = _surrounding()
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    for mode in ("mean", "rays"):
        fused = fuse(anchors, R, t, "reference", cfg=FusionConfig(mode=mode))
        np.testing.assert_allclose(fused.world_from_cam, query, atol=1e-9)
        assert fused.position_method == mode and fused.inliers.all()


def test_ray_intersection_beats_composition_when_scale_is_wrong():
    # the model gets directions right but the translation length wrong (the hard part)
    rng = np.random.default_rng(0)
    query, anchors = _surrounding(n=5)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    scale = rng.uniform(0.5, 1.6, size=(len(anchors), 1))
    t_bad = np.asarray(t) * scale
    mean = fuse(anchors, R, t_bad, "reference", cfg=FusionConfig(mode="mean", position_inlier_m=5))
    rays = fuse(anchors, R, t_bad, "reference", cfg=FusionConfig(mode="auto"))
    assert rays.position_method == "rays"
    err_mean = np.linalg.norm(mean.world_from_cam[:3, 3] - query[:3, 3])
    err_rays = np.linalg.norm(rays.world_from_cam[:3, 3] - query[:3, 3])
    assert err_rays < 1e-6 < err_mean


def test_collinear_anchors_fall_back_to_the_mean():
    query = _look_at(np.array([0.0, 0.0, 1.5]), [3.0, 0.0, 1.5])
    anchors = np.stack([_look_at(np.array([-d, 0.0, 1.5]), [3.0, 0.0, 1.5]) for d in (1, 2, 3)])
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    fused = fuse(anchors, R, t, "reference", cfg=FusionConfig(mode="auto"))
    assert fused.position_method == "mean" and fused.ray_condition > 50
    with pytest.raises(FusionError, match="ill-conditioned"):
        fuse(anchors, R, t, "reference", cfg=FusionConfig(mode="rays"))


def test_an_outlier_is_rejected_and_disagreement_is_reported():
    query, anchors = _surrounding(n=4)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    R, t = np.array(R), np.array(t)
    R[0] = axis_angle_to_matrix(np.array([0, 0, 1.2])) @ R[0]
    fused = fuse(anchors, R, t, "reference", cfg=FusionConfig(mode="mean"))
    assert fused.inliers.tolist() == [False, True, True, True]
    np.testing.assert_allclose(fused.world_from_cam, query, atol=1e-9)
    for i in (1, 2):
        R[i] = axis_angle_to_matrix(np.array([0, (-1) ** i * 1.0, 0])) @ R[i]
    with pytest.raises(FusionError, match="disagree"):
        fuse(anchors, R, t, "reference")


def test_covariance_grows_with_candidate_spread_and_never_below_model_error():
    query, anchors = _surrounding(n=4)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    cfg = FusionConfig(mode="mean")
    tight = fuse(anchors, R, t, "reference", cfg=cfg)
    noisy_t = np.asarray(t) + np.random.default_rng(1).normal(0, 0.15, np.shape(t))
    loose = fuse(anchors, R, noisy_t, "reference", cfg=cfg)
    model_var = cfg.model_position_sigma_m**2
    assert np.all(np.diag(tight.covariance)[:3] >= model_var)
    assert np.trace(loose.covariance[:3, :3]) > np.trace(tight.covariance[:3, :3])
    assert np.allclose(tight.covariance, tight.covariance.T)
    single = fuse(anchors[:1], np.asarray(R)[:1], np.asarray(t)[:1], "reference")
    assert single.position_method == "single"
    assert np.all(np.linalg.eigvalsh(single.covariance) > 0)


def test_candidate_poses_compose_anchor_and_relative_pose():
    query, anchors = _surrounding(n=3)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="world")
    np.testing.assert_allclose(
        candidate_poses(anchors, R, t, "world"), np.broadcast_to(query, anchors.shape), atol=1e-9
    )
    assert np.allclose(invert(invert(query)), query)


def test_fusion_config_rejects_an_unknown_mode():
    with pytest.raises(ConfigError, match=r"fusion\.mode must be .* got 'median'"):
        FusionConfig(mode="median")


def test_the_default_fusion_is_the_robust_mean_even_when_rays_are_well_conditioned():
    query, anchors = _surrounding(n=4)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    assert fuse(anchors, R, t, "reference").position_method == "mean"
    assert fuse(anchors, R, t, "reference", cfg=FusionConfig(mode="auto")).position_method == "rays"


def test_sigma_grows_as_retrieval_similarity_falls_within_its_bounds():
    """The model's σ is scaled by exp(gain (reference − mean similarity)), clipped; the
    prior gates keep the unscaled covariance."""
    query, anchors = _surrounding(n=3)
    R, t = relative_pose(anchors, np.broadcast_to(query, anchors.shape), frame="reference")
    cfg = FusionConfig(mode="mean", similarity_gain=6.0, similarity_reference=0.88)
    plain = fuse(anchors, R, t, "reference", cfg=cfg)
    assert plain.sigma_factor == 1.0 and plain.gate_covariance is plain.covariance
    trace = {}
    for s in (0.98, 0.88, 0.8, 0.7, 0.3):
        f = fuse(anchors, R, t, "reference", cfg=cfg, similarities=np.full(3, s))
        trace[s] = np.trace(f.covariance[:3, :3])
        expected = np.clip(np.exp(6.0 * (0.88 - s)), *SIMILARITY_FACTOR_RANGE)
        assert f.sigma_factor == pytest.approx(expected)
        np.testing.assert_allclose(f.gate_covariance, plain.covariance)
        sigma_p = np.sqrt(
            f.covariance[0, 0] - plain.covariance[0, 0] + cfg.model_position_sigma_m**2
        )
        assert sigma_p == pytest.approx(expected * cfg.model_position_sigma_m)
    assert trace[0.98] < trace[0.88] < trace[0.8] < trace[0.7] <= trace[0.3]
    assert similarity_factor(np.full(3, 0.3), cfg) == SIMILARITY_FACTOR_RANGE[1]
    assert similarity_factor(np.full(3, 0.5), FusionConfig(similarity_gain=0.0)) == 1.0
