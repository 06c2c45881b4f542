"""Localizer mechanics with a tiny model: anchors, batched inference, persistence, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from relformer_ros.geometry.poses import apply_relative_pose
from relformer_ros.localizer.anchors import AnchorError, BufferConfig
from relformer_ros.localizer.fusion import FusionConfig
from relformer_ros.localizer.localizer import Localized, Localizer, LocalizerConfig, NotLocalized
from relformer_ros.localizer.persistence import AnchorFileError
from relformer_ros.localizer.preprocess import ImageError
from relformer_ros.model.calibration import Calibration, TranslationShrink
from relformer_ros.model.config import CorrelationConfig, preset
from relformer_ros.model.relformer import build_model
from relformer_ros.model.symmetric import combine_directions


def _add(loc, images, poses, idx, intr=None):
    return [loc.add_anchor(images[i], poses[i], intrinsics=intr)[0].id for i in idx]


def _state(loc):
    return [
        (a.id, a.world_from_cam.tobytes(), a.features.trans.numpy().tobytes())
        for a in loc.anchors()
    ]


@pytest.mark.parametrize(
    ("symmetric", "shrink"),
    [(True, None), (False, None), (True, TranslationShrink(0.7, 0.05))],
    ids=["symmetric", "forward", "symmetric-calibrated-shrink"],
)
def test_localize_uses_the_top_k_anchors_in_one_batched_pass(
    localizer, tiny_frames, tiny_model, symmetric, shrink
):
    cfg = dataclasses.replace(localizer.cfg, symmetric=symmetric)
    calibration = None
    if shrink is not None:  # a calibrated model: its shrink applies to every candidate
        calibration = Calibration(0.3, 8.0, 400, ("v",), "val", "overlap", 0.3, 6.0, True, shrink)
    localizer = Localizer(tiny_model, cfg, calibration=calibration)
    images, poses, intr = tiny_frames
    ids = _add(localizer, images, poses, range(0, 10, 2), intr)
    result = localizer.localize(images[11], intr, stamp_ns=123)
    assert isinstance(result, Localized) and result.localized
    assert result.stamp_ns == 123 and result.frame_id == "map"
    assert len(result.anchor_ids) == 3 and set(result.anchor_ids) <= set(ids)
    assert list(result.similarities) == sorted(result.similarities, reverse=True)
    assert result.covariance.shape == (6, 6)
    assert {"backbone", "retrieval", "relative_pose", "fusion", "total"} <= set(result.timings_ms)
    # the cached, pre-projected anchor path equals running the model on the raw pair (and, when
    # symmetric, on the swapped pair too, the two combined)
    x_q = localizer.preprocess(images[11], intr)[None]
    with torch.no_grad():
        q = tiny_model.extract(x_q)
        for anchor_id, cand in zip(result.anchor_ids, result.candidates, strict=True):
            anchor = localizer.buffer.get(anchor_id)
            ref = anchor.features.map(lambda t: t.float())
            out = tiny_model.relative_pose(q, ref)
            if symmetric:
                back = tiny_model.relative_pose(ref, q)
                out = combine_directions(out, back, "reference", shrink)
            R, t = out["R"][0].double().numpy(), out["t"][0].double().numpy()
            expect = apply_relative_pose(anchor.world_from_cam, R, t, frame="reference")
            np.testing.assert_allclose(cand, expect, atol=2e-3)


def test_new_settings_keep_the_model_calibration(tiny_model, tiny_frames):
    # the node swaps in a new LocalizerConfig on every parameter change: the calibrated error
    # and shrink must survive it, or the covariance falls back to the configured model error
    shrink = TranslationShrink(0.7, 0.05)
    cal = Calibration(0.61, 8.7, 400, ("v",), "val", "overlap", 0.9, 9.0, True, shrink)
    loc = Localizer(tiny_model, LocalizerConfig(threads=1, inference_precision="fp32"), "t", cal)
    images, poses, intr = tiny_frames
    _add(loc, images, poses, [0])
    before = loc.localize(images[1], intr)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=5, fusion=FusionConfig())
    fusion = loc.cfg.fusion
    assert (fusion.model_position_sigma_m, fusion.model_rotation_sigma_deg) == (0.61, 8.7)
    assert loc.cfg.top_k == 5 and loc.translation_shrink == shrink
    np.testing.assert_allclose(loc.localize(images[1], intr).covariance, before.covariance)
    loc.cfg = dataclasses.replace(loc.cfg, symmetric=False)  # the shrink is for symmetric only
    assert loc.translation_shrink is None and loc.cfg.fusion.model_position_sigma_m == 0.61


def test_retrieve_returns_the_anchors_localize_fuses(localizer, tiny_frames):
    images, poses, intr = tiny_frames
    assert localizer.retrieve(images[11], intr) == ((), ())
    _add(localizer, images, poses, range(0, 10, 2), intr)
    ids, sims = localizer.retrieve(images[11], intr)
    result = localizer.localize(images[11], intr)
    assert ids == result.anchor_ids
    np.testing.assert_allclose(sims, result.similarities, atol=1e-6)


def test_not_localized_reasons(localizer, tiny_frames):
    images, poses, _ = tiny_frames
    assert localizer.localize(images[0]).reason == "no anchors"
    _add(localizer, images, poses, [0, 1])
    strict = Localizer(
        localizer.model, LocalizerConfig(min_similarity=1.01, threads=1, inference_precision="fp32")
    )
    _add(strict, images, poses, [0])
    result = strict.localize(images[5])
    assert isinstance(result, NotLocalized) and "below 1.01" in result.reason


def test_save_kill_load_restores_the_buffer_bit_for_bit(
    localizer, tiny_frames, tmp_path, tiny_model
):
    images, poses, intr = tiny_frames
    _add(localizer, images, poses, range(6), intr)
    localizer.remove_anchor(3)
    path = localizer.save(tmp_path / "anchors.pt")
    fresh = Localizer(
        tiny_model,
        LocalizerConfig(threads=1, inference_precision="fp32"),
        model_fingerprint="tiny-a",
    )
    assert fresh.load(path) == 5
    assert _state(fresh) == _state(localizer)
    for a, b in zip(fresh.anchors(), localizer.anchors(), strict=True):
        assert np.array_equal(a.descriptor, b.descriptor) and a.intrinsics == b.intrinsics
        assert a.image_png == b.image_png and np.array_equal(a.thumbnail, b.thumbnail)
    r1, r2 = localizer.localize(images[9], intr), fresh.localize(images[9], intr)
    assert r1.anchor_ids == r2.anchor_ids
    np.testing.assert_array_equal(r1.world_from_cam, r2.world_from_cam)
    # ids are never reused after a reload
    assert fresh.add_anchor(images[7], poses[7])[0].id == 7


def test_reloading_an_older_file_never_hands_out_an_id_again(localizer, tiny_frames, tmp_path):
    """Ids issued after a save stay issued when that file is loaded back: a client holding
    one never sees it name another anchor. Before, the ids went back to the file's."""
    images, poses, intr = tiny_frames
    _add(localizer, images, poses, range(3), intr)
    path = localizer.save(tmp_path / "anchors.pt")
    later = localizer.add_anchor(images[4], poses[4])[0].id
    assert localizer.load(path) == 3 and later not in localizer.buffer
    assert localizer.add_anchor(images[5], poses[5])[0].id == later + 1


