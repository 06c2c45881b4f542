"""MLP regression head: one hidden layer of the input's width with GELU, then a linear output."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class MLPHead(nn.Module):
    """(B, D) latent code -> (B, out_dim) target (Δx or rotation parameters)."""

    def __init__(self, in_dim: int, out_dim: int, bias_init: Tensor | None = None) -> None:
        super().__init__()
        self.hidden = nn.Linear(in_dim, in_dim)
        self.act = nn.GELU()
        self.out = nn.Linear(in_dim, out_dim)
        nn.init.xavier_uniform_(self.hidden.weight)
        nn.init.zeros_(self.hidden.bias)
        nn.init.xavier_uniform_(self.out.weight)
        with torch.no_grad():
            if bias_init is None:
                self.out.bias.zero_()
            else:
                self.out.bias.copy_(bias_init)

    def forward(self, z: Tensor) -> Tensor:
        return self.out(self.act(self.hidden(z)))
