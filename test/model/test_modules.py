"""The building blocks do what the paper (and DETR's pre-LN encoder) specify.

Each module is checked against a computation written out by hand from its own weights, so the
order of operations (LayerNorm before attention and MLP, position encoding on queries and keys
of every layer, token output as the latent, GELU head of the input's width, two ReLU convs) is
pinned, not just the output shapes.
"""

import math

import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from relformer_ros.model import build_model
from relformer_ros.model.aggregation import ConvAggregator, TransformerAggregator
from relformer_ros.model.config import TransformerConfig, branch_map_size, preset
from relformer_ros.model.heads import MLPHead
from relformer_ros.model.transformer import EncoderLayer, TransformerEncoder

D, HEADS, FF = 16, 4, 24


def _randomize(module: torch.nn.Module, seed: int) -> None:
    # LayerNorm starts at (1, 0) and biases at 0: random values make every term count.
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5)


def _layer_by_hand(layer: EncoderLayer, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    d = x.shape[-1]
    dh = d // layer.heads
    h = F.layer_norm(x, (d,), layer.norm1.weight, layer.norm1.bias)
    qk = (h + pos) @ layer.qk_proj.weight.T + layer.qk_proj.bias
    q, k = qk[..., :d], qk[..., d:]
    v = h @ layer.v_proj.weight.T + layer.v_proj.bias
    heads = []
    for i in range(layer.heads):
        s = slice(i * dh, (i + 1) * dh)
        att = torch.softmax(q[..., s] @ k[..., s].transpose(1, 2) / math.sqrt(dh), dim=-1)
        heads.append(att @ v[..., s])
    x = x + torch.cat(heads, -1) @ layer.out_proj.weight.T + layer.out_proj.bias
    h = F.layer_norm(x, (d,), layer.norm2.weight, layer.norm2.bias)
    h = F.gelu(h @ layer.linear1.weight.T + layer.linear1.bias)
    return x + h @ layer.linear2.weight.T + layer.linear2.bias


def test_encoder_layer_is_pre_layernorm_with_the_encoding_on_queries_and_keys():
    layer = EncoderLayer(D, HEADS, FF, dropout=0.1).eval()
    _randomize(layer, 0)
    g = torch.Generator().manual_seed(1)
    x, pos = torch.randn(2, 7, D, generator=g), torch.randn(7, D, generator=g)
    with torch.no_grad():
        out = layer(x, pos)
        assert torch.allclose(out, _layer_by_hand(layer, x, pos), atol=1e-5)
        # The encoding changes the attention pattern, but is not added to the values or the
        # residual stream: with one token, attention is the identity whatever the encoding.
        assert not torch.allclose(out, layer(x, torch.zeros_like(pos)), atol=1e-4)
        one = x[:, :1]
        assert torch.allclose(layer(one, pos[:1]), layer(one, torch.zeros_like(pos[:1])))


def test_encoder_feeds_the_encoding_to_every_layer_and_ends_with_a_layernorm():
    enc = TransformerEncoder(TransformerConfig(d_model=D, layers=3, heads=HEADS, ff=FF)).eval()
    _randomize(enc, 2)
    seen = []
    for layer in enc.layers:
        layer.register_forward_pre_hook(lambda _m, args: seen.append(args[1]))
    g = torch.Generator().manual_seed(3)
    x, pos = torch.randn(2, 5, D, generator=g), torch.randn(5, D, generator=g)
    with torch.no_grad():
        out = enc(x, pos)
        assert len(seen) == 3 and all(p is pos for p in seen)
        h = x
        for layer in enc.layers:
            h = _layer_by_hand(layer, h, pos)
        ref = F.layer_norm(h, (D,), enc.norm.weight, enc.norm.bias)
    assert torch.allclose(out, ref, atol=1e-5)


def test_transformer_aggregator_returns_the_task_token_output():
    agg = TransformerAggregator(3, 4, TransformerConfig(d_model=D, layers=2, heads=HEADS, ff=FF))
    agg.eval()
    _randomize(agg, 4)
    paired = torch.randn(2, D, 3, 4, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        latent = agg(paired)
        # Row-major cells after the token at index 0, the encoding of the same layout.
        seq = torch.cat([agg.token.expand(2, -1, -1), paired.flatten(2).transpose(1, 2)], 1)
        full = agg.encoder(seq, agg.pos())
    assert latent.shape == (2, D)
    assert torch.allclose(latent, full[:, 0], atol=1e-6)
    assert not torch.allclose(latent, full[:, 1], atol=1e-3)


def test_mlp_head_has_one_gelu_hidden_layer_of_the_input_width():
    head = MLPHead(D, 6)
    _randomize(head, 6)
    assert head.hidden.in_features == head.hidden.out_features == D
    assert (head.out.in_features, head.out.out_features) == (D, 6)
    assert len([m for m in head.modules() if isinstance(m, torch.nn.Linear)]) == 2
    z = torch.randn(3, D, generator=torch.Generator().manual_seed(7))
    by_hand = F.gelu(z @ head.hidden.weight.T + head.hidden.bias) @ head.out.weight.T
    assert torch.allclose(head(z), by_hand + head.out.bias, atol=1e-6)


def test_conv_aggregator_is_two_relu_3x3_convolutions_then_average_pooling():
    agg = ConvAggregator(D)
    _randomize(agg, 8)
    convs = [m for m in agg.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.kernel_size for c in convs] == [(3, 3), (3, 3)]
    x = torch.randn(2, D, 5, 6, generator=torch.Generator().manual_seed(9))
    h = F.relu(F.conv2d(x, agg.conv1.weight, agg.conv1.bias, padding=1))
    h = F.relu(F.conv2d(h, agg.conv2.weight, agg.conv2.bias, padding=1))
    assert torch.allclose(agg(x), h.mean(dim=(2, 3)), atol=1e-5)


@pytest.mark.parametrize("name", ["paper", "cpu"])
def test_preset_maps_tokens_and_encodings_at_224(name):
    """paper: 14×14×112 (translation) and 28×28×40 (rotation) maps, 197 and 785 tokens."""
    cfg = preset(name)
    model = build_model(cfg).eval()
    with torch.no_grad():
        feats = model.extract(torch.zeros(1, 3, 224, 224))
    # (channels, map height, width, pair-projection kernel)
    expected = {
        "paper": {"trans": (112, 14, 14, 1), "rot": (40, 28, 28, 1)},
        "cpu": {"trans": (112, 7, 7, 3), "rot": (40, 7, 7, 3)},
    }[name]
    for branch in ("trans", "rot"):
        c, h, w, k = expected[branch]
        assert tuple(getattr(feats, branch).shape) == (1, c, h, w)
        assert branch_map_size(cfg, branch) == (h, w)
        agg = getattr(model, branch).agg
        d = getattr(cfg, branch).transformer.d_model
        assert tuple(agg.pos().shape) == (h * w + 1, d)
        assert agg.pos.row_embed.shape == (h + 1, d // 2)
        assert agg.pos.col_embed.shape == (w + 1, d // 2)
        proj = getattr(model, branch).proj.conv
        assert tuple(proj.weight.shape) == (d, 2 * c, k, k)