def test_bad_anchor_files_are_refused_and_the_buffer_is_kept(
    localizer, tiny_frames, tmp_path, tiny_model
):
    images, poses, _ = tiny_frames
    _add(localizer, images, poses, range(3))
    good = localizer.save(tmp_path / "a.pt")
    before = _state(localizer)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    flipped = tmp_path / "flipped.pt"
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    flipped.write_bytes(bytes(data))
    foreign = tmp_path / "foreign.txt"
    foreign.write_text("not an anchor file")
    for path, msg in ((truncated, "unreadable"), (foreign, "unreadable"),
                      (tmp_path / "missing.pt", "no such")):  # fmt: skip
        with pytest.raises(AnchorFileError, match=msg):
            localizer.load(path)
        assert _state(localizer) == before
    with pytest.raises(AnchorFileError, match=r"checksum|unreadable"):
        localizer.load(flipped)
    other = Localizer(
        tiny_model,
        LocalizerConfig(threads=1, inference_precision="fp32"),
        model_fingerprint="tiny-b",
    )
    with pytest.raises(AnchorFileError, match="made by model"):
        other.load(good)
    assert other.load(good, reencode=True) == 3
    other_frame = Localizer(
        tiny_model,
        LocalizerConfig(map_frame="odom", threads=1, inference_precision="fp32"),
        "tiny-a",
    )
    with pytest.raises(AnchorFileError, match="frame 'map'"):
        other_frame.load(good)
    small = Localizer(
        tiny_model,
        LocalizerConfig(threads=1, inference_precision="fp32", buffer=BufferConfig(capacity=2)),
        "tiny-a",
    )
    _add(small, images, poses, [5])
    kept = _state(small)
    with pytest.raises(AnchorFileError, match="holds 3 anchors, more than the buffer's capacity 2"):
        small.load(good)
    assert _state(small) == kept
    # a path the file system refuses to look at (here: a name too long) is a clear error too
    with pytest.raises(AnchorFileError, match="cannot read anchor file"):
        localizer.load(tmp_path / ("x" * 300) / "a.pt")
    assert _state(localizer) == before


