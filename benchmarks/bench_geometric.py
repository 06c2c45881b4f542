"""Cost of the geometric stage for one frame at 640x480 (query features, matching, RANSAC and
refinement against the top-k retrieved anchors), per feature backend, on this CPU.

Run: ``.venv/bin/python benchmarks/bench_geometric.py [--k 1 3 5] [--features orb sift] [--serial]``

A synthetic room (seed 6101, the benchmark camera at 640x480) is rendered now: every 3rd frame
of three mapping sequences becomes an anchor, every 4th frame of the query sequence a query.
Each query runs ``Localizer.localize`` in ``geometric`` mode (Relformer still retrieves the
anchors); the stage times are the localizer's own ``timings_ms``: ``local_features``,
``matching``, ``geometric_pose`` and their sum (the geometric stage), median and p95 in ms.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import tempfile

import numpy as np
import torch
from tqdm import tqdm

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.cpu import this_cpu
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.weights import default_model_path

ROOT = pathlib.Path(__file__).resolve().parents[1]
STAGES = ("local_features", "matching", "geometric_pose")
SEED = 6101


def cpu_line() -> str:
    """This CPU (family, model, ISA class) and the torch threads."""
    return f"{this_cpu().describe()}; {torch.get_num_threads()} torch thread(s)"


def render(root: pathlib.Path) -> tuple[list, list]:
    data = load_yaml(ROOT / "config/render/benchmark.yaml")
    data.update(width=640, height=480)
    scene = render_scene(from_dict(RenderConfig, data), root / "scene", SEED)
    frames = read_seven_scenes(scene, "all")
    anchors = [f for f in frames if f.sequence in ("seq-01", "seq-02", "seq-03")][::3]
    queries = [f for f in frames if f.sequence == "seq-04"][::4]
    return anchors, queries


def run(
    features: str, k: int, anchors: list, queries: list, parallel: bool
) -> dict[str, np.ndarray]:
    geo = GeometryConfig(features=features, mode="geometric", candidate_anchors=k)
    cfg = LocalizerConfig(threads=1, geometry=geo, parallel_geometry=parallel)
    loc = Localizer.from_checkpoint(default_model_path(), cfg)
    for f in tqdm(anchors, desc=f"{features} anchors", leave=False):
        loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=max(k, 1))
    times: dict[str, list[float]] = {s: [] for s in (*STAGES, "stage")}
    for f in tqdm(queries, desc=f"{features} k={k}", leave=False):
        r = loc.localize(read_rgb(f.image_path), f.intrinsics)
        laps = r.timings_ms
        for s in STAGES:
            times[s].append(laps.get(s, 0.0))
        times["stage"].append(sum(laps.get(s, 0.0) for s in (*STAGES, "relative_geometry")))
    return {s: np.array(v) for s, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, nargs="+", default=[1, 3, 5])
    ap.add_argument("--features", nargs="+", default=["orb", "sift"], choices=["orb", "sift"])
    ap.add_argument(
        "--serial",
        action="store_true",
        help="local features and matching on the frame's own thread (parallel_geometry off, "
        "the node's default), not on the worker beside the backbone",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        anchors, queries = render(pathlib.Path(tmp))
        print(f"CPU: {cpu_line()}")
        where = "one thread" if args.serial else "features and matching on the worker thread"
        print(f"{len(anchors)} anchors, {len(queries)} queries, 640x480, {where}")
        print(
            "| features | k | "
            + " | ".join(f"{s} ms (median / p95)" for s in (*STAGES,))
            + " | geometric stage ms (median / p95) |"
        )
        print("|---|---|" + "---|" * (len(STAGES) + 1))
        for features in args.features:
            for k in args.k:
                t = run(features, k, anchors, queries, not args.serial)
                cells = [
                    f"{np.median(t[s]):.1f} / {np.percentile(t[s], 95):.1f}"
                    for s in (*STAGES, "stage")
                ]
                print(f"| {features} | {k} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
