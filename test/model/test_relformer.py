"""Relformer contract on the tiny preset: outputs per variant, staging, invariants, presets."""

import dataclasses
import pathlib

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from relformer_ros.config import ConfigError, load, replace
from relformer_ros.geometry.rotations import is_rotation_matrix
from relformer_ros.model import (
    Features,
    ModelConfig,
    PoseLoss,
    ProjectedReference,
    build_model,
    preset,
)
from relformer_ros.model.config import PRESETS
from relformer_ros.model.rotation_params import PARAM_DIMS, matrix_to_params, params_to_matrix

ROOT = pathlib.Path(__file__).resolve().parents[2]
VARIANTS = ["baseline", "conv", "transformer"]
REPRS = ["quat", "6d", "9d"]


def tiny(**changes) -> ModelConfig:
    return replace(preset("tiny"), **changes)


def make(seed=0, **changes):
    torch.manual_seed(seed)
    return build_model(tiny(**changes))


def images(n, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, 64, 64, generator=g)


def batch(n, seed=1):
    return {"query": images(n, seed), "reference": images(n, seed + 100)}


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("repr", REPRS)
def test_output_keys_shapes_and_valid_rotations(variant, repr):
    model = make(variant=variant, rotation_repr=repr)
    # Push the rotation head far from its identity start so validity is not trivial.
    with torch.no_grad():
        model.rot.head.out.bias.normal_(0, 3.0)
        model.rot.head.out.weight.mul_(30.0)
    model.eval()
    with torch.no_grad():
        out = model(batch(5))
    assert set(out) == {"t", "rot_params", "R"}
    assert out["t"].shape == (5, 3)
    assert out["rot_params"].shape == (5, PARAM_DIMS[repr])
    assert out["R"].shape == (5, 3, 3)
    assert bool(is_rotation_matrix(out["R"], atol=1e-5).all())
    if repr == "quat":
        torch.testing.assert_close(out["rot_params"].norm(dim=-1), torch.ones(5))


@pytest.mark.parametrize("repr", REPRS)
def test_every_rotation_representation_trains_under_bf16_autocast(repr):
    # the 9D SVD projection has no bfloat16 kernel; training with precision: bf16 must still run
    model = make(rotation_repr=repr)
    with torch.no_grad():
        feats = model.eval().extract(torch.cat([images(3, 1), images(3, 2)]))
    model.train()
    with torch.autocast("cpu", torch.bfloat16):
        out = model.relative_pose(feats.take(slice(0, 3)), feats.take(slice(3, 6)))
    assert out["R"].dtype == torch.float32
    assert bool(is_rotation_matrix(out["R"], atol=1e-5).all())
    loss = PoseLoss(repr)({k: v.float() for k, v in out.items()}, torch.zeros(3, 3),
                          torch.eye(3).expand(3, 3, 3))["loss"]  # fmt: skip
    loss.backward()
    assert model.rot.head.out.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("repr", REPRS)
def test_rotation_params_round_trip(repr):
    from relformer_ros.geometry.rotations import axis_angle_to_matrix

    R = axis_angle_to_matrix(torch.randn(16, 3, generator=torch.Generator().manual_seed(0)))
    torch.testing.assert_close(params_to_matrix(matrix_to_params(R, repr), repr), R)


@pytest.mark.parametrize("repr", REPRS)
def test_rotation_params_decode_the_same_from_numpy_arrays(repr):
    """Raw head outputs (not yet unit or orthonormal) decode to the same matrices from arrays
    as from tensors (the inference path decodes ONNX Runtime's outputs on arrays)."""
    raw = torch.randn(8, PARAM_DIMS[repr], generator=torch.Generator().manual_seed(3))
    from_array = params_to_matrix(raw.numpy(), repr)
    assert isinstance(from_array, np.ndarray) and from_array.dtype == np.float32
    np.testing.assert_allclose(from_array, params_to_matrix(raw, repr).numpy(), atol=1e-5)


def test_rotation_head_starts_at_identity():
    model = make()
    torch.testing.assert_close(model.rot.head.out.bias, torch.tensor([1.0, 0, 0, 0, 1, 0]))


