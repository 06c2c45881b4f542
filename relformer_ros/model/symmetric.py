"""Symmetric inference: run a pair both ways and average the two estimates of one pose.

Relformer regresses ``ref_from_query`` from (query, reference). Run on (reference, query) it
regresses ``query_from_ref``, whose inverse is a second, different estimate of the same pose:
the network is not antisymmetric by construction (each branch has its own query and reference
projections), so the two directions err differently. Their geodesic rotation midpoint and mean
translation cancel part of the error at the cost of a second pass through the branches (the
backbone features are shared). Measured on the synthetic benchmark in docs/results.md.
"""

from __future__ import annotations

from torch import Tensor

from relformer_ros.geometry.rotations import interpolate_rotation
from relformer_ros.model.calibration import TranslationShrink


def invert_relative(R: Tensor, t: Tensor, frame: str) -> tuple[Tensor, Tensor]:
    """The relative pose of the swapped pair: ``ref_from_query`` from ``query_from_ref``.

    R (..., 3, 3), t (..., 3) as the model outputs them for ``frame`` (``reference``: t is the
    translation of ``ref_from_query``; ``world``: t = x_query - x_ref, so the swap negates it).
    """
    R_inv = R.transpose(-1, -2)
    if frame == "reference":
        return R_inv, -(R_inv @ t[..., None])[..., 0]
    if frame == "world":
        return R_inv, -t
    raise ValueError(f"unknown translation frame {frame!r}; expected 'reference' or 'world'")


def combine_directions(
    forward: dict[str, Tensor],
    backward: dict[str, Tensor],
    frame: str,
    shrink: TranslationShrink | None = None,
) -> dict[str, Tensor]:
    """One estimate from the (query, reference) and (reference, query) outputs.

    forward / backward: model outputs with 'R' (B, 3, 3) and 't' (B, 3).
    shrink: the model's calibrated translation shrink (``Calibration.translation_shrink``),
        applied to the mean translation; None: the mean as it is.
    Returns 'R', 't' of ``ref_from_query``, the forward pass's own as 'R_forward', 't_forward',
    and 'disagreement' (B,): |t_forward − t_backward| in metres.
    """
    R_b, t_b = invert_relative(backward["R"], backward["t"], frame)
    R_f, t_f = forward["R"], forward["t"]
    t_b = t_b.to(t_f.dtype)
    disagreement = (t_f - t_b).norm(dim=-1)
    t = 0.5 * (t_f + t_b)
    if shrink is not None:
        t = t * shrink.factor(disagreement)[..., None]
    return {
        "R": interpolate_rotation(R_f, R_b.to(R_f.dtype), 0.5),
        "t": t,
        "R_forward": R_f,
        "t_forward": t_f,
        "disagreement": disagreement,
    }