def test_saving_into_a_missing_parent_that_is_a_file_fails_cleanly(
    localizer, tiny_frames, tmp_path
):
    images, poses, _ = tiny_frames
    _add(localizer, images, poses, range(2))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    previous = localizer.save(tmp_path / "keep.pt").read_bytes()
    with pytest.raises(AnchorFileError, match="cannot write"):
        localizer.save(blocker / "a.pt")
    assert len(localizer.buffer) == 2
    assert (tmp_path / "keep.pt").read_bytes() == previous
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("image", "msg"),
    [
        (np.zeros((0, 0, 3), np.uint8), "too small"),
        (np.zeros((8, 8, 3), np.uint8), "too small"),
        (np.zeros((9000, 20, 3), np.uint8), "too large"),
        (np.zeros((64, 64), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((64, 64, 4), np.uint8), r"\(H, W, 3\)"),
        (np.zeros((64, 64, 3), np.float32), "uint8"),
    ],
)
def test_bad_images_are_refused_and_the_buffer_is_unchanged(localizer, tiny_frames, image, msg):
    images, poses, _ = tiny_frames
    _add(localizer, images, poses, [0])
    before = _state(localizer)
    with pytest.raises(ImageError, match=msg):
        localizer.add_anchor(image, poses[1])
    with pytest.raises(ImageError, match=msg):
        localizer.localize(image)
    assert _state(localizer) == before


def test_bad_poses_and_frames_are_refused(localizer, tiny_frames):
    images, poses, _ = tiny_frames
    nan = poses[0].copy()
    nan[0, 3] = np.nan
    scaled = poses[0].copy()
    scaled[:3, :3] *= 1.2
    for pose, msg in ((nan, "NaN"), (scaled, "orthonormal"), (poses[0][:3], r"\(4, 4\)")):
        with pytest.raises(AnchorError, match=msg):
            localizer.add_anchor(images[0], pose)
    with pytest.raises(AnchorError, match="frame 'odom'"):
        localizer.add_anchor(images[0], poses[0], frame_id="odom")
    with pytest.raises(AnchorError, match="no anchor with id 42"):
        localizer.remove_anchor(42)
    assert len(localizer.buffer) == 0


