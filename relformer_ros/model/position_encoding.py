"""Learned 2D position encoding with a task-token slot at (0, 0), as in the Relformer paper."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class LearnedPositionEncoding2D(nn.Module):
    """DETR-style learned encoding for an H_f×W_f map plus a leading task token.

    E_x ∈ R^{(W_f+1)×C_h/2}, E_y ∈ R^{(H_f+1)×C_h/2}; position (i, j) of the map, i, j counted
    from 1, is encoded by [E_x^j ; E_y^i] and the task token by [E_x^0 ; E_y^0].
    """

    def __init__(self, height: int, width: int, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"dim must be even, got {dim}")
        self.height, self.width, self.dim = height, width, dim
        self.col_embed = nn.Parameter(torch.empty(width + 1, dim // 2))  # E_x
        self.row_embed = nn.Parameter(torch.empty(height + 1, dim // 2))  # E_y
        nn.init.uniform_(self.col_embed)
        nn.init.uniform_(self.row_embed)

    def forward(self) -> Tensor:
        """Returns (1 + H_f·W_f, C_h): the token's encoding, then the map's in row-major order."""
        h, w = self.height, self.width
        e_x = self.col_embed[1:].unsqueeze(0).expand(h, w, -1)  # [i, j] -> E_x^j
        e_y = self.row_embed[1:].unsqueeze(1).expand(h, w, -1)  # [i, j] -> E_y^i
        grid = torch.cat([e_x, e_y], dim=-1).reshape(h * w, self.dim)
        token = torch.cat([self.col_embed[:1], self.row_embed[:1]], dim=-1)
        return torch.cat([token, grid], dim=0)
