"""The demo (``make demo``): relocalize in a synthetic room the model never saw, on the CPU.

Renders (or reuses) a small unseen scene, adds anchors from its mapping sequences with their
known poses, localizes every frame of the held-out query sequence against them, and prints
median errors next to the nearest-anchor baseline, the localized share and the latency, with
the path of a trajectory plot. The ROS node version of this demo replaces it with the node.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np
from tqdm import tqdm

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.evaluation.metrics import pose_errors, summarize
from relformer_ros.evaluation.plots import plot_trajectories
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.models import default_model_path
from relformer_ros.tools.logging_setup import setup_logging

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO_SEED = 9001  # never used by training (1000-1039), validation (3000-) or tests (2000-)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-demo", description=__doc__)
    p.add_argument("--out", type=pathlib.Path, default=ROOT / "data_cache" / "demo")
    p.add_argument("--model", type=pathlib.Path, default=None, help="checkpoint (default: shipped)")
    p.add_argument("--anchor-every", type=int, default=5, help="mapping frames per anchor")
    p.add_argument("--top-k", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--log-level", default="WARNING")
    return p


def ensure_scene(out: pathlib.Path) -> pathlib.Path:
    """Render the demo scene once (a few seconds); later runs reuse it."""
    scene_dir = out / f"synth-{DEMO_SEED}"
    if (scene_dir / "TestSplit.txt").is_file():
        return scene_dir
    cfg = from_dict(RenderConfig, load_yaml(ROOT / "config" / "render" / "benchmark.yaml"))
    total = cfg.num_sequences * cfg.frames_per_sequence
    with tqdm(total=total, desc="rendering the demo scene", unit="frame") as bar:
        render_scene(cfg, scene_dir, DEMO_SEED, on_frame=bar.update)
    return scene_dir


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    model_path = args.model or default_model_path()
    if not model_path.is_file():
        print(f"relformer-demo: no model at {model_path}; train one (docs/results.md)")
        return 1
    scene_dir = ensure_scene(args.out)
    mapping = read_seven_scenes(scene_dir, "train")[:: args.anchor_every]
    queries = read_seven_scenes(scene_dir, "test")
    cfg = LocalizerConfig(top_k=args.top_k, threads=args.threads)
    loc = Localizer.from_checkpoint(model_path, cfg)
    for f in tqdm(mapping, desc="adding anchors", unit="anchor"):
        loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)

    est, gt, nearest, latency = [], [], [], []
    for f in tqdm(queries, desc="localizing the query sequence", unit="frame"):
        image = read_rgb(f.image_path)
        t0 = time.perf_counter()
        result = loc.localize(image, f.intrinsics)
        latency.append((time.perf_counter() - t0) * 1e3)
        gt.append(f.world_from_cam)
        if result.localized:
            est.append(result.world_from_cam)
            nearest.append(loc.buffer.get(result.anchor_ids[0]).world_from_cam)
        else:
            est.append(np.full((4, 4), np.nan))
            nearest.append(np.full((4, 4), np.nan))
    est, gt, nearest = np.stack(est), np.stack(gt), np.stack(nearest)
    ok = np.all(np.isfinite(est.reshape(len(est), -1)), axis=1)
    print(f"\nscene {scene_dir.name}: {len(mapping)} anchors, {len(queries)} query frames")
    print(f"model: {model_path}")
    print("| method | median position [m] | median rotation [deg] |")
    print("|---|---|---|")
    for name, poses in (("relformer (fused)", est), ("nearest anchor", nearest)):
        if ok.any():
            s = summarize(*pose_errors(poses[ok], gt[ok]))
            print(f"| {name} | {s.median_position_m:.3f} | {s.median_rotation_deg:.2f} |")
    lat = np.asarray(latency)
    print(f"\nlocalized: {ok.mean():.1%} of frames")
    print(f"latency: median {np.median(lat):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms "
          f"({1e3 / np.median(lat):.1f} Hz) on {args.threads} threads")  # fmt: skip
    plot = plot_trajectories(
        gt[:, :3, 3],
        {"relformer": est[:, :3, 3]},
        args.out / "demo_trajectory.png",
        anchors=np.stack([f.position for f in mapping]),
        title=f"{scene_dir.name}: query sequence",
    )
    print(f"plot: {plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
