"""Pre-LayerNorm Transformer Encoder (DETR-style) built on scaled_dot_product_attention.

Where the position encoding goes: the paper says it is "added to the input before applying each
Transformer Encoder layer" and that it uses DETR's implementation. DETR (``normalize_before``)
adds it to the *normalised* input of every layer, and only to the attention queries and keys,
not to the values nor to the residual stream; so does the original Relformer code. We do the
same, so the encoding is re-injected at every layer without accumulating in the residual path
(DETR: ``TransformerEncoderLayer.forward_pre`` in ``models/transformer.py``, written anew here).
The stack ends with a LayerNorm, as DETR's pre-LN encoder does. ``test/model/test_modules.py``
checks the layer against this computation written out by hand.
"""

from __future__ import annotations

import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from torch import Tensor, nn

from relformer_ros.model.config import TransformerConfig


class EncoderLayer(nn.Module):
    """x + Drop(MHA(q=k=LN(x)+pos, v=LN(x))), then x + Drop(MLP_gelu(LN(x)))."""

    def __init__(self, d_model: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        if d_model % heads:
            raise ValueError(f"d_model {d_model} not divisible by heads {heads}")
        self.heads = heads
        self.dropout = dropout
        self.norm1 = nn.LayerNorm(d_model)
        self.qk_proj = nn.Linear(d_model, 2 * d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.linear1 = nn.Linear(d_model, ff)
        self.linear2 = nn.Linear(ff, d_model)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        """Args: x (B, L, D), pos (L, D) or (B, L, D). Returns (B, L, D)."""
        b, n, d = x.shape
        h = self.norm1(x)
        q, k = self.qk_proj(h + pos).chunk(2, dim=-1)
        v = self.v_proj(h)
        q, k, v = (t.view(b, n, self.heads, d // self.heads).transpose(1, 2) for t in (q, k, v))
        p = self.dropout if self.training else 0.0
        a = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
        x = x + self.drop(self.out_proj(a.transpose(1, 2).reshape(b, n, d)))
        h = self.linear2(self.drop(F.gelu(self.linear1(self.norm2(x)))))
        return x + self.drop(h)


class TransformerEncoder(nn.Module):
    """n identical pre-LN layers and a final LayerNorm."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            EncoderLayer(cfg.d_model, cfg.heads, cfg.ff, cfg.dropout) for _ in range(cfg.layers)
        )
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        """Args: x (B, L, D), pos (L, D). Returns (B, L, D)."""
        for layer in self.layers:
            x = layer(x, pos)
        return self.norm(x)
