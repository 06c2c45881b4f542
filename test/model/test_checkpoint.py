"""Checkpoints: exact round trip, stable fingerprint, and a clear refusal of bad files."""

import pytest
import torch

from relformer_ros.config import replace, to_dict
from relformer_ros.model import (
    CheckpointError,
    build_model,
    load_checkpoint,
    preset,
    save_checkpoint,
)
from relformer_ros.model.checkpoint import FORMAT_VERSION, fingerprint, update_extra


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    torch.manual_seed(0)
    cfg = replace(preset("tiny"), rotation_repr="quat", translation_frame="world")
    model = build_model(cfg)
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    fp = save_checkpoint(path, model, extra={"step": 7, "metrics": {"median_deg": 3.5}})
    return model, cfg, path, fp


def inputs():
    g = torch.Generator().manual_seed(5)
    return {
        "query": torch.randn(2, 3, 64, 64, generator=g),
        "reference": torch.randn(2, 3, 64, 64, generator=g),
    }


def test_round_trip_rebuilds_the_exact_model(saved, tmp_path):
    model, cfg, path, fp = saved
    loaded, cfg2, meta = load_checkpoint(path)
    assert cfg2 == cfg and loaded.cfg == cfg
    assert meta["fingerprint"] == fp and meta["format_version"] == FORMAT_VERSION
    assert meta["extra"] == {"step": 7, "metrics": {"median_deg": 3.5}}
    model.eval()
    loaded.eval()
    with torch.no_grad():
        a, b = model(inputs()), loaded(inputs())
    for k in a:
        assert torch.equal(a[k], b[k])
    # Same weights, same fingerprint; no temporary files left behind.
    assert save_checkpoint(tmp_path / "again.pt", loaded) == fp
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.pt"]


def test_loading_never_needs_backbone_weight_files(saved, tmp_path):
    _, cfg, _, _ = saved
    b0 = replace(cfg, backbone={"name": "efficientnet-b0", "pretrained": False})
    m = build_model(b0)
    path = tmp_path / "b0.pt"
    # As if trained from a local B0 file that is gone now.
    m.cfg = replace(b0, backbone={"name": "efficientnet-b0", "weights_path": "/nowhere/b0.pth"})
    save_checkpoint(path, m)
    loaded, cfg2, _ = load_checkpoint(path)
    assert cfg2.backbone.weights_path == "/nowhere/b0.pth"
    assert torch.equal(loaded.backbone.net._conv_stem.weight, m.backbone.net._conv_stem.weight)


def _payload(path):
    return torch.load(path, weights_only=True)


def _resave(payload, path, refingerprint=True):
    if refingerprint:
        payload["fingerprint"] = fingerprint(payload["config"], payload["state_dict"])
    torch.save(payload, path)
    return path


def test_corrupt_files_are_refused(saved, tmp_path):
    _, _, path, _ = saved
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path / "junk.pt")
    # text that torch's legacy reader took for a pickle: it said "KeyError: '101'"
    (tmp_path / "text.pt").write_bytes(b"hello world 101")
    with pytest.raises(CheckpointError, match=r"not a complete zip archive \(torch.save"):
        load_checkpoint(tmp_path / "text.pt")
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.pt")
    p = _payload(path)
    p["state_dict"]["trans.head.out.bias"] = p["state_dict"]["trans.head.out.bias"] + 1e-3
    with pytest.raises(CheckpointError, match="fingerprint mismatch"):
        load_checkpoint(_resave(p, tmp_path / "edited.pt", refingerprint=False))


