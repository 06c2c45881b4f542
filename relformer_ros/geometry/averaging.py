"""Fusing a few pose candidates: rotation and position means (plain and robust), ray intersection.

These run at inference time on a handful of candidates (one per retrieved anchor), so they are
numpy only: tensors are accepted (detached, moved to the CPU) and results are numpy arrays.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from relformer_ros.geometry._dispatch import as_numpy
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.geometry.rotations import project_to_so3


def _check_stack(x: object, name: str, tail: tuple[int, ...]) -> np.ndarray:
    x = as_numpy(x, name)
    if x.ndim != 1 + len(tail) or x.shape[1:] != tail or x.shape[0] == 0:
        dims = ", ".join(str(d) for d in tail)
        raise ValueError(f"{name} must have shape (N, {dims}) with N >= 1, got {x.shape}")
    return x


def _check_weights(weights: object, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    w = as_numpy(weights, "weights")
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {w.shape}")
    if (w < 0).any() or w.sum() <= 0:
        raise ValueError("weights must be non-negative with a positive sum")
    return w


def _inlier_weights(w: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    # All-zero-weight inliers would leave the mean undefined; treat them equally instead.
    w_in = w[inliers]
    return w_in if w_in.sum() > 0 else np.ones_like(w_in)


def _ensure_one(inliers: np.ndarray, distances: np.ndarray) -> np.ndarray:
    if not inliers.any():
        inliers = inliers.copy()
        inliers[np.argmin(distances)] = True
    return inliers


def chordal_mean_rotation(Rs: object, weights: object = None) -> np.ndarray:
    """L2 chordal mean of rotations: the rotation nearest (Frobenius) to ``sum_i w_i R_i``.

    Args:
        Rs: (N, 3, 3) rotations, N >= 1.
        weights: (N,) non-negative with a positive sum; uniform if None.

    Returns:
        (3, 3) rotation.
    """
    Rs = _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, len(Rs))
    return project_to_so3(np.einsum("n,nij->ij", w.astype(Rs.dtype), Rs))


def robust_mean_rotation(
    Rs: object, weights: object = None, threshold_deg: float = 15.0, max_iter: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Chordal mean of the rotations within ``threshold_deg`` of the estimate, iterated.

    Starts from the weighted medoid (the candidate with the smallest weighted sum of geodesic
    distances to all others), so a minority of outliers cannot capture the estimate, then
    alternates inlier selection and `chordal_mean_rotation` until the inlier set is stable.

    Args:
        Rs: (N, 3, 3) rotations; weights: (N,) as in `chordal_mean_rotation`.
        threshold_deg: inlier threshold on the geodesic distance to the estimate.
        max_iter: maximum number of re-estimations.

    Returns:
        (3, 3) rotation and (N,) bool inlier mask (at least one inlier), consistent with each
        other: the rotation is the mean of the returned inliers.
    """
    Rs = _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, len(Rs))
    pairwise = rotation_error_deg(Rs[:, None], Rs[None, :])
    estimate = Rs[np.argmin(pairwise @ w)]
    inliers = np.zeros(len(Rs), dtype=bool)
    for _ in range(max(1, max_iter)):
        distances = rotation_error_deg(Rs, estimate)
        new = _ensure_one(distances <= threshold_deg, distances)
        if np.array_equal(new, inliers):
            break
        inliers = new
        estimate = chordal_mean_rotation(Rs[inliers], _inlier_weights(w, inliers))
    return estimate, inliers


def _geometric_median(ts: np.ndarray, w: np.ndarray, iters: int = 100) -> np.ndarray:
    # Weiszfeld; the geometric median tolerates up to half the (weighted) points being outliers.
    point = np.average(ts, axis=0, weights=w)
    scale = max(float(np.abs(ts).max()), 1.0)
    for _ in range(iters):
        distances = np.maximum(np.linalg.norm(ts - point, axis=1), 1e-12 * scale)
        coeff = w / distances
        new = coeff @ ts / coeff.sum()
        if np.linalg.norm(new - point) <= 1e-10 * scale:
            return new
        point = new
    return point


