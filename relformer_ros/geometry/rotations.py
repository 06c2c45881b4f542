"""Rotation representations: 6D, 9D, quaternion (w, x, y, z), axis-angle, and rotation matrices."""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from relformer_ros.geometry import _rotations_np as _on_numpy
from relformer_ros.geometry._dispatch import Array, broadcast_batch, check_shape, numpy_or_torch
from relformer_ros.geometry._rotations_np import SMALL_ANGLE_SQ as _SMALL_ANGLE_SQ
from relformer_ros.geometry._rotations_np import SMALL_SIN_SQ as _SMALL_SIN_SQ


def _normalize(x: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.normalize(x, dim=-1, eps=1e-12)


def _skew(v: torch.Tensor) -> torch.Tensor:
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (
        torch.stack((zero, -z, y), -1),
        torch.stack((z, zero, -x), -1),
        torch.stack((-y, x, zero), -1),
    )
    return torch.stack(rows, -2)


class _NearestRotation(torch.autograd.Function):
    """``U diag(1, 1, det(U Vᵀ)) Vᵀ`` for ``M = U S Vᵀ``, with a backward stable at equal S.

    Autograd through `torch.linalg.svd` divides by differences of singular values, so it gives
    NaN for the chordal mean of a single rotation or of identical ones (``M = c R``). Writing
    ``M = R P`` with ``P = V diag(s1, s2, det s3) Vᵀ`` symmetric, the derivative of R only divides
    by sums of those signed singular values: ``Uᵀ dR V = (X - Xᵀ) / (s_i + s_j)`` with
    ``X = Uᵀ dM V`` and U's last column signed. It is infinite only where the nearest rotation is
    not unique (``s2 == s3`` with a reflection, or rank M < 2).
    """

    @staticmethod
    def forward(ctx, M: torch.Tensor) -> torch.Tensor:
        U, S, Vh = torch.linalg.svd(M)
        det = torch.linalg.det(U @ Vh)
        ones = torch.ones_like(det)
        signs = torch.stack((ones, ones, det), -1)
        U = U * signs[..., None, :]
        ctx.save_for_backward(U, S * signs, Vh)
        return U @ Vh

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        U, S, Vh = ctx.saved_tensors
        H = U.transpose(-1, -2) @ grad @ Vh.transpose(-1, -2)
        sums = S[..., :, None] + S[..., None, :]
        # The diagonal of H - Hᵀ is zero; keep its denominator away from zero.
        eye = torch.eye(3, dtype=torch.bool, device=S.device)
        sums = torch.where(eye, torch.ones_like(sums), sums)
        return U @ ((H - H.transpose(-1, -2)) / sums) @ Vh


def _project_to_so3(M: torch.Tensor) -> torch.Tensor:
    # SVD and det have no half-precision kernels (bf16 autocast): project in float32 at least
    dtype = torch.promote_types(M.dtype, torch.float32)
    with torch.autocast(M.device.type, enabled=False):
        return _NearestRotation.apply(M.to(dtype))


@numpy_or_torch("d6", numpy_impl=_on_numpy.rot6d_to_matrix)
def rot6d_to_matrix(d6: Array) -> Array:
    """6D representation (Zhou et al.) to rotation matrix by Gram-Schmidt.

    Args:
        d6: (..., 6), the first two columns of R concatenated, ``[R[:, 0]; R[:, 1]]``.

    Returns:
        (..., 3, 3) rotation with columns ``b1 = a1/|a1|``, ``b2 = unit(a2 - (b1.a2) b1)``,
        ``b3 = b1 x b2``. Degenerate input (a1 = 0 or a2 parallel to a1) is not a rotation.
    """
    check_shape(d6, "d6", (6,))
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = _normalize(a1)
    b2 = _normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


@numpy_or_torch("R")
def matrix_to_rot6d(R: Array) -> Array:
    """Rotation matrix (..., 3, 3) to its 6D representation (..., 6), ``[R[:, 0]; R[:, 1]]``."""
    check_shape(R, "R", (3, 3))
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


@numpy_or_torch("d9", numpy_impl=_on_numpy.rot9d_to_matrix)
def rot9d_to_matrix(d9: Array) -> Array:
    """9D representation (Levinson et al.) to the nearest rotation by SVD.

    Args:
        d9: (..., 9), a 3x3 matrix M flattened row-major.

    Returns:
        (..., 3, 3) rotation ``U diag(1, 1, det(U Vᵀ)) Vᵀ`` where ``M = U S Vᵀ``.
    """
    check_shape(d9, "d9", (9,))
    return _project_to_so3(d9.reshape(*d9.shape[:-1], 3, 3))


@numpy_or_torch("R")
def matrix_to_rot9d(R: Array) -> Array:
    """Rotation matrix (..., 3, 3) to its 9D representation (..., 9), row-major."""
    check_shape(R, "R", (3, 3))
    return R.reshape(*R.shape[:-2], 9)


@numpy_or_torch("M", numpy_impl=_on_numpy.project_to_so3)
def project_to_so3(M: Array) -> Array:
    """Nearest rotation (Frobenius norm) to each (..., 3, 3) matrix, by SVD."""
    check_shape(M, "M", (3, 3))
    return _project_to_so3(M)


@numpy_or_torch("q", numpy_impl=_on_numpy.quat_normalize)
def quat_normalize(q: Array) -> Array:
    """Unit quaternion (..., 4) from any non-zero quaternion; a zero quaternion raises."""
    check_shape(q, "q", (4,))
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError("q contains a zero quaternion, which is not a rotation")
    return q / norm


@numpy_or_torch("q", numpy_impl=_on_numpy.quat_to_matrix)
def quat_to_matrix(q: Array) -> Array:
    """Quaternion (..., 4) in (w, x, y, z) order, normalised here, to rotation (..., 3, 3).

    Raises:
        ValueError: if any quaternion is zero.
    """
    w, x, y, z = quat_normalize(q).unbind(-1)
    rows = (
        torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
        torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
        torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
    )
    return torch.stack(rows, -2)


def _canonical_sign(q: torch.Tensor) -> torch.Tensor:
    # Flip so that the first non-zero component (w, then x, y, z) is positive.
    first = (q != 0).to(q.dtype).argmax(dim=-1, keepdim=True)
    lead = torch.take_along_dim(q, first, dim=-1)
    return torch.where(lead < 0, -q, q)


@numpy_or_torch("R", numpy_impl=_on_numpy.matrix_to_quat)
def matrix_to_quat(R: Array) -> Array:
    """Rotation (..., 3, 3) to unit quaternion (..., 4) in (w, x, y, z) order.

    Shepperd's method: of w, x, y, z the component with the largest magnitude is taken from the
    diagonal and the others from off-diagonal sums and differences, which is accurate at every
    angle including 180°. Sign convention: ``w > 0``; where ``w == 0`` exactly (180° rotations)
    the first non-zero of x, y, z is positive.
    """
    check_shape(R, "R", (3, 3))
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4w², 4x², 4y², 4z²; they sum to 4, so the largest is at least 1.
    four_sq = torch.stack(
        (1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22), -1
    )
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01  # 4wx, 4wy, 4wz
    s01, s02, s12 = r01 + r10, r02 + r20, r12 + r21  # 4xy, 4xz, 4yz
    # Row k is 4 q_k q, for k = w, x, y, z.
    candidates = torch.stack(
        (
            torch.stack((four_sq[..., 0], d21, d02, d10), -1),
            torch.stack((d21, four_sq[..., 1], s01, s02), -1),
            torch.stack((d02, s01, four_sq[..., 2], s12), -1),
            torch.stack((d10, s02, s12, four_sq[..., 3]), -1),
        ),
        -2,
    )
    branch = four_sq.argmax(dim=-1, keepdim=True)
    largest = torch.take_along_dim(four_sq, branch, dim=-1)
    row = torch.take_along_dim(candidates, branch[..., None].expand(*branch.shape, 4), dim=-2)
    q = row.squeeze(-2) / (2 * torch.sqrt(largest))
    return _canonical_sign(_normalize(q))


@numpy_or_torch("v", numpy_impl=_on_numpy.axis_angle_to_matrix)
def axis_angle_to_matrix(v: Array) -> Array:
    """Rotation vector (..., 3) (unit axis times angle in radians) to rotation (..., 3, 3).

    Rodrigues' formula ``I + sin(θ)/θ K + (1 - cos θ)/θ² K²`` with ``K = [v]x``; Taylor series
    below 1e-3 rad keep it exact and differentiable at zero.
    """
    check_shape(v, "v", (3,))
    theta_sq = (v * v).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(safe_sq)
    a = torch.where(small, 1 - theta_sq / 6 + theta_sq**2 / 120, torch.sin(theta) / theta)
    # 2 sin²(θ/2) instead of 1 - cos θ avoids cancellation for small θ.
    b = torch.where(
        small, 0.5 - theta_sq / 24 + theta_sq**2 / 720, 2 * torch.sin(theta / 2) ** 2 / safe_sq
    )
    K = _skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@numpy_or_torch("R", numpy_impl=_on_numpy.matrix_to_axis_angle)
def matrix_to_axis_angle(R: Array) -> Array:
    """Rotation (..., 3, 3) to rotation vector (..., 3) with angle in [0, π].

    Goes through the sign-canonical quaternion, ``θ = 2 atan2(|xyz|, w)``, which is accurate near
    0 and near π. At exactly π the axis follows the quaternion sign rule of `matrix_to_quat`.
    """
    q = matrix_to_quat(R)
    w, xyz = q[..., 0], q[..., 1:]
    sin_sq = (xyz * xyz).sum(-1)
    small = sin_sq < _SMALL_SIN_SQ
    sin_half = torch.sqrt(torch.where(small, torch.ones_like(sin_sq), sin_sq))
    # 2 atan2(s, w) / s, with its series 2/w - 2 s²/(3 w³) for small s (then w ≈ 1).
    factor = torch.where(
        small, 2 / w - 2 * sin_sq / (3 * w**3), 2 * torch.atan2(sin_half, w) / sin_half
    )
    return xyz * factor[..., None]


@numpy_or_torch("R")
def is_rotation_matrix(R: Array, atol: float = 1e-5) -> Array:
    """Whether each (..., 3, 3) matrix satisfies ``RᵀR = I`` and ``det R = 1`` within atol.

    Returns:
        (...,) bool.
    """
    check_shape(R, "R", (3, 3))
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    orthogonal = ((R.transpose(-1, -2) @ R - eye).abs() <= atol).all(-1).all(-1)
    return orthogonal & ((torch.linalg.det(R) - 1).abs() <= atol)


@numpy_or_torch("R_a", "R_b", numpy_impl=_on_numpy.interpolate_rotation)
def interpolate_rotation(R_a: Array, R_b: Array, w: float = 0.5) -> Array:
    """Geodesic interpolation ``R_a exp(w log(R_aᵀ R_b))`` of (..., 3, 3) rotations.

    w = 0 gives R_a, w = 1 gives R_b, w = 0.5 the geodesic midpoint (the unique mean of two
    rotations less than π apart).
    """
    check_shape(R_a, "R_a", (3, 3))
    check_shape(R_b, "R_b", (3, 3))
    broadcast_batch(R_a=(R_a, 2), R_b=(R_b, 2))
    delta = matrix_to_axis_angle(R_a.transpose(-1, -2) @ R_b)
    return R_a @ axis_angle_to_matrix(w * delta)