def test_wrong_format_or_version_is_refused(saved, tmp_path):
    _, _, path, _ = saved
    p = _payload(path)
    p["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(CheckpointError, match="format version"):
        load_checkpoint(_resave(p, tmp_path / "v.pt"))
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"not a relformer_ros.model checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    p = _payload(path)
    p["format_version"] = True  # == 1 in Python, but not a version number
    with pytest.raises(CheckpointError, match="format version True"):
        load_checkpoint(_resave(p, tmp_path / "bool.pt"))


def test_weights_that_do_not_fit_are_refused(saved, tmp_path):
    _, _, path, _ = saved
    p = _payload(path)
    del p["state_dict"]["rot.agg.token"]
    with pytest.raises(CheckpointError, match=r"missing \['rot.agg.token'\]"):
        load_checkpoint(_resave(p, tmp_path / "missing.pt"))
    p = _payload(path)
    p["state_dict"]["extra.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointError, match=r"unexpected \['extra.weight'\]"):
        load_checkpoint(_resave(p, tmp_path / "unexpected.pt"))
    p = _payload(path)
    p["state_dict"]["trans.head.out.bias"] = torch.zeros(4)
    with pytest.raises(CheckpointError, match=r"shape mismatch.*trans.head.out.bias"):
        load_checkpoint(_resave(p, tmp_path / "shape.pt"))
    p = _payload(path)
    p["config"]["rotation_repr"] = "6d"  # the weights are for a 4D quaternion head
    with pytest.raises(CheckpointError, match=r"shape mismatch.*rot.head.out"):
        load_checkpoint(_resave(p, tmp_path / "config.pt"))
    p = _payload(path)
    p["config"]["colour"] = "red"
    with pytest.raises(CheckpointError, match="stored config is invalid"):
        load_checkpoint(_resave(p, tmp_path / "badcfg.pt"))
    p = _payload(path)
    p["state_dict"]["trans.head.out.bias"] = p["state_dict"]["trans.head.out.bias"].half()
    with pytest.raises(CheckpointError, match=r"dtype mismatch.*trans.head.out.bias.*float16"):
        load_checkpoint(_resave(p, tmp_path / "dtype.pt"))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: None, "stored config is not a mapping: NoneType"),
        (lambda c: {**c, "trans": None}, r"sections that are not mappings: \['trans'\]"),
        (
            lambda c: {**c, "rot": {**c["rot"], "transformer": None}},
            r"not mappings: \['rot.transformer'\]",
        ),
    ],
)
def test_a_missing_config_section_is_refused_not_defaulted(saved, tmp_path, edit, message):
    """from_dict reads None as "use the defaults": for a checkpoint that would be the paper
    model, refused later with a misleading weight error (or not at all)."""
    _, _, path, _ = saved
    p = _payload(path)
    p["config"] = edit(p["config"])
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(_resave(p, tmp_path / "section.pt"))


def test_expected_config_must_match(saved):
    _, cfg, path, _ = saved
    load_checkpoint(
        path, expected=replace(cfg, backbone={**to_dict(cfg.backbone), "pretrained": False})
    )
    with pytest.raises(CheckpointError, match="rotation_repr: expected '6d', stored 'quat'"):
        load_checkpoint(path, expected=replace(cfg, rotation_repr="6d"))


def test_save_refuses_non_plain_extra_and_foreign_config(saved, tmp_path):
    model, _, _, _ = saved
    with pytest.raises(CheckpointError, match=r"extra.obj"):
        save_checkpoint(tmp_path / "x.pt", model, extra={"obj": object()})
    with pytest.raises(CheckpointError, match="differs"):
        save_checkpoint(tmp_path / "y.pt", model, cfg=preset("paper"))
    assert not list(tmp_path.iterdir())


def test_update_extra_keeps_an_older_files_config_and_fingerprint(saved, tmp_path):
    """A file written before a config field existed (here: without ``correlation``) loads with
    the field's default; adding to its ``extra`` (e.g. a calibration) must not re-serialise the
    config, which would add the field and change the fingerprint anchor files are checked
    against."""
    _, _, path, _ = saved
    payload = _payload(path)
    del payload["config"]["correlation"]
    old = _resave(payload, tmp_path / "old.pt")
    _, _, meta = load_checkpoint(old)
    before = old.read_bytes()
    fp = update_extra(old, {"calibration": {"position_sigma_m": 0.5}})
    after = _payload(old)
    assert fp == meta["fingerprint"] == after["fingerprint"]
    assert "correlation" not in after["config"] and after["config"] == payload["config"]
    assert after["extra"] == {**payload["extra"], "calibration": {"position_sigma_m": 0.5}}
    assert all(torch.equal(after["state_dict"][k], v) for k, v in payload["state_dict"].items())
    assert load_checkpoint(old)[2]["extra"]["calibration"] == {"position_sigma_m": 0.5}
    # to another file: the source is left as it was
    copy = tmp_path / "copy.pt"
    snapshot = old.read_bytes()
    assert update_extra(old, {"note": "x"}, output=copy) == fp
    assert old.read_bytes() == snapshot and load_checkpoint(copy)[2]["extra"]["note"] == "x"
    assert before != snapshot


def test_update_extra_refuses_bad_files_and_values_without_writing(saved, tmp_path):
    _, _, path, _ = saved
    edited = _payload(path)
    edited["extra"] = {"a": 1}
    bad = _resave(edited, tmp_path / "edited.pt", refingerprint=False)
    bad.write_bytes(bad.read_bytes()[:-100])  # truncated
    snapshot = bad.read_bytes()
    with pytest.raises(CheckpointError, match="unreadable"):
        update_extra(bad, {"b": 2})
    assert bad.read_bytes() == snapshot
    good = tmp_path / "good.pt"
    good.write_bytes(path.read_bytes())
    with pytest.raises(CheckpointError, match="extra"):
        update_extra(good, {"b": object()})
    assert good.read_bytes() == path.read_bytes()