def robust_mean_position(
    ts: object, weights: object = None, threshold_m: float = 0.5, max_iter: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean of the positions within ``threshold_m`` of the estimate, iterated.

    Starts from the weighted geometric median, then alternates inlier selection and weighted
    mean until the inlier set is stable.

    Args:
        ts: (N, 3) positions, N >= 1; weights: (N,) non-negative with a positive sum.
        threshold_m: inlier threshold on the distance to the estimate, metres.
        max_iter: maximum number of re-estimations.

    Returns:
        (3,) position and (N,) bool inlier mask (at least one inlier); the position is the
        weighted mean of the returned inliers.
    """
    ts = _check_stack(ts, "ts", (3,))
    w = _check_weights(weights, len(ts))
    estimate = _geometric_median(ts, w)
    inliers = np.zeros(len(ts), dtype=bool)
    for _ in range(max(1, max_iter)):
        distances = np.linalg.norm(ts - estimate, axis=1)
        new = _ensure_one(distances <= threshold_m, distances)
        if np.array_equal(new, inliers):
            break
        inliers = new
        estimate = np.average(ts[inliers], axis=0, weights=_inlier_weights(w, inliers))
    return estimate.astype(ts.dtype), inliers


@dataclass(frozen=True)
class RayIntersection:
    """Least-squares ray intersection; unpacks as ``point, condition = intersect_rays(...)``.

    Attributes:
        point: (3,) point minimising the weighted sum of squared distances to the lines.
        condition: largest over smallest eigenvalue of ``sum_i w_i (I - d_i d_iᵀ)``; inf when
            the rays are (numerically) parallel or fewer than two are non-parallel.
        residuals: (N,) distance of ``point`` from each line.
    """

    point: np.ndarray
    condition: float
    residuals: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray | float]:
        # Lets callers that expect the (point, condition) pair unpack it.
        return iter((self.point, self.condition))


def intersect_rays(origins: object, directions: object, weights: object = None) -> RayIntersection:
    """Point closest to the lines ``o_i + s d_i`` (s unrestricted), weighted least squares.

    Solves ``sum_i w_i (I - d_i d_iᵀ) p = sum_i w_i (I - d_i d_iᵀ) o_i`` with unit ``d_i``.
    When ill-conditioned (``condition`` inf) the minimum-norm least-squares solution is returned;
    callers should refuse it above a condition threshold of their choice.

    Args:
        origins: (N, 3); directions: (N, 3), non-zero, any length; weights: (N,) non-negative.

    Returns:
        `RayIntersection` (point, condition, residuals).
    """
    origins = _check_stack(origins, "origins", (3,))
    directions = _check_stack(directions, "directions", (3,))
    if directions.shape != origins.shape:
        raise ValueError(
            f"origins and directions must have the same shape, got {origins.shape} "
            f"and {directions.shape}"
        )
    w = _check_weights(weights, len(origins))
    lengths = np.linalg.norm(directions, axis=1, keepdims=True)
    if (lengths == 0).any():
        raise ValueError("directions must be non-zero")
    d = directions / lengths
    projectors = np.eye(3) - d[:, :, None] * d[:, None, :]  # (N, 3, 3), onto each ray's normal
    A = np.einsum("n,nij->ij", w, projectors)
    b = np.einsum("n,nij,nj->i", w, projectors, origins)
    eigenvalues = np.linalg.eigvalsh(A)
    tolerance = 1e-12 * max(eigenvalues[-1], np.finfo(float).tiny)
    condition = (
        float(eigenvalues[-1] / eigenvalues[0]) if eigenvalues[0] > tolerance else float("inf")
    )
    point = np.linalg.lstsq(A, b, rcond=None)[0]
    residuals = np.linalg.norm(np.einsum("nij,nj->ni", projectors, point - origins), axis=1)
    return RayIntersection(point.astype(origins.dtype), condition, residuals)