@pytest.mark.parametrize("variant", VARIANTS)
def test_not_symmetric_in_query_and_reference(variant):
    model = make(variant=variant).eval()
    b = batch(3)
    with torch.no_grad():
        a = model(b)
        s = model({"query": b["reference"], "reference": b["query"]})
    assert not torch.allclose(a["t"], s["t"], atol=1e-4)
    assert not torch.allclose(a["rot_params"], s["rot_params"], atol=1e-4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_batched_equals_one_by_one_in_eval(variant):
    model = make(variant=variant).eval()
    b = batch(4)
    with torch.no_grad():
        full = model(b)
        single = [model({k: v[i : i + 1] for k, v in b.items()}) for i in range(4)]
    for key in full:
        torch.testing.assert_close(
            full[key], torch.cat([s[key] for s in single]), atol=1e-5, rtol=1e-4
        )


@pytest.mark.parametrize("variant", VARIANTS)
def test_staged_path_equals_forward_and_broadcasts(variant):
    model = make(variant=variant).eval()
    q, r = images(1, 3), images(4, 4)
    with torch.no_grad():
        direct = model({"query": q.expand(4, -1, -1, -1), "reference": r})
        fq, fr = model.extract(q), model.extract(r)
        plain = model.relative_pose(fq, fr)  # 1 query against 4 references
        projected = model.project_reference(fr)
        staged = model.relative_pose(fq, projected)
    assert isinstance(projected, ProjectedReference) and isinstance(fq, Features)
    for key in direct:
        torch.testing.assert_close(staged[key], plain[key], atol=0, rtol=0)
        torch.testing.assert_close(staged[key], direct[key], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("kernel", [1, 3])
def test_split_projection_equals_conv_on_concatenation(kernel):
    rot = dataclasses.replace(preset("tiny").rot, pair_kernel=kernel)
    torch.manual_seed(0)
    model = build_model(dataclasses.replace(preset("tiny"), rot=rot)).eval()
    proj = model.rot.proj
    assert proj.conv.weight.shape[-2:] == (kernel, kernel)
    q, r = torch.randn(2, 40, 8, 8), torch.randn(2, 40, 8, 8)
    cat = torch.cat([q, r], dim=1)
    expected = F.conv2d(cat, proj.conv.weight, proj.conv.bias, padding=kernel // 2)
    assert expected.shape == (2, proj.conv.out_channels, 8, 8)
    torch.testing.assert_close(proj(q, r), expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(proj.project_query(q) + proj.project_reference(r), expected)
    if kernel > 1:  # a reference feature reaches the neighbouring paired tokens
        r2 = r.clone()
        r2[:, :, 4, 4] += 1.0
        changed = (proj(q, r2) - proj(q, r)).abs().sum(dim=(0, 1)) > 0
        assert changed.sum() == 9 and changed[3:6, 3:6].all()
    with pytest.raises(ConfigError, match="pair_kernel"):
        dataclasses.replace(rot, pair_kernel=2)


def test_features_shapes_and_global_descriptor():
    model = make().eval()
    with torch.no_grad():
        f = model.extract(images(2))
        g = model.extract(images(2), with_global=True)
    assert f.trans.shape == (2, 112, 4, 4) and f.rot.shape == (2, 40, 8, 8)
    assert f.global_desc is None and g.global_desc.shape == (2, 1280)
    assert len(Features.cat([f, f])) == 4 and len(f.take(1)) == 1
    assert torch.equal(f.take(torch.tensor([1])).rot, f.rot[1:])


def test_pooled_branch_shortens_the_sequence():
    cfg = tiny(
        rot={
            "endpoint": "reduction_3",
            "pool": 2,
            "transformer": dataclasses.asdict(preset("tiny").rot.transformer),
        }
    )
    model = build_model(cfg).eval()
    with torch.no_grad():
        f = model.extract(images(1))
        out = model.relative_pose(f, f)
    assert f.rot.shape == (1, 40, 4, 4) and out["R"].shape == (1, 3, 3)
    assert model.rot.agg.pos().shape == (17, 32)


def test_unshuffled_branch_keeps_the_cells_of_each_block_as_channels():
    tf = dataclasses.asdict(preset("tiny").rot.transformer)
    rot = {"endpoint": "reduction_3", "pool": 2, "transformer": tf}
    avg = build_model(tiny(rot=rot)).eval()
    uns = build_model(tiny(rot={**rot, "pool_mode": "unshuffle"})).eval()
    x = images(2)
    with torch.no_grad():
        endpoint = avg.backbone(x, ("reduction_3",))["reduction_3"]  # (2, 40, 8, 8)
        fa, fu = avg.extract(x), uns.extract(x)
        out = uns.relative_pose(fu, fu.take(slice(1, 2)))
        staged = uns.relative_pose(fu, uns.project_reference(fu.take(slice(1, 2))))
    assert fa.rot.shape == (2, 40, 4, 4) and fu.rot.shape == (2, 160, 4, 4)
    # the four cells of block (0, 0) of channel 0, where average pooling keeps their mean only
    assert torch.equal(fu.rot[:, 0:4, 0, 0], endpoint[:, 0, 0:2, 0:2].reshape(2, 4))
    torch.testing.assert_close(fu.rot.view(2, 40, 4, 4, 4).mean(dim=2), fa.rot)
    assert uns.rot.agg.pos().shape == avg.rot.agg.pos().shape == (17, 32)
    assert out["R"].shape == (2, 3, 3) and torch.allclose(out["t"], staged["t"], atol=1e-6)
    with pytest.raises(ValueError, match=r"features\.rot must be \(B, 160, 4, 4\)"):
        uns.relative_pose(fa, fa)  # averaged maps into an unshuffling model


def test_unknown_pool_mode_is_refused():
    with pytest.raises(ConfigError, match="pool_mode 'max'"):
        tiny(rot={"endpoint": "reduction_3", "pool": 2, "pool_mode": "max"})


def test_bad_inputs_are_refused():
    model = make().eval()
    with pytest.raises(ValueError, match="images must be"):
        model.extract(torch.randn(1, 3, 32, 32))
    f2, f3 = model.extract(images(2)), model.extract(images(3))
    with pytest.raises(ValueError, match="broadcast"):
        model.relative_pose(f2, f3)
    with pytest.raises(ValueError, match=r"features\.trans"):
        model.relative_pose(Features(rot=f2.rot), f2)


def test_training_forward_reaches_every_trainable_parameter():
    model = make(backbone={"name": "efficientnet-lite0", "pretrained": True, "frozen_stages": 3})
    model.train()
    out = model(batch(2))
    (out["t"].sum() + out["rot_params"].sum()).backward()
    grads = {n: p.grad for n, p in model.named_parameters() if p.requires_grad}
    # reduction_4 is the deepest endpoint used: blocks 11.. and the head conv never run.
    skipped = tuple(f"backbone.net._blocks.{i}." for i in range(11, 16))
    skipped += ("backbone.net._conv_head.", "backbone.net._bn1.")
    for name, g in grads.items():
        never_run = name.startswith(skipped)
        assert (g is None) == never_run, name
    assert not any(p.requires_grad for p in model.backbone.net._blocks[4].parameters())


def test_builder_leaves_the_model_in_train_mode_on_cpu():
    model = make()
    assert model.training
    assert {p.device.type for p in model.parameters()} == {"cpu"}


def test_presets_are_frozen_and_yaml_copies_match():
    for name, cfg in PRESETS.items():
        assert load(ModelConfig, ROOT / "config" / "model" / f"{name}.yaml") == cfg
        assert preset(name) is cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        preset("paper").variant = "conv"  # type: ignore[misc]
    assert replace(preset("paper"), variant="conv").variant == "conv"
    assert preset("paper").variant == "transformer"


def test_paper_preset_matches_the_paper():
    cfg = preset("paper")
    for b in (cfg.trans, cfg.rot):
        t = b.transformer
        assert (t.d_model, t.layers, t.heads, t.ff, t.dropout) == (512, 6, 8, 2048, 0.1)
    assert (cfg.trans.endpoint, cfg.rot.endpoint) == ("reduction_4", "reduction_3")
    # The paper's maps as they are: no pooling, the 1×1 pair projection, no correlation volume.
    for b in (cfg.trans, cfg.rot):
        assert (b.pool, b.pair_kernel) == (1, 1)
    assert not cfg.correlation.enabled
    assert cfg.variant == "transformer" and cfg.backbone.name == "efficientnet-lite0"
    assert cfg.input_size == (224, 224) and cfg.rotation_repr == "6d"
    assert cfg.translation_frame == "reference"


def test_config_is_validated():
    with pytest.raises(ConfigError, match="unknown key"):
        replace(preset("tiny"), colour="red")
    with pytest.raises(ConfigError, match="multiples of 32"):
        tiny(input_size=[100, 100])
    with pytest.raises(ConfigError):
        tiny(variant="mlp")
