"""Every optimised inference path agrees with the fp32 reference, with the shipped model on
freshly rendered frames; precision selection falls back cleanly without native bf16."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from relformer_ros.data.synthetic.generate import RenderConfig, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import generate_scene
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.localizer.fusion import FusionConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.preprocess import Preprocessor
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.inference import (
    AUTO_BF16,
    InferenceModel,
    cpu_bf16_flags,
    resolve_precision,
)
from relformer_ros.weights import default_model_path

# Stated tolerances against fp32, per pair (docs/performance.md): bf16 rounds activations to 8
# mantissa bits, int8 quantises the linear layers' weights and activations. bf16_full also
# runs the backbone in bf16, whose descriptors then change retrieval on some frames.
TOLERANCE = {  # precision: (max rotation deg, max translation m, median rotation deg)
    "bf16": (0.5, 0.01, 0.25),
    "bf16_full": (3.0, 0.15, 1.0),
    "int8": (3.0, 0.05, 1.0),
}
SAME_RETRIEVAL = {"bf16": 1.0, "bf16_full": 0.5, "int8": 1.0}  # share of frames, at least


@pytest.fixture(scope="module")
def shipped():
    model, _, meta = load_checkpoint(default_model_path())
    return model.eval(), meta["fingerprint"]


@pytest.fixture(scope="module")
def room():
    """24 frames of a fresh room (seed 7301) with the benchmark camera, two sequences."""
    cfg = RenderConfig(num_sequences=2, frames_per_sequence=60, trajectory=TrajectoryConfig(fps=10))
    scene = generate_scene(7301, cfg.scene)
    poses = np.concatenate([p[::5] for p in sequence_poses(scene, cfg, 7301)])
    renderer = Renderer(scene, cfg.intrinsics(), noise_std=cfg.noise_std)
    images = [renderer.render(p, np.random.default_rng([7301, i]))[0] for i, p in enumerate(poses)]
    return images, poses, cfg.intrinsics()


def _pose_differences(a: dict, b: dict) -> tuple[np.ndarray, np.ndarray]:
    rot = rotation_error_deg(a["R"].double().numpy(), b["R"].double().numpy())
    return np.asarray(rot), (a["t"] - b["t"]).norm(dim=1).double().numpy()


@pytest.mark.parametrize("precision", ["bf16", "bf16_full", "int8"])
def test_optimised_relative_poses_match_fp32(shipped, room, precision):
    model, _ = shipped
    images, _, K = room
    pre = Preprocessor(model.cfg)
    x = torch.stack([pre(im, K) for im in images])
    reference = InferenceModel(model, "fp32")
    fast = InferenceModel(model, precision, bf16_native=True)
    assert fast.precision == precision
    expected, got = (
        engine.relative_pose(f.take(slice(0, 12)), engine.project_reference(f.take(slice(12, 24))))
        for engine in (reference, fast)
        for f in [engine.extract(x)]  # each path end to end, backbone included
    )
    assert all(v.dtype == torch.float32 for v in got.values())
    rot, trans = _pose_differences(got, expected)
    max_rot, max_t, median_rot = TOLERANCE[precision]
    print(f"{precision}: rotation {np.median(rot):.3f}/{rot.max():.3f} deg, t {trans.max():.4f} m")
    assert rot.max() <= max_rot and np.median(rot) <= median_rot
    assert trans.max() <= max_t
    # ... but it did change something (the path really ran in that precision)
    assert rot.max() > 0 or trans.max() > 0
    # the wrapped model is untouched
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert isinstance(model.trans.agg, type(reference.net.trans.agg))


@pytest.mark.parametrize("precision", ["bf16", "bf16_full", "int8"])
def test_the_localizer_at_each_precision_matches_fp32(shipped, room, precision):
    model, fp = shipped
    images, poses, K = room
    if precision.startswith("bf16") and not cpu_bf16_flags():
        pytest.skip("this CPU has no native bf16: bf16 falls back to fp32")
    results = {}
    for p in ("fp32", precision):
        # every frame through fusion (no "candidates disagree" refusals), as in the benchmark
        cfg = LocalizerConfig(
            threads=1, inference_precision=p, fusion=FusionConfig(min_inlier_fraction=0.0)
        )
        loc = Localizer(model, cfg, fp)
        assert loc.engine.precision == p
        for im, pose in zip(images[12:], poses[12:], strict=True):
            loc.add_anchor(im, pose, intrinsics=K)
        results[p] = [loc.localize(im, K) for im in images[:12]]
    max_rot, max_t, _ = TOLERANCE[precision]
    rot, pos, same = [], [], []
    for a, b in zip(results["fp32"], results[precision], strict=True):
        assert a.localized and b.localized
        # near-equal similarities may swap places, or (bf16 descriptors) the third anchor
        assert len(set(a.anchor_ids) & set(b.anchor_ids)) >= 2
        same.append(set(a.anchor_ids) == set(b.anchor_ids))
        rot.append(rotation_error_deg(a.world_from_cam[:3, :3], b.world_from_cam[:3, :3]))
        pos.append(np.linalg.norm(a.world_from_cam[:3, 3] - b.world_from_cam[:3, 3]))
    print(f"{precision}: fused rotation {np.median(rot):.3f} deg, position {np.median(pos):.4f} m")
    # Fusion's decisions (inliers, ray intersection or mean) are discrete: a small per-pair
    # change can flip one for a frame, so the bound is on the median frame.
    assert np.median(rot) <= max_rot and np.median(pos) <= max_t
    assert np.mean(same) >= SAME_RETRIEVAL[precision]


def test_precision_resolution_falls_back_without_native_bf16(caplog):
    assert resolve_precision("auto", bf16_native=True) == AUTO_BF16
    assert AUTO_BF16 in ("bf16", "bf16_full")
    assert resolve_precision("auto", bf16_native=False) == "fp32"
    assert resolve_precision("int8", bf16_native=False) == "int8"
    assert resolve_precision("fp32", bf16_native=True) == "fp32"
    with caplog.at_level(logging.WARNING, logger="relformer_ros"):
        assert resolve_precision("bf16", bf16_native=False) == "fp32"
    assert "no native bf16" in caplog.text
    with pytest.raises(ValueError, match="unknown inference precision 'fp16'"):
        resolve_precision("fp16")


def test_this_machine_reports_its_bf16_flags():
    flags = cpu_bf16_flags()
    assert set(flags) <= {"avx512_bf16", "amx_bf16"}
    assert resolve_precision("auto") == (AUTO_BF16 if flags else "fp32")
