"""The local-correlation extension: the volume itself, and a model that uses it end to end."""

import dataclasses

import pytest
import torch

from relformer_ros.config import ConfigError, from_dict, to_dict
from relformer_ros.model import ModelConfig, ProjectedReference, build_model, preset
from relformer_ros.model.checkpoint import load_checkpoint, save_checkpoint
from relformer_ros.model.config import CorrelationConfig
from relformer_ros.model.correlation import local_correlation, normalize_map, num_displacements
from relformer_ros.model.inference import InferenceModel
from relformer_ros.training.feature_bank import bank_key


def unit_map(b, c, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    return normalize_map(torch.randn(b, c, h, w, generator=g))


def correlating(radius=2, **changes) -> ModelConfig:
    cfg = dataclasses.replace(preset("tiny"), correlation=CorrelationConfig(radius=radius))
    return dataclasses.replace(cfg, **changes)


def test_volume_matches_the_definition_cell_by_cell():
    q, r = unit_map(2, 8, 5, 6, seed=1), unit_map(2, 8, 5, 6, seed=2)
    radius = 2
    vol = local_correlation(q, r, radius)
    assert vol.shape == (2, num_displacements(radius), 5, 6)
    size = 2 * radius + 1
    for b, i, j, dy, dx in [(0, 0, 0, 0, 0), (1, 2, 3, -2, 1), (0, 4, 5, 1, -2), (1, 0, 5, -1, 2)]:
        d = (dy + radius) * size + (dx + radius)
        ii, jj = i + dy, j + dx
        inside = 0 <= ii < 5 and 0 <= jj < 6
        expected = float((q[b, :, i, j] * r[b, :, ii, jj]).sum()) if inside else 0.0
        assert float(vol[b, d, i, j]) == pytest.approx(expected, abs=1e-6)


def test_a_shifted_copy_peaks_at_its_shift():
    q = unit_map(1, 16, 8, 8, seed=3)
    dy, dx, radius = 1, -2, 3
    # ref(i + dy, j + dx) = q(i, j): the content moved by (dy, dx) cells
    r = torch.roll(q, shifts=(dy, dx), dims=(2, 3))
    vol = local_correlation(q, r, radius)
    size = 2 * radius + 1
    expected = (dy + radius) * size + (dx + radius)
    interior = vol[0, :, 2:6, 3:6]  # cells whose shifted partner did not wrap around
    assert torch.all(interior.argmax(dim=0) == expected)
    assert torch.allclose(interior[expected], torch.ones_like(interior[expected]), atol=1e-5)


def test_one_query_broadcasts_against_k_references():
    q, refs = unit_map(1, 8, 4, 4, seed=4), unit_map(3, 8, 4, 4, seed=5)
    vol = local_correlation(q, refs, 1)
    for k in range(3):
        assert torch.allclose(vol[k], local_correlation(q, refs[k : k + 1], 1)[0])


def test_bad_volumes_are_refused():
    with pytest.raises(ValueError, match="radius"):
        local_correlation(unit_map(1, 4, 3, 3), unit_map(1, 4, 3, 3), 0)
    with pytest.raises(ValueError, match="do not pair"):
        local_correlation(unit_map(1, 4, 3, 3), unit_map(1, 5, 3, 3), 1)


def test_config_defaults_off_rejects_baseline_and_reads_old_dicts():
    assert not preset("paper").correlation.enabled  # the paper's model has none
    with pytest.raises(ConfigError, match="baseline"):
        correlating(variant="baseline")
    with pytest.raises(ConfigError, match="radius"):
        CorrelationConfig(radius=-1)
    with pytest.raises(ConfigError, match="endpoint"):
        CorrelationConfig(radius=1, endpoint="reduction_9")
    old = to_dict(preset("cpu"))
    del old["correlation"]  # a checkpoint written before the extension existed
    assert from_dict(ModelConfig, old) == preset("cpu")


@pytest.mark.parametrize("variant", ["transformer", "conv"])
def test_model_stages_agree_and_the_volume_matters(variant):
    torch.manual_seed(0)
    model = build_model(correlating(variant=variant)).eval()
    g = torch.Generator().manual_seed(7)
    imgs = torch.randn(4, 3, 64, 64, generator=g)
    with torch.no_grad():
        feats = model.extract(imgs)
        assert feats.match.shape == (4, 112, 4, 4)
        norms = feats.match.norm(dim=1)
        assert torch.allclose(norms, torch.ones_like(norms), atol=1e-4)
        query, refs = feats.take(0), feats.take(slice(1, 4))
        direct = model.relative_pose(query, refs)
        projected = model.project_reference(refs)
        assert isinstance(projected, ProjectedReference) and projected.match is not None
        staged = model.relative_pose(query, projected)
        assert torch.allclose(direct["t"], staged["t"], atol=1e-6)
        assert torch.allclose(direct["R"], staged["R"], atol=1e-6)
        # the volume reaches the output: another reference match map changes the pose
        other = dataclasses.replace(refs, match=refs.match.flip(dims=(2,)))
        assert not torch.allclose(model.relative_pose(query, other)["t"], direct["t"])
        with pytest.raises(ValueError, match=r"features\.match"):
            model.relative_pose(query, dataclasses.replace(refs, match=None))


def test_inference_precisions_carry_the_correlation(tmp_path):
    torch.manual_seed(0)
    model = build_model(correlating()).eval()
    imgs = torch.randn(3, 3, 64, 64, generator=torch.Generator().manual_seed(8))
    fp32 = InferenceModel(model, "fp32")
    bf16 = InferenceModel(model, "bf16", bf16_native=True)
    feats = fp32.extract(imgs)
    a = fp32.relative_pose(feats.take(0), feats.take(slice(1, 3)))
    b = bf16.relative_pose(feats.take(0), bf16.project_reference(feats.take(slice(1, 3))))
    assert torch.allclose(a["t"], b["t"], atol=0.05)
    # a checkpoint restores the extension and its weights
    save_checkpoint(tmp_path / "corr.pt", model)
    loaded, _, _ = load_checkpoint(tmp_path / "corr.pt")
    assert loaded.cfg.correlation.radius == 2
    c = InferenceModel(loaded, "fp32").relative_pose(feats.take(0), feats.take(slice(1, 3)))
    assert torch.equal(a["t"], c["t"])


def test_feature_cache_key_tracks_the_correlation_map(tmp_path):
    plain, corr = preset("tiny"), correlating()
    assert bank_key(plain, [], 1, 0) != bank_key(corr, [], 1, 0)
    wider = dataclasses.replace(corr, correlation=CorrelationConfig(radius=4))
    assert bank_key(corr, [], 1, 0) == bank_key(wider, [], 1, 0)  # same stored map
    pooled = dataclasses.replace(corr, correlation=CorrelationConfig(radius=2, pool=2))
    assert bank_key(corr, [], 1, 0) != bank_key(pooled, [], 1, 0)