def test_capacity_eviction_and_deduplication(tiny_model, tiny_frames):
    images, poses, _ = tiny_frames
    fifo = Localizer(
        tiny_model,
        LocalizerConfig(threads=1, inference_precision="fp32", buffer=BufferConfig(capacity=3)),
    )
    _add(fifo, images, poses, range(5))
    assert fifo.buffer.ids == [3, 4, 5]
    full = Localizer(
        tiny_model,
        LocalizerConfig(
            threads=1, inference_precision="fp32", buffer=BufferConfig(capacity=2, evict="refuse")
        ),
    )
    _add(full, images, poses, range(2))
    with pytest.raises(AnchorError, match="full"):
        full.add_anchor(images[3], poses[3])
    dedup = BufferConfig(dedup="refuse", dedup_distance_m=0.5, dedup_angle_deg=30)
    refuse = Localizer(
        tiny_model, LocalizerConfig(threads=1, inference_precision="fp32", buffer=dedup)
    )
    _add(refuse, images, poses, [0])
    with pytest.raises(AnchorError, match="within"):
        refuse.add_anchor(images[0], poses[0])
    replace = Localizer(
        tiny_model,
        LocalizerConfig(
            threads=1,
            inference_precision="fp32",
            buffer=dataclasses.replace(dedup, dedup="replace"),
        ),
    )
    _add(replace, images, poses, [0])
    _, removed = replace.add_anchor(images[0], poses[0])
    assert removed == [1] and replace.buffer.ids == [2]


def test_keyframing_thresholds(localizer, tiny_frames):
    images, poses, _ = tiny_frames
    assert localizer.should_add_keyframe(poses[0])
    _add(localizer, images, poses, [0])
    assert not localizer.should_add_keyframe(poses[0])
    moved = poses[0].copy()
    moved[:3, 3] += [0.6, 0, 0]
    assert localizer.should_add_keyframe(moved)


def test_fp32_and_fp16_storage_agree(tiny_model, tiny_frames):
    images, poses, intr = tiny_frames
    results = []
    for dtype in ("float32", "float16"):
        cfg = LocalizerConfig(
            threads=1,
            inference_precision="fp32",
            feature_dtype=dtype,
            fusion=FusionConfig(mode="mean"),
        )
        loc = Localizer(tiny_model, cfg)
        _add(loc, images, poses, range(0, 10, 3), intr)
        results.append(loc.localize(images[12], intr))
    a, b = results
    assert a.anchor_ids == b.anchor_ids
    np.testing.assert_allclose(a.candidates, b.candidates, atol=5e-2)


def test_a_camera_with_other_intrinsics_gets_the_same_model_input(tiny_frames):
    """Rendering one view with two cameras: resampled inputs agree, unlike a plain crop."""
    from relformer_ros.data.synthetic.generate import RenderConfig
    from relformer_ros.data.synthetic.raycast import Renderer
    from relformer_ros.data.synthetic.scene import SceneConfig, generate_scene
    from relformer_ros.localizer.preprocess import Preprocessor

    _, poses, _ = tiny_frames
    scene = generate_scene(11, SceneConfig(texture_size=64))
    pre = Preprocessor(preset("cpu"))
    K_train = RenderConfig(width=320, height=240).intrinsics()
    K_wide = RenderConfig(width=400, height=300, focal=250.0).intrinsics()
    train_view = Renderer(scene, K_train, noise_std=0.0).render(poses[3])[0]
    wide_view = Renderer(scene, K_wide, noise_std=0.0).render(poses[3])[0]
    reference = pre(train_view, K_train)
    resampled = (pre(wide_view, K_wide) - reference).abs().mean()
    cropped = (pre(wide_view) - reference).abs().mean()
    assert resampled < 0.5 * cropped, (float(resampled), float(cropped))


