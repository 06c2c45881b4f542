"""Fusing pose candidates: rotation and position means (plain and robust), ray intersection.

Every function takes numpy arrays or torch tensors and returns the same type (see
`numpy_or_torch`), batched over leading dimensions: ``N >= 1`` candidates sit in the dimension
before the per-candidate shape, ``Rs (..., N, 3, 3)``, ``ts / origins / directions (..., N, 3)``,
``weights (..., N)``, and all batch dimensions broadcast. All candidates of one call share one
frame (usually the world or map frame); results are expressed in that same frame.

``chordal_mean_rotation`` and ``intersect_rays`` are closed forms and differentiable in torch.
The robust means select inliers iteratively, which is discrete: they run in numpy on the CPU, one
batch element at a time, and in torch their estimate carries the gradient of the plain weighted
mean of the inliers they selected (the selection itself has none). With numpy inputs the chordal
and robust means run in numpy throughout (see `numpy_or_torch`'s ``numpy_impl``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from relformer_ros.geometry._dispatch import Array, broadcast_batch, numpy_or_torch
from relformer_ros.geometry._rotations_np import nearest_rotation
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.geometry.rotations import _project_to_so3, project_to_so3

# A solver of one batch element: (x (N, *tail), weights (N,)) -> (estimate (*tail), inliers (N,))
SolveOne = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

# -- validation -----------------------------------------------------------------------------------


def _all_finite(x: Array) -> bool:
    return bool(np.isfinite(x).all() if isinstance(x, np.ndarray) else torch.isfinite(x).all())


def _check_stack(x: Array, name: str, tail: tuple[int, ...]) -> int:
    """Validate ``x`` of shape (..., N, *tail) with N >= 1 and finite values; returns N."""
    k = len(tail)
    if x.ndim < k + 1 or tuple(x.shape[x.ndim - k :]) != tail or x.shape[-k - 1] == 0:
        dims = ", ".join(str(d) for d in tail)
        raise ValueError(
            f"{name} must have shape (..., N, {dims}) with N >= 1, got {tuple(x.shape)}"
        )
    if not _all_finite(x):
        raise ValueError(f"{name} contains non-finite values")
    return x.shape[-k - 1]


def _check_weights(weights: Array | None, like: Array, name: str, k: int) -> Array:
    """Weights (..., N) for the candidates ``like`` (..., N, *tail) (``k = len(tail)``).

    Uniform (float64) when None. Checks the shape, finiteness, signs, a positive sum
    per batch element, and that the batch dimensions broadcast with those of ``like``.
    Numpy or torch like ``like``.
    """
    n = like.shape[-k - 1]
    if weights is None:
        if isinstance(like, np.ndarray):
            return np.ones(n)
        return torch.ones(n, dtype=torch.float64, device=like.device)
    if weights.ndim < 1 or weights.shape[-1] != n:
        raise ValueError(
            f"weights must have shape (..., {n}) to match {name} {tuple(like.shape)}, "
            f"got {tuple(weights.shape)}"
        )
    if not _all_finite(weights):
        raise ValueError("weights contains non-finite values")
    if bool((weights < 0).any()) or bool((weights.sum(-1) <= 0).any()):
        raise ValueError("weights must be non-negative with a positive sum")
    broadcast_batch(**{name: (like, k + 1)}, weights=(weights, 1))
    return weights


# -- chordal mean ---------------------------------------------------------------------------------


def _chordal_mean(Rs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return _project_to_so3((w.to(Rs.dtype)[..., None, None] * Rs).sum(-3)).to(Rs.dtype)


def _chordal_mean_rotation_np(Rs: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, Rs, "Rs", 2)
    return nearest_rotation((w.astype(Rs.dtype)[..., None, None] * Rs).sum(-3))


@numpy_or_torch("Rs", "weights", keep_dtype=("weights",), numpy_impl=_chordal_mean_rotation_np)
def chordal_mean_rotation(Rs: Array, weights: Array | None = None) -> Array:
    """L2 chordal mean of rotations: the rotation nearest (Frobenius) to ``sum_i w_i R_i``.

    Minimises ``sum_i w_i |R - R_i|_F²`` over rotations R. It commutes with a fixed rotation G on
    either side: the mean of ``G R_i`` is ``G`` times the mean, that of ``R_i G`` the mean times G.

    Args:
        Rs: (..., N, 3, 3) rotations, N >= 1, all mapping into the same frame.
        weights: (..., N), non-negative with a positive sum for each batch element; uniform if
            None. Cast to ``Rs``'s dtype; batch dimensions broadcast with those of ``Rs``.

    Returns:
        (..., 3, 3) rotation, in ``Rs``'s dtype. In torch it is differentiable in ``Rs`` and
        ``weights`` wherever the nearest rotation is unique (also for N = 1 and for identical
        rotations, where autograd through an SVD would give NaN).

    Raises:
        ValueError: on a wrong shape, N = 0, non-finite values, negative weights, a zero weight
            sum, or batch dimensions that do not broadcast.
    """
    _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, Rs, "Rs", 2)
    return _chordal_mean(Rs, w)


# -- robust means (numpy, one problem at a time) --------------------------------------------------


def _inlier_weights(w: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    # All-zero-weight inliers would leave the mean undefined; treat them equally instead.
    w_in = w[inliers]
    return w_in if w_in.sum() > 0 else np.ones_like(w_in)


def _ensure_one(inliers: np.ndarray, distances: np.ndarray) -> np.ndarray:
    if not inliers.any():
        inliers = inliers.copy()
        inliers[np.argmin(distances)] = True
    return inliers


def _robust_rotation_one(
    Rs: np.ndarray, w: np.ndarray, threshold_deg: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray]:
    pairwise = rotation_error_deg(Rs[:, None], Rs[None, :])
    estimate = Rs[np.argmin(pairwise @ w)]
    inliers = np.zeros(len(Rs), dtype=bool)
    for _ in range(max(1, max_iter)):
        distances = rotation_error_deg(Rs, estimate)
        new = _ensure_one(distances <= threshold_deg, distances)
        if np.array_equal(new, inliers):
            break
        inliers = new
        w_in = _inlier_weights(w, inliers)
        estimate = project_to_so3(np.einsum("n,nij->ij", w_in.astype(Rs.dtype), Rs[inliers]))
    return estimate, inliers


# Up to this many points the Weiszfeld steps run on Python floats (~1.7 µs a step for 3 points,
# against ~12 µs for the dozen numpy calls on tiny arrays); beyond it, in numpy.
_SCALAR_MEDIAN_MAX_POINTS = 16


def _geometric_median(ts: np.ndarray, w: np.ndarray, iters: int = 100) -> np.ndarray:
    # Weiszfeld; the geometric median tolerates up to half the (weighted) points being outliers.
    # It often takes all 100 steps (a median at or near a candidate converges slowly).
    point = np.average(ts, axis=0, weights=w)
    scale = max(float(np.abs(ts).max()), 1.0)
    floor, tolerance = 1e-12 * scale, 1e-10 * scale
    steps = _weiszfeld_scalar if len(ts) <= _SCALAR_MEDIAN_MAX_POINTS else _weiszfeld_numpy
    return steps(ts, w, point, floor, tolerance, iters)


def _weiszfeld_numpy(
    ts: np.ndarray, w: np.ndarray, point: np.ndarray, floor: float, tolerance: float, iters: int
) -> np.ndarray:
    for _ in range(iters):
        distances = np.maximum(np.linalg.norm(ts - point, axis=1), floor)
        coeff = w / distances
        new = coeff @ ts / coeff.sum()
        if np.linalg.norm(new - point) <= tolerance:
            return new
        point = new
    return point


def _weiszfeld_scalar(
    ts: np.ndarray, w: np.ndarray, point: np.ndarray, floor: float, tolerance: float, iters: int
) -> np.ndarray:
    """`_weiszfeld_numpy`'s steps on Python floats (double precision whatever the dtypes)."""
    points = list(zip(ts.tolist(), w.tolist(), strict=True))
    px, py, pz = point.tolist()
    for _ in range(iters):
        total = sx = sy = sz = 0.0
        for (x, y, z), w_i in points:
            dx, dy, dz = x - px, y - py, z - pz
            c = w_i / max(math.sqrt(dx * dx + dy * dy + dz * dz), floor)
            total, sx, sy, sz = total + c, sx + c * x, sy + c * y, sz + c * z
        if total == 0.0:  # all weights underflowed: numpy's 0 / 0
            return np.full(3, np.nan, dtype=point.dtype)
        nx, ny, nz = sx / total, sy / total, sz / total
        dx, dy, dz = nx - px, ny - py, nz - pz
        px, py, pz = nx, ny, nz
        if math.sqrt(dx * dx + dy * dy + dz * dz) <= tolerance:
            break
    return np.array((px, py, pz), dtype=point.dtype)


