"""Paired feature aggregation: the 1×1 pair projection, then a Transformer or 2D-conv aggregator.

The projection of the channel-wise concatenation [F_query ; F_ref] is linear, so it is computed
as W_q·F_query + b + W_r·F_ref. The reference half can therefore be precomputed once per anchor
(``PairProjection.project_reference``); the training path uses the very same two calls, so both
paths run the same arithmetic.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from torch import Tensor, nn

from relformer_ros.model.config import TransformerConfig
from relformer_ros.model.position_encoding import LearnedPositionEncoding2D
from relformer_ros.model.transformer import TransformerEncoder


class PairProjection(nn.Module):
    """k×k convolution (the paper: 1×1) of concat(query, reference) maps (2·C_f channels) to
    C_h channels; zero padding keeps the map size."""

    def __init__(self, in_channels: int, out_channels: int, kernel: int = 1) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.padding = kernel // 2
        self.conv = nn.Conv2d(2 * in_channels, out_channels, kernel_size=kernel)
        nn.init.xavier_uniform_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)

    def project_query(self, query: Tensor) -> Tensor:
        """(B, C_f, H, W) -> (B, C_h, H, W): W_q·F_query + b."""
        w = self.conv.weight[:, : self.in_channels]
        return F.conv2d(query, w, self.conv.bias, padding=self.padding)

    def project_reference(self, ref: Tensor) -> Tensor:
        """(B, C_f, H, W) -> (B, C_h, H, W): W_r·F_ref (no bias)."""
        return F.conv2d(ref, self.conv.weight[:, self.in_channels :], padding=self.padding)

    def forward(self, query: Tensor, ref: Tensor) -> Tensor:
        """Paired map (B, C_h, H, W); batch sizes broadcast (1 query against k references)."""
        return self.project_query(query) + self.project_reference(ref)


class TransformerAggregator(nn.Module):
    """Paired map -> latent code at the task token (prepended at position (0, 0))."""

    def __init__(self, height: int, width: int, cfg: TransformerConfig) -> None:
        super().__init__()
        self.pos = LearnedPositionEncoding2D(height, width, cfg.d_model)
        self.token = nn.Parameter(torch.empty(1, 1, cfg.d_model))
        nn.init.trunc_normal_(self.token, std=0.02)
        self.encoder = TransformerEncoder(cfg)
        for name, p in self.encoder.named_parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
            elif name.endswith("bias") and "norm" not in name:
                nn.init.zeros_(p)

    def forward(self, paired: Tensor) -> Tensor:
        """(B, C_h, H_f, W_f) -> (B, C_h)."""
        seq = paired.flatten(2).transpose(1, 2)  # (B, H_f·W_f, C_h), row-major like the encoding
        seq = torch.cat([self.token.expand(seq.shape[0], -1, -1), seq], dim=1)
        return self.encoder(seq, self.pos())[:, 0]


class ConvAggregator(nn.Module):
    """The paper's conv ablation: two 3×3 convolutions with ReLU, then global average pooling."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, kernel_size=3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, kernel_size=3, padding=1)
        for conv in (self.conv1, self.conv2):
            nn.init.kaiming_uniform_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)

    def forward(self, paired: Tensor) -> Tensor:
        """(B, C_h, H_f, W_f) -> (B, C_h)."""
        x = F.relu(self.conv2(F.relu(self.conv1(paired))))
        return x.mean(dim=(2, 3))