def test_a_downscaled_image_of_the_camera_is_its_own_and_another_aspect_is_not():
    """One rule for the localizer, the node's intake and add_anchor, a pixel of rounding per
    side: before, the localizer's (1e-3 of the width/height ratio) refused 1536x1024 ->
    640x427, which add_anchor's (1 %) took, as it took a 640x476 crop of a 640x480 camera."""
    from relformer_ros.data.intrinsics import Intrinsics
    from relformer_ros.localizer.preprocess import Preprocessor, other_aspect

    camera = Intrinsics(1536, 1024, 1200.0, 1200.0, 768.0, 512.0)
    for w in (1536, 640, 427, 160, 32):  # downscaled, the height rounded
        assert not other_aspect(w, round(w * 1024 / 1536), camera), w
    assert not other_aspect(640, 426, camera)  # the height floored
    assert other_aspect(640, 480, camera) and other_aspect(1024, 1536, camera)
    vga = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    for w, h in ((640, 476), (640, 484), (636, 480), (646, 480)):  # cropped or padded
        assert other_aspect(w, h, vga), (w, h)
    hd = Intrinsics(1920, 1080, 1000.0, 1000.0, 960.0, 540.0)
    assert other_aspect(1920, 1088, hd)  # a decoder's height padded to a multiple of 16
    pre = Preprocessor(preset("cpu"))
    small = np.random.default_rng(0).integers(0, 256, (427, 640, 3), dtype=np.uint8)
    assert pre.warp(small, camera).shape[:2] == (pre.canonical.height, pre.canonical.width)
    with pytest.raises(ImageError, match="intrinsics are for 1536x1024, image is 640x480"):
        pre.warp(np.zeros((480, 640, 3), np.uint8), camera)


def test_a_correlating_model_localizes_and_its_anchors_round_trip(tiny_frames, tmp_path):
    """The correlation extension's per-anchor map is stored, used and persisted like the rest."""
    cfg = dataclasses.replace(preset("tiny"), correlation=CorrelationConfig(radius=2))
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    lcfg = LocalizerConfig(top_k=3, threads=1, inference_precision="fp32")
    loc = Localizer(model, lcfg, model_fingerprint="tiny-corr")
    images, poses, intr = tiny_frames
    _add(loc, images, poses, range(0, 10, 2), intr)
    assert all(a.features.match is not None for a in loc.anchors())
    result = loc.localize(images[11], intr)
    assert result.localized
    q = model.extract(loc.preprocess(images[11], intr)[None])
    with torch.no_grad():
        for anchor_id, cand in zip(result.anchor_ids, result.candidates, strict=True):
            anchor = loc.buffer.get(anchor_id)
            ref = anchor.features.map(lambda t: t.float())
            out = combine_directions(
                model.relative_pose(q, ref), model.relative_pose(ref, q), "reference"
            )
            R, t = out["R"][0].double().numpy(), out["t"][0].double().numpy()
            expect = apply_relative_pose(anchor.world_from_cam, R, t, frame="reference")
            np.testing.assert_allclose(cand, expect, atol=2e-3)
    fresh = Localizer(model, lcfg, model_fingerprint="tiny-corr")
    assert fresh.load(loc.save(tmp_path / "corr.pt")) == 5
    for a, b in zip(fresh.anchors(), loc.anchors(), strict=True):
        assert torch.equal(a.features.match, b.features.match)
    np.testing.assert_array_equal(
        fresh.localize(images[11], intr).world_from_cam, result.world_from_cam
    )


def test_a_prior_with_no_anchors_states_itself_as_the_docs_do(localizer, tiny_frames):
    """/diagnostics' ``prior`` is "none", "active (stamp …): n of N anchors within it" or what
    released it. Before, a prior set with no anchors (or after clear_anchors) read "set"."""
    from relformer_ros.localizer.prior import PosePrior

    images, poses, intr = tiny_frames
    prior = PosePrior(np.zeros(3), np.eye(3), radius_m=1.0, gate_sigmas=3.0, stamp_ns=42)
    localizer.set_prior(prior)
    assert localizer.prior_state() == "active (stamp 42): 0 of 0 anchors within it"
    _add(localizer, images, poses, [0], intr)
    localizer.clear_anchors()
    assert localizer.prior_state() == "active (stamp 42): 0 of 0 anchors within it"