def _robust_position_one(
    ts: np.ndarray, w: np.ndarray, threshold_m: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray]:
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


def _solve_each(
    x: np.ndarray, w: np.ndarray, k: int, solve_one: SolveOne
) -> tuple[np.ndarray, np.ndarray]:
    """``solve_one`` on every batch element of ``x`` (*batch, N, *tail) and ``w`` (*batch, N)."""
    batch, n, tail = x.shape[: x.ndim - k - 1], x.shape[-k - 1], x.shape[x.ndim - k :]
    x_flat, w_flat = x.reshape(-1, n, *tail), w.reshape(-1, n)
    estimates = np.empty((len(x_flat), *tail), dtype=x.dtype)
    inliers = np.empty((len(x_flat), n), dtype=bool)
    for i, (x_i, w_i) in enumerate(zip(x_flat, w_flat, strict=True)):
        estimates[i], inliers[i] = solve_one(x_i, w_i)
    return estimates.reshape(*batch, *tail), inliers.reshape(*batch, n)


def _robust_batched_np(
    x: np.ndarray, w: np.ndarray, k: int, solve_one: SolveOne
) -> tuple[np.ndarray, np.ndarray]:
    """`_robust_batched` for numpy inputs: the numpy estimates themselves."""
    n, tail = x.shape[-k - 1], x.shape[x.ndim - k :]
    batch = broadcast_batch(x=(x, k + 1), weights=(w, 1))
    x_b, w_b = np.broadcast_to(x, (*batch, n, *tail)), np.broadcast_to(w, (*batch, n))
    return _solve_each(x_b, w_b, k, solve_one)


