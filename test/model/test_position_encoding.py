"""Learned 2D position encoding: token at (0, 0), map rows and columns counted from 1."""

import torch

from relformer_ros.model.position_encoding import LearnedPositionEncoding2D


def test_structure_token_then_row_major_map():
    torch.manual_seed(0)
    h, w, d = 3, 4, 8
    pe = LearnedPositionEncoding2D(h, w, d)
    assert pe.col_embed.shape == (w + 1, d // 2)  # E_x
    assert pe.row_embed.shape == (h + 1, d // 2)  # E_y
    out = pe()
    assert out.shape == (1 + h * w, d)
    e_x, e_y = pe.col_embed.detach(), pe.row_embed.detach()
    assert torch.equal(out[0], torch.cat([e_x[0], e_y[0]]))
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = 1 + (i - 1) * w + (j - 1)
            assert torch.equal(out[k], torch.cat([e_x[j], e_y[i]]))


def test_every_embedding_row_is_used_once_per_role():
    pe = LearnedPositionEncoding2D(2, 5, 6)
    pe().sum().backward()
    # E_x^0 / E_y^0 only by the token; E_x^j by the h cells of column j; E_y^i by w cells.
    assert torch.equal(pe.col_embed.grad[:, 0], torch.tensor([1.0, 2, 2, 2, 2, 2]))
    assert torch.equal(pe.row_embed.grad[:, 0], torch.tensor([1.0, 5, 5]))


def test_distinct_positions_get_distinct_codes():
    out = LearnedPositionEncoding2D(4, 4, 16)().detach()
    assert torch.unique(out, dim=0).shape[0] == out.shape[0]
