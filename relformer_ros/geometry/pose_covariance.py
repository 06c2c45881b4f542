"""Covariance of a camera pose refined on 2D–3D correspondences (Gauss–Newton information).

The pose is perturbed as the localizer reports it (ROS order): the camera centre moves by
δp in the world frame and the rotation turns by small angles δr about the world axes,
``R = exp([δr]) R₀``. The covariance is ``σ² (JᵀJ)⁻¹`` with J the (2N, 6) Jacobian of the
reprojection residuals and σ² their variance (sum of squares over 2N − 6 degrees of freedom),
so a fit whose residuals are larger reports a larger uncertainty.
"""

from __future__ import annotations

import numpy as np

from relformer_ros.geometry.epipolar import skew

_STEP = 1e-6


def _rodrigues(v: np.ndarray) -> np.ndarray:
    """(3, 3) exp([v]) (numpy; called 12 times per covariance, so no torch round trip)."""
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def _residuals(
    K: np.ndarray, R: np.ndarray, c: np.ndarray, uv: np.ndarray, X: np.ndarray
) -> np.ndarray:
    cam = (X - c) @ R  # rows: R^T (X - c)
    x = cam @ K.T
    return (x[:, :2] / x[:, 2:3] - uv).reshape(-1)


def reprojection_jacobian(
    K: np.ndarray, world_from_cam: np.ndarray, uv: np.ndarray, X: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(residuals (2N,), Jacobian (2N, 6)) at ``world_from_cam`` by central differences."""
    R0, c0 = world_from_cam[:3, :3], world_from_cam[:3, 3]
    r0 = _residuals(K, R0, c0, uv, X)
    J = np.empty((r0.size, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = _STEP
        cols = []
        for s in (1.0, -1.0):
            R = _rodrigues(s * d[3:]) @ R0
            cols.append(_residuals(K, R, c0 + s * d[:3], uv, X))
        J[:, j] = (cols[0] - cols[1]) / (2 * _STEP)
    return r0, J


def absolute_pose_covariance(
    K: np.ndarray,
    world_from_cam: np.ndarray,
    uv: np.ndarray,
    X: np.ndarray,
    min_sigma_px: float = 0.0,
    point_sigma_m: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """(6, 6) covariance (x, y, z, rot_x, rot_y, rot_z about the world axes) and the residual
    RMS in pixels.

    Args:
        K: (3, 3) camera matrix; uv (N, 2) inlier pixels; X (N, 3) their world points; N >= 4.
        min_sigma_px: smallest pixel σ used (a near-perfect fit must not claim zero error).
        point_sigma_m: (N,) 1σ of each world point (metres, isotropic). Each residual then has
            variance ``σ_px² + (f / z)² σ_X²`` (z its depth in the camera) and the covariance is
            the weighted information's inverse, scaled up (never down) by χ² / dof.
    Returns:
        inf on the diagonal when the information matrix is singular (a degenerate fit).
    """
    uv = np.asarray(uv, dtype=np.float64)
    X = np.asarray(X, dtype=np.float64)
    n = len(uv)
    if n < 4:
        raise ValueError(f"a pose covariance needs at least 4 correspondences, got {n}")
    pose = np.asarray(world_from_cam, dtype=np.float64)
    r, J = reprojection_jacobian(K, pose, uv, X)
    rms = float(np.sqrt(np.mean(r**2) * 2))  # per point (2D distance)
    dof = max(2 * n - 6, 1)
    if point_sigma_m is None:
        var = np.full(2 * n, max(float(r @ r) / dof, min_sigma_px**2))
        scale = 1.0
    else:
        depth = np.maximum((X - pose[:3, 3]) @ pose[:3, 2], 1e-9)
        f = 0.5 * (K[0, 0] + K[1, 1])
        per_point = min_sigma_px**2 + (f * np.asarray(point_sigma_m, np.float64) / depth) ** 2
        var = np.repeat(per_point, 2)
        scale = max(1.0, float(np.sum(r**2 / var)) / dof)
    info = J.T @ (J / var[:, None])
    try:
        cov = scale * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.diag(np.full(6, np.inf)), rms
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        return np.diag(np.full(6, np.inf)), rms
    return 0.5 * (cov + cov.T), rms


def attached_body_covariance(
    covariance: np.ndarray, world_from_cam: np.ndarray, cam_from_body: np.ndarray
) -> np.ndarray:
    """The (6, 6) covariance of a body rigidly attached to the camera (the robot's base),
    from the camera's, both in the convention above (world-frame δp, δr).

    The body turns with the camera (same δr) and its origin swings on the lever arm
    ``a = p_body − p_cam``: ``δp_body = δp − [a]× δr``, so ``Σ_body = J Σ Jᵀ`` with
    ``J = [[I, −[a]×], [0, I]]``.
    """
    cov = np.asarray(covariance, np.float64)
    world_from_body = np.asarray(world_from_cam, np.float64) @ np.asarray(cam_from_body)
    a = world_from_body[:3, 3] - np.asarray(world_from_cam, np.float64)[:3, 3]
    J = np.eye(6)
    J[:3, 3:] = -skew(a)
    out = J @ cov @ J.T
    return 0.5 * (out + out.T)
