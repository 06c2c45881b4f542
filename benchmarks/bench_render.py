"""Benchmark of the synthetic renderer: frames/s at 320x240 and 640x480, render-only and with
7-Scenes PNG output. Run: .venv/bin/python benchmarks/bench_render.py [--frames N --repeats R]"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile
import time

import numpy as np

from relformer_ros.data.synthetic.generate import RenderConfig, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import generate_scene
from relformer_ros.data.synthetic.writer import SevenScenesWriter


def bench(width: int, height: int, frames: int, repeats: int, write: bool, seed: int) -> list:
    cfg = RenderConfig(width=width, height=height, num_sequences=1, frames_per_sequence=frames)
    scene = generate_scene(seed, cfg.scene)
    renderer = Renderer(scene, cfg.intrinsics(), noise_std=cfg.noise_std)
    poses = sequence_poses(scene, cfg, seed)[0]
    rates = []
    for r in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            writer = SevenScenesWriter(pathlib.Path(tmp) / "s", cfg.intrinsics()) if write else None
            for i, pose in enumerate(poses):
                rgb, depth = renderer.render(pose, np.random.default_rng([seed, r, i]))
                if writer is not None:
                    writer.write_frame(1, i, rgb, depth, pose)
            if writer is not None:
                writer.close()
            rates.append(frames / (time.perf_counter() - t0))
    return rates


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=60, help="per run at 320x240 (640x480: a third)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--scenes", type=int, default=2, help="different scene seeds")
    args = p.parse_args()
    for width, height in ((320, 240), (640, 480)):
        frames = args.frames if width == 320 else max(1, args.frames // 3)
        for write in (False, True):
            rates = []
            for seed in range(args.scenes):
                rates += bench(width, height, frames, args.repeats, write, seed)
            label = "render+write PNGs" if write else "render only"
            print(
                f"{width}x{height} {label:18s}: best {max(rates):6.1f} frames/s, "
                f"median {statistics.median(rates):6.1f} frames/s "
                f"({len(rates)} runs x {frames} frames)"
            )


if __name__ == "__main__":
    main()