def _robust_batched(
    x: torch.Tensor, w: torch.Tensor, k: int, solve_one: SolveOne, differentiable_mean
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run ``solve_one(x_b, w_b) -> (estimate, inliers)`` in numpy for every batch element.

    ``x`` is (..., N, *tail) with ``k = len(tail)``, ``w`` (..., N). The estimate keeps the exact
    numpy value; where autograd is recording it also carries the gradient of
    ``differentiable_mean(x, inlier weights)``, the estimate recomputed in torch from the
    selected inliers.
    """
    n, tail = x.shape[-k - 1], tuple(x.shape[x.ndim - k :])
    batch = broadcast_batch(x=(x, k + 1), weights=(w, 1))
    x_b, w_b = x.expand(*batch, n, *tail), w.expand(*batch, n)
    x_np, w_np = x_b.detach().cpu().numpy(), w_b.detach().cpu().numpy()
    estimates, inliers = _solve_each(x_np, w_np, k, solve_one)
    estimate = torch.from_numpy(estimates).to(x.device)
    mask = torch.from_numpy(inliers).to(x.device)
    if torch.is_grad_enabled() and (x.requires_grad or w.requires_grad):
        w_in = torch.where(mask, w_b, torch.zeros_like(w_b))
        none = (w_in.sum(-1, keepdim=True) <= 0).expand_as(w_in)
        w_in = torch.where(none, mask.to(w_in.dtype), w_in)
        recomputed = differentiable_mean(x_b, w_in)
        # Same value as the numpy estimate, gradient of the torch recomputation.
        estimate = estimate + (recomputed - recomputed.detach())
    return estimate, mask


def _weighted_mean_position(ts: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    w = w.to(ts.dtype)
    return (w[..., None] * ts).sum(-2) / w.sum(-1, keepdim=True)


def _rotation_solver(threshold_deg: float, max_iter: int) -> SolveOne:
    return lambda R, w_i: _robust_rotation_one(R, w_i, threshold_deg, max_iter)


def _position_solver(threshold_m: float, max_iter: int) -> SolveOne:
    return lambda t, w_i: _robust_position_one(t, w_i, threshold_m, max_iter)


def _robust_mean_rotation_np(
    Rs: np.ndarray,
    weights: np.ndarray | None = None,
    threshold_deg: float = 15.0,
    max_iter: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, Rs, "Rs", 2)
    return _robust_batched_np(Rs, w, 2, _rotation_solver(threshold_deg, max_iter))


def _robust_mean_position_np(
    ts: np.ndarray, weights: np.ndarray | None = None, threshold_m: float = 0.5, max_iter: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    _check_stack(ts, "ts", (3,))
    w = _check_weights(weights, ts, "ts", 1)
    return _robust_batched_np(ts, w, 1, _position_solver(threshold_m, max_iter))


@numpy_or_torch("Rs", "weights", keep_dtype=("weights",), numpy_impl=_robust_mean_rotation_np)
def robust_mean_rotation(
    Rs: Array, weights: Array | None = None, threshold_deg: float = 15.0, max_iter: int = 10
) -> tuple[Array, Array]:
    """Chordal mean of the rotations within ``threshold_deg`` of the estimate, iterated.

    Starts from the weighted medoid (the candidate with the smallest weighted sum of geodesic
    distances to all others), so a minority of outliers cannot capture the estimate, then
    alternates inlier selection and `chordal_mean_rotation` until the inlier set is stable.
    Each batch element is solved on its own, in numpy on the CPU. Like the chordal mean, it
    commutes with a fixed rotation applied on either side of every candidate.

    Args:
        Rs: (..., N, 3, 3) rotations; weights: (..., N) as in `chordal_mean_rotation`.
        threshold_deg: inlier threshold on the geodesic distance to the estimate.
        max_iter: maximum number of re-estimations.

    Returns:
        (..., 3, 3) rotation and (..., N) bool inlier mask (at least one inlier per batch
        element), consistent with each other: the rotation is the chordal mean of the returned
        inliers (their weights, or uniform if all of those are zero). In torch the rotation is
        differentiable in ``Rs`` and ``weights`` for the selected inliers; the mask is not.
    """
    _check_stack(Rs, "Rs", (3, 3))
    w = _check_weights(weights, Rs, "Rs", 2)
    return _robust_batched(Rs, w, 2, _rotation_solver(threshold_deg, max_iter), _chordal_mean)


@numpy_or_torch("ts", "weights", keep_dtype=("weights",), numpy_impl=_robust_mean_position_np)
def robust_mean_position(
    ts: Array, weights: Array | None = None, threshold_m: float = 0.5, max_iter: int = 10
) -> tuple[Array, Array]:
    """Weighted mean of the positions within ``threshold_m`` of the estimate, iterated.

    Starts from the weighted geometric median, then alternates inlier selection and weighted
    mean until the inlier set is stable. Each batch element is solved on its own, in numpy on the
    CPU.

    Args:
        ts: (..., N, 3) positions, N >= 1, all in the same frame; weights: (..., N) non-negative
            with a positive sum per batch element; batch dimensions broadcast.
        threshold_m: inlier threshold on the distance to the estimate, metres.
        max_iter: maximum number of re-estimations.

    Returns:
        (..., 3) position (in ``ts``'s dtype) and (..., N) bool inlier mask (at least one inlier
        per batch element); the position is the weighted mean of the returned inliers. In torch
        the position is differentiable in ``ts`` and ``weights`` for the selected inliers.
    """
    _check_stack(ts, "ts", (3,))
    w = _check_weights(weights, ts, "ts", 1)
    return _robust_batched(
        ts, w, 1, _position_solver(threshold_m, max_iter), _weighted_mean_position
    )


# -- ray intersection -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RayIntersection:
    """Least-squares ray intersection; unpacks as ``point, condition = intersect_rays(...)``.

    Attributes:
        point: (..., 3) point minimising the weighted sum of squared distances to the lines, in
            the frame of the origins and directions.
        condition: (...,) largest over smallest eigenvalue of ``A = sum_i w_i (I - d_i d_iᵀ)``, at
            least 1 and inf when the rays are (numerically) parallel or fewer than two
            non-parallel rays have weight. Invariant under a rigid motion of all rays. A Python
            float for an unbatched numpy call, else an array or tensor in ``point``'s dtype.
        residuals: (..., N) distance of ``point`` from each line.
    """

    point: Array
    condition: float | Array
    residuals: Array

    def __iter__(self) -> Iterator[Array | float]:
        # Lets callers that expect the (point, condition) pair unpack it.
        return iter((self.point, self.condition))


# eigenvalue ratio below which the system counts as singular (condition inf)
_SINGULAR_RATIO = 1e-12


@numpy_or_torch("origins", "directions", "weights", keep_dtype=("weights",))
def _intersect_rays(
    origins: Array, directions: Array, weights: Array | None
) -> tuple[Array, Array, Array]:
    _check_stack(origins, "origins", (3,))
    _check_stack(directions, "directions", (3,))
    if origins.shape[-2] != directions.shape[-2]:
        raise ValueError(
            "origins and directions must have the same shape (..., N, 3) up to broadcasting "
            f"batch dimensions, got {tuple(origins.shape)} and {tuple(directions.shape)}"
        )
    w = _check_weights(weights, origins, "origins", 1)
    broadcast_batch(origins=(origins, 2), directions=(directions, 2), weights=(w, 1))
    dtype = origins.dtype
    # 3x3 systems: solve in float64 whatever the input dtype, so that `condition` keeps its
    # meaning (and its inf threshold) for float32 inputs too.
    work = torch.float64
    o, d, w = origins.to(work), directions.to(work), w.to(work)
    lengths = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    if bool((lengths == 0).any()):
        raise ValueError("directions must be non-zero")
    d = d / lengths
    eye = torch.eye(3, dtype=work, device=o.device)
    projectors = eye - d[..., :, None] * d[..., None, :]  # (..., N, 3, 3), onto each normal plane
    A = (w[..., None, None] * projectors).sum(-3)
    b = (w[..., None] * (projectors @ o[..., None])[..., 0]).sum(-2)

    eigenvalues = torch.linalg.eigvalsh(A)  # ascending; differentiable, also when repeated
    smallest, largest = eigenvalues[..., 0], eigenvalues[..., -1]
    tiny = torch.finfo(work).tiny
    regular = (smallest > _SINGULAR_RATIO * largest.clamp(min=tiny)).detach()
    ratio = largest / torch.where(regular, smallest, torch.ones_like(smallest))
    condition = torch.where(regular, ratio, torch.full_like(ratio, float("inf")))

    # Full rank in the sense of numpy's lstsq (rcond = 3 eps): solve the normal equations.
    cutoff = (3 * torch.finfo(work).eps * largest).detach()
    full_rank = smallest.detach() > cutoff
    A_safe = torch.where(full_rank[..., None, None], A, eye)
    solved = torch.linalg.solve(A_safe, b[..., None])[..., 0]
    # Otherwise the minimum-norm least-squares solution, through a (constant) pseudo-inverse.
    values, vectors = torch.linalg.eigh(A.detach())
    keep = values > cutoff[..., None]
    inverse = torch.where(keep, 1 / torch.where(keep, values, torch.ones_like(values)), 0)
    pinv = vectors @ (inverse[..., :, None] * vectors.transpose(-1, -2))
    least_norm = (pinv @ b[..., None])[..., 0]
    point = torch.where(full_rank[..., None], solved, least_norm)

    offsets = (projectors @ (point[..., None, :] - o)[..., None])[..., 0]
    residuals = torch.linalg.vector_norm(offsets, dim=-1)
    return point.to(dtype), condition, residuals.to(dtype)


def intersect_rays(
    origins: Array, directions: Array, weights: Array | None = None
) -> RayIntersection:
    """Point closest to the lines ``o_i + s d_i`` (s unrestricted), weighted least squares.

    Solves ``sum_i w_i (I - d_i d_iᵀ) p = sum_i w_i (I - d_i d_iᵀ) o_i`` with unit ``d_i``
    (a 3x3 system per batch element, in float64). When the system is rank deficient the
    minimum-norm least-squares solution is returned; ``condition`` is inf once the smallest
    eigenvalue is at most 1e-12 times the largest. Callers should refuse the point above a
    condition threshold of their choice. The result moves with the rays: rotating and
    translating every origin and rotating every direction rotates and translates the point and
    leaves condition and residuals alone.

    Args:
        origins: (..., N, 3) points on the lines (e.g. camera centres), N >= 1.
        directions: (..., N, 3) non-zero directions, any length, in the frame of ``origins``.
        weights: (..., N) non-negative with a positive sum per batch element; uniform if None.
            Batch dimensions of all three broadcast.

    Returns:
        `RayIntersection` (point, condition, residuals), numpy or torch like the inputs, point
        and residuals in the inputs' dtype. In torch all three are differentiable in origins,
        directions and weights where the system has full rank (``condition`` where it is
        finite and its extreme eigenvalues are simple); elsewhere the point's gradient flows
        only through the right-hand side.
    """
    point, condition, residuals = _intersect_rays(origins, directions, weights)
    if isinstance(point, np.ndarray):
        condition = float(condition) if point.ndim == 1 else condition.astype(point.dtype)
    else:
        condition = condition.to(point.dtype)
    return RayIntersection(point, condition, residuals)
