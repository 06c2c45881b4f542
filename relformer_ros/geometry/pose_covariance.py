"""Covariance of a camera pose refined on 2D–3D correspondences (Gauss–Newton information).

The pose is perturbed as the localizer reports it (ROS order): the camera centre moves by
δp in the world frame and the rotation turns by small angles δr about the world axes,
``R = exp([δr]) R₀``. The covariance is ``σ² (JᵀJ)⁻¹`` with J the (2N, 6) Jacobian of the
reprojection residuals and σ² their variance (sum of squares over 2N − 6 degrees of freedom),
so a fit whose residuals are larger reports a larger uncertainty.

A point that pins the pose by itself (its leverage, the share of the six degrees of freedom its
two residuals determine, near its maximum of 2) cannot be checked by the others: the fit bends
until it reprojects well, right or wrong. ``max_leverage`` leaves such points' information out,
so that one wrong map point near the camera cannot make the stated σ arbitrarily small.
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
    max_leverage: float = 0.0,
) -> tuple[np.ndarray, float]:
    """(6, 6) covariance (x, y, z, rot_x, rot_y, rot_z about the world axes) and the residual
    RMS in pixels.

    Args:
        K: (3, 3) camera matrix; uv (N, 2) inlier pixels; X (N, 3) their world points; N >= 4.
        min_sigma_px: smallest pixel σ used (a near-perfect fit must not claim zero error).
        point_sigma_m: (N,) 1σ of each world point (metres, isotropic). Each residual then has
            variance ``σ_px² + (f / z)² σ_X²`` (z its depth in the camera) and the covariance is
            the weighted information's inverse, scaled up (never down) by χ² / dof.
        max_leverage: the information of points whose leverage exceeds this (0–2) is left out,
            again after each removal (0: off); see the module's docstring.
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
    try:
        if max_leverage > 0:  # whitened: each row's residual has unit variance
            info = unpinned_information(J / np.sqrt(var)[:, None], max_leverage)
        else:
            info = J.T @ (J / var[:, None])
        cov = scale * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.diag(np.full(6, np.inf)), rms
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        return np.diag(np.full(6, np.inf)), rms
    return 0.5 * (cov + cov.T), rms


def point_leverage(Jw: np.ndarray, info: np.ndarray) -> np.ndarray:
    """(N,) leverage of each point: the trace of its 2×2 block of the hat matrix
    ``Jw info⁻¹ Jwᵀ`` (whitened Jacobian ``Jw`` (2N, 6)); the leverages sum to 6 when ``info``
    is ``JwᵀJw``. LinAlgError when ``info`` is singular."""
    rows = np.einsum("ij,ij->i", Jw, np.linalg.solve(info, Jw.T).T)
    return rows.reshape(-1, 2).sum(axis=1)


def unpinned_information(Jw: np.ndarray, max_leverage: float) -> np.ndarray:
    """The (6, 6) information ``JwᵀJw`` without the points whose leverage exceeds
    ``max_leverage``, recomputed after each removal of the highest one (at most N passes).
    LinAlgError when what is left is singular."""
    keep = np.ones(len(Jw) // 2, dtype=bool)
    for _ in range(len(keep)):
        rows = np.repeat(keep, 2)
        info = Jw[rows].T @ Jw[rows]
        leverage = np.where(keep, 0.0, -np.inf)
        leverage[keep] = point_leverage(Jw[rows], info)
        worst = int(np.argmax(leverage))
        if leverage[worst] <= max_leverage:
            return info
        keep[worst] = False
    raise np.linalg.LinAlgError("every point pins the pose")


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
