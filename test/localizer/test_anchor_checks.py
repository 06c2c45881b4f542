"""Crafted anchor files with a valid checksum: every malformed field is refused by ``load`` with
one line naming the anchor and the field, and the anchors, the map and the id counter are
exactly as before; a well-formed file still loads bit for bit."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import torch
from anchor_files import anchor_state, craft

from relformer_ros.localizer.anchors import MAX_ANCHOR_ID, AnchorError
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.persistence import AnchorFileError

CFG = LocalizerConfig(threads=1, inference_precision="fp32")


@pytest.fixture(scope="module")
def saved(tiny_model, tiny_frames, tmp_path_factory):
    """(anchor file of four anchors with local features and a map, its localizer); the images
    are noise, big enough for plenty of ORB keypoints (the rendered tiny frames have ~1)."""
    _, poses, _ = tiny_frames
    rng = np.random.default_rng(3)
    loc = Localizer(tiny_model, CFG, model_fingerprint="tiny-a")
    for i in (0, 3, 6, 9):
        loc.add_anchor(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), poses[i])
    assert all(len(a.local_features) >= 20 for a in loc.anchors())
    path = loc.save(tmp_path_factory.mktemp("checks") / "good.pt")
    return path, loc


@pytest.fixture
def loaded(saved, tiny_model, tiny_frames):
    """A localizer that holds two anchors of its own (ids 1, 2; next id 3)."""
    images, poses, _ = tiny_frames
    loc = Localizer(tiny_model, CFG, model_fingerprint="tiny-a")
    for i in (1, 2):
        loc.add_anchor(images[i], poses[i])
    return loc


def _anchor(payload, i=1):
    return payload["anchors"][i]


def _set_pose(value):
    def edit(p):
        pose = _anchor(p)["world_from_cam"].clone()
        pose[0, 0] = value
        _anchor(p)["world_from_cam"] = pose

    return edit


def _scale_rotation(p):
    _anchor(p)["world_from_cam"] = _anchor(p)["world_from_cam"] @ torch.diag(
        torch.tensor([2.0, 1.0, 1.0, 1.0], dtype=torch.float64)
    )


def _short_descriptor(p):
    _anchor(p)["descriptor"] = _anchor(p)["descriptor"][:-1].clone()


def _duplicate_id(p):
    _anchor(p, 2)["id"] = _anchor(p, 1)["id"]


def _feature_shape(p):
    trans = _anchor(p)["features"]["trans"]
    _anchor(p)["features"]["trans"] = trans[..., :-1].clone()


def _nan_feature(p):
    rot = _anchor(p)["features"]["rot"].clone()
    rot.view(-1)[0] = math.nan
    _anchor(p)["features"]["rot"] = rot


def _keypoints_shape(p):
    local = _anchor(p)["local_features"]
    local["keypoints"] = local["keypoints"][:-1].clone()


def _depth_points_shape(p):
    n = len(_anchor(p)["local_features"]["keypoints"])
    _anchor(p)["depth_points"] = torch.zeros((n + 1, 3), dtype=torch.float64)


def _map_points_shape(p):
    entry = p["map"]["points"][0]
    entry[1] = entry[1][:-1].clone()


def _map_edge_rows(p):
    a, b = _anchor(p, 0)["id"], _anchor(p, 1)["id"]
    p["map"]["edges"].append([a, b, torch.tensor([[10**6, 0]], dtype=torch.int32)])


def _id_not_int(p):
    _anchor(p)["id"] = "2"


def _zero_id(p):
    _anchor(p)["id"] = 0


def _id_past_the_interfaces(p):
    _anchor(p)["id"] = MAX_ANCHOR_ID + 1  # uint32 anchor_id / int32 marker ids cannot hold it


def _next_id_past_the_interfaces(p):
    p["next_id"] = MAX_ANCHOR_ID + 2


def _bad_camera(p):
    _anchor(p)["intrinsics"] = [640, 480, -1.0, 500.0, 320.0, 240.0]


def _features_missing(p):
    del _anchor(p)["features"]["rot"]


def _record_not_a_dict(p):
    p["anchors"][1] = [1, 2, 3]


CRAFTED = [
    pytest.param(_set_pose(math.nan), "anchor .*: pose contains NaN or inf", id="NaN pose"),
    pytest.param(_set_pose(math.inf), "pose contains NaN or inf", id="inf pose"),
    pytest.param(_scale_rotation, "rotation is not orthonormal", id="non-rigid rotation"),
    pytest.param(_short_descriptor, r"descriptor has \d+ values, the model's", id="short desc"),
    pytest.param(_duplicate_id, "duplicate anchor id", id="duplicate ids"),
    pytest.param(_feature_shape, "feature trans has shape", id="feature shape"),
    pytest.param(_nan_feature, "feature rot contains NaN", id="NaN feature"),
    pytest.param(_features_missing, "features must hold exactly", id="feature missing"),
    pytest.param(_keypoints_shape, "local features: keypoints", id="keypoints vs descriptors"),
    pytest.param(_depth_points_shape, "depth_points must be", id="depth points shape"),
    pytest.param(_map_points_shape, "anchor map: .*points", id="map points shape"),
    pytest.param(_map_edge_rows, "anchor map: edge .*out of range", id="map edge rows"),
    pytest.param(_id_not_int, "anchor record 1: id is not an integer", id="id not an int"),
    pytest.param(_zero_id, "anchor record 1: id is not an integer", id="id 0"),
    pytest.param(
        _id_past_the_interfaces, r"id is not an integer in \[1, 2147483647\]", id="id 2^31"
    ),
    pytest.param(_next_id_past_the_interfaces, "next_id is not an integer", id="next_id 2^31+1"),
    pytest.param(_bad_camera, "intrinsics: focal lengths must be positive", id="bad camera"),
    pytest.param(_record_not_a_dict, "anchor record 1 is not a record", id="record not a dict"),
]


@pytest.mark.parametrize(("edit", "expected"), CRAFTED)
def test_a_crafted_file_is_refused_and_changes_nothing(saved, loaded, tmp_path, edit, expected):
    good, _ = saved
    bad = craft(good, tmp_path / "crafted.pt", edit)
    before = anchor_state(loaded)
    with pytest.raises(AnchorFileError, match=expected) as refused:
        loaded.load(bad)
    message = str(refused.value)
    assert "\n" not in message and message.startswith(f"{bad}: "), message
    assert anchor_state(loaded) == before
    # the localizer still works and counts on: the next id is the one it had
    assert loaded.add_anchor(np.zeros((60, 80, 3), np.uint8), np.eye(4))[0].id == 3


def test_the_descriptor_check_follows_the_model_not_the_file(saved, tiny_model):
    good, source = saved
    layout = source.anchor_layout()
    first = next(iter(source.anchors()))
    assert layout.descriptor_size == first.descriptor.shape[0]
    assert dict(layout.feature_shapes)["trans"] == tuple(first.features.trans.shape[1:])
    fresh = Localizer(tiny_model, CFG, model_fingerprint="tiny-a")
    assert fresh.load(good) == 4
    assert anchor_state(fresh)[:3] == anchor_state(source)[:3]


def test_a_file_of_another_model_skips_the_model_shapes_when_reencoding(
    saved, tiny_model, tmp_path
):
    """Its features are recomputed, so another descriptor length is no reason to refuse it;
    its poses and ids are still checked."""
    good, _ = saved
    other = Localizer(tiny_model, CFG, model_fingerprint="tiny-b")
    assert other.load(craft(good, tmp_path / "short.pt", _short_descriptor), reencode=True) == 4
    with pytest.raises(AnchorFileError, match="pose contains NaN"):
        other.load(craft(good, tmp_path / "nan.pt", _set_pose(math.nan)), reencode=True)
    assert len(other.buffer) == 4


def test_when_the_ids_are_used_up_an_add_is_refused_and_changes_nothing(saved, loaded, tmp_path):
    """A file may hold the last id the ROS interfaces can carry; then no add gets an id above it."""
    good, _ = saved

    def last_ids(p):
        old = _anchor(p, 3)["id"]
        _anchor(p, 3)["id"] = MAX_ANCHOR_ID
        p["next_id"] = MAX_ANCHOR_ID + 1
        renamed = {old: MAX_ANCHOR_ID}  # the map names the anchor too
        for e in p["map"]["edges"]:
            e[0], e[1] = renamed.get(e[0], e[0]), renamed.get(e[1], e[1])
        for entry in p["map"]["points"]:
            entry[0] = renamed.get(entry[0], entry[0])

    loaded.load(craft(good, tmp_path / "last.pt", last_ids))
    assert MAX_ANCHOR_ID in loaded.buffer.ids
    before = anchor_state(loaded)
    with pytest.raises(AnchorError, match="anchor ids are used up"):
        loaded.add_anchor(np.zeros((60, 80, 3), np.uint8), np.eye(4))
    assert anchor_state(loaded) == before


def _image_png(data: bytes):
    def edit(p):
        _anchor(p)["image_png"] = torch.frombuffer(bytearray(data), dtype=torch.uint8)

    return edit


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG signature and IHDR chunk claiming ``width`` x ``height`` RGB pixels, no data."""
    ihdr = b"IHDR" + width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    return (
        b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + ihdr + zlib.crc32(ihdr).to_bytes(4, "big")
    )


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        pytest.param(
            b"\x00secret file contents" * 8, "image_png is not a PNG image$", id="not PNG"
        ),
        pytest.param(b"\xff\xd8\xff\xe0" + bytes(200), "image_png is not a PNG image$", id="JPEG"),
        pytest.param(_png_claiming(20000, 20000), "claims 20000x20000 pixels", id="PNG bomb"),
    ],
)
def test_a_kept_image_that_is_no_png_or_too_large_is_refused(
    saved, loaded, tmp_path, data, expected
):
    """Before: the header was not looked at, and a re-encode or a re-extraction with another
    feature backend decoded it: ``cv2.error`` from ``cvtColor`` (the node: an internal error),
    or a decoder allocating the whole claimed image."""
    good, _ = saved
    before = anchor_state(loaded)
    with pytest.raises(AnchorFileError, match=expected) as refused:
        loaded.load(craft(good, tmp_path / "kept.pt", _image_png(data)))
    assert "secret" not in str(refused.value)  # the file's bytes are not quoted
    assert anchor_state(loaded) == before


def test_a_kept_png_that_does_not_decode_is_refused_when_reencoded(saved, tiny_model, tmp_path):
    """A valid header with broken data passes the checks; decoding it refuses the file then."""
    good, _ = saved
    broken = _png_claiming(64, 64) + bytes(100)
    other = Localizer(tiny_model, CFG, model_fingerprint="tiny-b")
    with pytest.raises(AnchorFileError, match=r"anchor \d+: image_png does not decode"):
        other.load(craft(good, tmp_path / "broken.pt", _image_png(broken)), reencode=True)
    assert len(other.buffer) == 0
