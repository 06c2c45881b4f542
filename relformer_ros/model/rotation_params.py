"""Rotation parameterisations regressed by the rotation head: quat (4D), 6d (default), 9d.

- ``6d``: the first two columns of R (Zhou et al.), R recovered by Gram-Schmidt.
- ``9d``: R flattened row-major (Levinson et al.), R recovered by SVD projection onto SO(3).
- ``quat``: unit quaternion (w, x, y, z); the head output is normalised. q and −q are the same
  rotation (the antipodal problem): targets are sign-canonical (w >= 0, from
  ``geometry.rotations.matrix_to_quat``) and ``PoseLoss`` compares the prediction with the
  closer of ±target, so a prediction in the other hemisphere is not penalised for its sign.
"""

from __future__ import annotations

import numpy as np
import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from torch import Tensor

from relformer_ros.geometry.rotations import (
    matrix_to_quat,
    matrix_to_rot6d,
    matrix_to_rot9d,
    quat_to_matrix,
    rot6d_to_matrix,
    rot9d_to_matrix,
)

PARAM_DIMS = {"quat": 4, "6d": 6, "9d": 9}


def finalize_params(raw: Tensor, repr: str) -> Tensor:
    """Head output (B, d) -> the parameters the loss sees (quaternions normalised)."""
    if repr == "quat":
        return F.normalize(raw, dim=-1)
    return raw


def _unit(q: Tensor | np.ndarray) -> Tensor | np.ndarray:
    """``q`` / max(|q|, 1e-12) along the last axis (``F.normalize``), tensors or arrays."""
    if isinstance(q, Tensor):
        return F.normalize(q, dim=-1)
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def params_to_matrix(params: Tensor | np.ndarray, repr: str) -> Tensor | np.ndarray:
    """(..., d) parameters -> (..., 3, 3) rotation matrices (orthonormal, det +1); numpy
    arrays in, numpy arrays out (the geometry's numpy path, no tensor round trip)."""
    if repr == "6d":
        return rot6d_to_matrix(params)
    if repr == "9d":
        return rot9d_to_matrix(params)
    if repr == "quat":
        return quat_to_matrix(_unit(params))
    raise ValueError(f"unknown rotation representation {repr!r}")


def matrix_to_params(R: Tensor, repr: str) -> Tensor:
    """(..., 3, 3) ground-truth rotations -> (..., d) regression targets."""
    if repr == "6d":
        return matrix_to_rot6d(R)
    if repr == "9d":
        return matrix_to_rot9d(R)
    if repr == "quat":
        return matrix_to_quat(R)
    raise ValueError(f"unknown rotation representation {repr!r}")
