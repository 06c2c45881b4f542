"""The relative-pose stage under ONNX Runtime agrees with PyTorch on the shipped model, in both
pair orders and every broadcast; variants and precisions it does not run stay in PyTorch."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
import torch

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.model import onnx_graph
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.config import CorrelationConfig, preset
from relformer_ros.model.inference import InferenceModel
from relformer_ros.model.onnx_branches import OnnxBranches, supported
from relformer_ros.model.onnx_graph import OnnxGraphError
from relformer_ros.model.relformer import build_model
from relformer_ros.weights import default_model_path

# Stated tolerances against PyTorch fp32, per pair: the same fp32 arithmetic in another order
# (measured on the shipped model: ~5e-7 on t and the rotation parameters).
MAX_ROT_DEG, MAX_T_M = 0.01, 1e-3


@pytest.fixture(scope="module")
def shipped():
    model, _, _ = load_checkpoint(default_model_path())
    return model.eval()


@pytest.fixture(scope="module")
def engines(shipped, tmp_path_factory):
    cache = tmp_path_factory.mktemp("onnx")
    torch_engine = InferenceModel(shipped, "fp32", backend="torch")
    ort_engine = InferenceModel(shipped, "fp32", backend="onnxruntime", cache_dir=cache)
    return torch_engine, ort_engine


@pytest.fixture(scope="module")
def features(shipped, engines):
    g = torch.Generator().manual_seed(5)
    images = torch.randn(6, 3, *shipped.cfg.input_size, generator=g)
    return engines[0].extract(images)


def _agree(a: dict, b: dict) -> tuple[float, float]:
    rot = rotation_error_deg(a["R"].double().numpy(), b["R"].double().numpy())
    trans = (a["t"] - b["t"]).norm(dim=-1).numpy()
    for out in (a, b):
        assert out["t"].dtype == out["R"].dtype == torch.float32
    return float(np.max(rot)), float(np.max(trans))


def test_the_shipped_model_runs_both_stages_under_onnx_runtime(engines):
    torch_engine, ort_engine = engines
    assert (torch_engine.branches_backend, ort_engine.branches_backend) == (
        "torch",
        "onnxruntime",
    )
    assert ort_engine.describe() == "backbone onnxruntime, branches onnxruntime, fp32"


@pytest.mark.parametrize(("n_query", "n_ref"), [(1, 5), (4, 1), (3, 3), (1, 1)])
def test_relative_poses_agree_with_pytorch_in_every_broadcast(engines, features, n_query, n_ref):
    query, ref = features.take(slice(0, n_query)), features.take(slice(1, 1 + n_ref))
    outs = []
    for engine in engines:
        for reference in (ref, engine.project_reference(ref)):  # raw or cached projection
            outs.append(engine.relative_pose(query, reference))
    assert len(outs[0]["t"]) == max(n_query, n_ref)
    for out in outs[1:]:
        rot, trans = _agree(outs[0], out)
        assert rot <= MAX_ROT_DEG and trans <= MAX_T_M


def test_symmetric_poses_agree_and_reuse_a_forward_pass(engines, features):
    query, ref = features.take(0), features.take(slice(1, 4))
    results = []
    for engine in engines:
        projected = engine.project_reference(ref)
        both = engine.symmetric_relative_pose(query, ref, projected)
        forward = engine.relative_pose(query, projected)
        reused = engine.symmetric_relative_pose(query, ref, projected, forward=forward)
        for key in ("R", "t", "disagreement"):
            torch.testing.assert_close(both[key], reused[key], rtol=0, atol=1e-6)
        results.append(both)
    rot, trans = _agree(*results)
    assert rot <= MAX_ROT_DEG and trans <= MAX_T_M
    assert float((results[0]["disagreement"] - results[1]["disagreement"]).abs().max()) <= 2e-3


def test_pair_inputs_are_checked_like_the_pytorch_path(engines, features):
    _, ort_engine = engines
    with pytest.raises(ValueError, match="do not broadcast"):
        ort_engine.relative_pose(features.take(slice(0, 2)), features.take(slice(2, 5)))
    cut = dataclasses.replace(features.take(0), rot=features.rot[:1, :, :3])
    with pytest.raises(ValueError, match=r"query features\.rot must be"):
        ort_engine.relative_pose(cut, features.take(1))


def test_variants_and_precisions_it_does_not_run_stay_in_pytorch(shipped, tmp_path, caplog):
    with_volume = dataclasses.replace(preset("tiny"), correlation=CorrelationConfig(radius=1))
    model = build_model(with_volume).eval()
    assert supported(model) == "the correlation volume stays in PyTorch"
    with pytest.raises(OnnxGraphError, match="correlation"):
        OnnxBranches(model, 1, tmp_path)
    with caplog.at_level(logging.INFO, logger="relformer_ros.model.inference"):
        engine = InferenceModel(model, "fp32", backend="onnxruntime", cache_dir=tmp_path)
    assert (engine.backend, engine.branches_backend) == ("onnxruntime", "torch")
    assert "correlation volume stays in PyTorch" in caplog.text
    assert supported(build_model(dataclasses.replace(preset("tiny"), variant="baseline"))) == (
        "the baseline variant has no pair stage"
    )
    int8 = InferenceModel(shipped, "int8", backend="onnxruntime", cache_dir=tmp_path)
    assert (int8.backend, int8.branches_backend) == ("onnxruntime", "torch")


def test_a_foreign_branch_cache_is_rebuilt(shipped, tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(onnx_graph, "_CHECKED", {})
    path = OnnxBranches(shipped, 1, tmp_path).path
    other = build_model(shipped.cfg).eval()  # other branch weights, the same graph
    foreign = OnnxBranches(other, 1, tmp_path / "foreign").path
    path.write_bytes(foreign.read_bytes())
    onnx_graph._CHECKED.clear()
    with caplog.at_level(logging.WARNING, logger="relformer_ros.model.onnx_graph"):
        rebuilt = OnnxBranches(shipped, 1, tmp_path)
    assert "branches cache" in caplog.text and "rebuilding" in caplog.text
    assert rebuilt.path == path and path.read_bytes() != foreign.read_bytes()
