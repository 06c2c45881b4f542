"""The ONNX Runtime backbone agrees with PyTorch on the shipped model; its cache is keyed,
checked and rebuilt, never trusted; ``auto`` picks it and falls back cleanly."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.model import onnx_graph
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.inference import InferenceModel
from relformer_ros.model.onnx_backbone import OnnxBackbone, cache_key
from relformer_ros.model.onnx_graph import OnnxGraphError
from relformer_ros.weights import default_model_path

# Stated tolerances against PyTorch fp32, per pair: the same fp32 arithmetic in another order.
MAX_ROT_DEG, MAX_T_M, MAX_FEATURE = 0.01, 1e-3, 1e-3


@pytest.fixture(scope="module")
def shipped():
    model, _, _ = load_checkpoint(default_model_path())
    return model.eval()


@pytest.fixture()
def fresh(monkeypatch):
    """No session reused from an earlier test of this process."""
    monkeypatch.setattr(onnx_graph, "_CHECKED", {})


def _images(model, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, *model.cfg.input_size, generator=g)


def test_features_and_relative_poses_agree_with_pytorch(shipped, tmp_path, fresh):
    torch_engine = InferenceModel(shipped, "fp32", backend="torch")
    ort_engine = InferenceModel(shipped, "fp32", backend="onnxruntime", cache_dir=tmp_path)
    assert (torch_engine.backend, ort_engine.backend) == ("torch", "onnxruntime")
    assert not any(m.training for m in shipped.modules())  # the export left the model as it was
    x = _images(shipped, 6, 1)
    a, b = (e.extract(x, with_global=True) for e in (torch_engine, ort_engine))
    for name in ("trans", "rot", "match", "global_desc"):
        u, v = getattr(a, name), getattr(b, name)
        assert (u is None) == (v is None)
        if u is not None:
            assert u.shape == v.shape and v.dtype == torch.float32
            assert float((u - v).abs().max()) <= MAX_FEATURE, name
    poses = [
        e.relative_pose(f.take(slice(0, 3)), e.project_reference(f.take(slice(3, 6))))
        for e, f in ((torch_engine, a), (ort_engine, b))
    ]
    rot = np.asarray(
        rotation_error_deg(poses[0]["R"].double().numpy(), poses[1]["R"].double().numpy())
    )
    trans = (poses[0]["t"] - poses[1]["t"]).norm(dim=1).numpy()
    assert rot.max() <= MAX_ROT_DEG and trans.max() <= MAX_T_M


def test_cache_is_reused_and_keyed(shipped, tmp_path, fresh):
    first = OnnxBackbone(shipped.backbone, ("reduction_3",), shipped.cfg.input_size, 1, tmp_path)
    assert first.path.is_file()
    mtime = first.path.stat().st_mtime_ns
    onnx_graph._CHECKED.clear()
    again = OnnxBackbone(shipped.backbone, ("reduction_3",), shipped.cfg.input_size, 1, tmp_path)
    assert (
        again.path == first.path and again.path.stat().st_mtime_ns == mtime
    )  # loaded, not rebuilt
    # another endpoint set or other weights make another key
    other = ("reduction_3", "reduction_4")
    assert cache_key(shipped.backbone, other, shipped.cfg.input_size) != cache_key(
        shipped.backbone, ("reduction_3",), shipped.cfg.input_size
    )
    changed = type(shipped.backbone)(pretrained=False, input_size=shipped.cfg.input_size)
    assert cache_key(changed, ("reduction_3",), shipped.cfg.input_size) != cache_key(
        shipped.backbone, ("reduction_3",), shipped.cfg.input_size
    )


@pytest.mark.parametrize("damage", ["garbage", "truncated", "other_model"])
def test_a_damaged_or_foreign_cache_is_rebuilt(shipped, tmp_path, fresh, damage, caplog):
    eps, size = ("reduction_3",), shipped.cfg.input_size
    path = OnnxBackbone(shipped.backbone, eps, size, 1, tmp_path).path
    good = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"\x00not an onnx graph" * 100)
    elif damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    else:  # a valid graph of other weights under this key: it loads but disagrees
        foreign_dir = tmp_path / "foreign"
        other = type(shipped.backbone)(pretrained=False, input_size=size)
        path.write_bytes(OnnxBackbone(other, eps, size, 1, foreign_dir).path.read_bytes())
    onnx_graph._CHECKED.clear()
    with caplog.at_level(logging.WARNING, logger="relformer_ros.model.onnx_graph"):
        rebuilt = OnnxBackbone(shipped.backbone, eps, size, 1, tmp_path)
    assert "unusable" in caplog.text and "rebuilding" in caplog.text
    x = _images(shipped, 1, 2)
    with torch.no_grad():
        ref = shipped.backbone(x, eps)["reduction_3"]
    assert float((rebuilt(x)["reduction_3"] - ref).abs().max()) <= MAX_FEATURE
    assert path.read_bytes() != b"" and path.stat().st_size > len(good) // 2


def test_an_unwritable_cache_still_runs(shipped, tmp_path, fresh, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    with caplog.at_level(logging.WARNING, logger="relformer_ros.model.onnx_graph"):
        engine = InferenceModel(shipped, "fp32", backend="onnxruntime", cache_dir=blocker / "x")
    assert engine.backend == "onnxruntime" and "cannot cache" in caplog.text


def test_backend_selection(shipped, tmp_path, fresh, monkeypatch, caplog):
    with pytest.raises(ValueError, match="unknown inference backend 'tensorrt'"):
        InferenceModel(shipped, "fp32", backend="tensorrt")
    # bf16_full keeps PyTorch's native-bf16 backbone under auto
    assert InferenceModel(shipped, "bf16_full", bf16_native=True, backend="auto").backend == "torch"
    assert (
        InferenceModel(shipped, "fp32", backend="auto", cache_dir=tmp_path).backend == "onnxruntime"
    )

    def refuse(*args, **kwargs):
        raise OnnxGraphError("export refused for this test")

    monkeypatch.setattr(onnx_graph, "export_graph", refuse)
    onnx_graph._CHECKED.clear()
    with caplog.at_level(logging.WARNING):
        fallback = InferenceModel(shipped, "fp32", backend="auto", cache_dir=tmp_path / "empty")
    assert fallback.backend == "torch" and "using PyTorch" in caplog.text
    with pytest.raises(OnnxGraphError, match="export refused"):
        InferenceModel(shipped, "fp32", backend="onnxruntime", cache_dir=tmp_path / "empty2")
