"""Pose loss of Kendall & Cipolla (learned weights, the paper's L_p) and a fixed-weight mode.

L_p = L_Δx·exp(−s_x) + s_x + L_rot·exp(−s_q) + s_q, where L_Δx and L_rot are the L1 norms of the
translation and rotation-parameter errors per pair, averaged over the batch; s_x starts at 0 and
s_q at −3 (Kendall & Cipolla's initialisation, as the paper says). Fixed mode:
L = L_Δx + beta·L_rot. Rotation targets per representation come from
``rotation_params.matrix_to_params``; for quaternions the error is taken to the closer of ±q_gt.

Extension (off by default, not in the paper): ``direction_weight`` adds
w·mean(1 − cos(Δx̂, Δx)) over the pairs whose true translation is longer than
``direction_min_m``, a term on the translation direction alone. An L1 loss on Δx lets a model
that cannot tell the length hedge with short vectors, whose direction then hardly matters to
the loss; the direction is what ray intersection and most of the position error depend on
(docs/results.md).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import torch
from torch import Tensor, nn

from relformer_ros.config import ConfigError
from relformer_ros.model.rotation_params import PARAM_DIMS, matrix_to_params


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """learned: Kendall-Cipolla weights (s_x, s_q trainable); otherwise L_Δx + beta·L_rot."""

    learned: bool = True
    s_x: float = 0.0
    s_q: float = -3.0
    beta: float = 1.0
    direction_weight: float = 0.0
    direction_min_m: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.direction_weight) and self.direction_weight >= 0.0):
            raise ConfigError(f"loss.direction_weight must be >= 0, got {self.direction_weight}")
        if not (math.isfinite(self.direction_min_m) and self.direction_min_m >= 0.0):
            raise ConfigError(f"loss.direction_min_m must be >= 0, got {self.direction_min_m}")


class PoseLoss(nn.Module):
    """``forward(pred, t_gt, R_gt) -> {'loss', 'loss_t', 'loss_rot', 'loss_dir', 's_x', 's_q'}``.

    pred: the model's output dict ('t' (B, 3), 'rot_params' (B, d)); t_gt (B, 3) in the model's
    translation frame; R_gt (B, 3, 3) ref_from_query rotations.
    """

    def __init__(
        self,
        rotation_repr: Literal["quat", "6d", "9d"] = "6d",
        learned: bool = True,
        s_x: float = 0.0,
        s_q: float = -3.0,
        beta: float = 1.0,
        direction_weight: float = 0.0,
        direction_min_m: float = 0.05,
    ) -> None:
        super().__init__()
        if rotation_repr not in PARAM_DIMS:
            raise ValueError(f"unknown rotation representation {rotation_repr!r}")
        self.rotation_repr = rotation_repr
        self.learned = learned
        self.beta = beta
        self.direction_weight = direction_weight
        self.direction_min_m = direction_min_m
        self.s_x = nn.Parameter(torch.tensor(float(s_x)), requires_grad=learned)
        self.s_q = nn.Parameter(torch.tensor(float(s_q)), requires_grad=learned)

    def forward(self, pred: dict[str, Tensor], t_gt: Tensor, R_gt: Tensor) -> dict[str, Tensor]:
        t, p = pred["t"], pred["rot_params"]
        if t.shape != t_gt.shape or R_gt.shape != (*t_gt.shape[:-1], 3, 3):
            raise ValueError(
                f"shapes: t {tuple(t.shape)}, t_gt {tuple(t_gt.shape)}, R_gt {tuple(R_gt.shape)}"
            )
        target = matrix_to_params(R_gt.to(p.dtype), self.rotation_repr)
        loss_t = (t - t_gt).abs().sum(dim=-1).mean()
        err = (p - target).abs().sum(dim=-1)
        if self.rotation_repr == "quat":
            err = torch.minimum(err, (p + target).abs().sum(dim=-1))
        loss_rot = err.mean()
        if self.learned:
            loss = loss_t * torch.exp(-self.s_x) + self.s_x + loss_rot * torch.exp(-self.s_q)
            loss = loss + self.s_q
        else:
            loss = loss_t + self.beta * loss_rot
        loss_dir = self._direction_loss(t, t_gt)
        if self.direction_weight > 0:
            loss = loss + self.direction_weight * loss_dir
        return {
            "loss": loss,
            "loss_t": loss_t.detach(),
            "loss_rot": loss_rot.detach(),
            "loss_dir": loss_dir.detach(),
            "s_x": self.s_x.detach(),
            "s_q": self.s_q.detach(),
        }

    def _direction_loss(self, t: Tensor, t_gt: Tensor) -> Tensor:
        """mean(1 − cos) between predicted and true directions, over the long-enough pairs."""
        keep = t_gt.norm(dim=-1) > self.direction_min_m
        if not bool(keep.any()):
            return t.sum() * 0.0  # keeps the graph; no pair has a direction to learn
        cos = nn.functional.cosine_similarity(t[keep], t_gt[keep].to(t.dtype), dim=-1, eps=1e-6)
        return (1.0 - cos).mean()


def build_loss(cfg: LossConfig, rotation_repr: str) -> PoseLoss:
    """PoseLoss for a model's rotation representation (its s_x, s_q go to the optimizer too)."""
    return PoseLoss(
        rotation_repr,
        cfg.learned,
        cfg.s_x,
        cfg.s_q,
        cfg.beta,
        cfg.direction_weight,
        cfg.direction_min_m,
    )
