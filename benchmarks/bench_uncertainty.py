"""Stated uncertainty of the hybrid localizer on the synthetic benchmark scenes, per frame.

For each scene (bench_hybrid's split: anchors every 3rd frame of seq-01..03, queries every 4th
of seq-04) the localizer runs each query in ``relformer`` mode (Relformer's fused pose: the
prior) and in ``hybrid`` mode (what the node publishes). Every frame's outcome is kept
(``frames.pkl``: truth, both poses and covariances, candidates, similarities, inliers, reasons)
so that covariance models and gates can be studied offline, and the published poses are scored
with ``relformer_ros.bags.uncertainty`` (Spearman of σ with the error, beyond 5σ, 95 %
coverage), per method and overall.

    .venv/bin/python benchmarks/bench_uncertainty.py --seeds 2000 2001 2002 2003 --out runs/unc
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import pickle

import numpy as np
from bench_hybrid import make_localizer, set_mode, synthetic_case
from bench_localizer import cpu_model
from tqdm import tqdm

from relformer_ros.bags.uncertainty import metrics_by_method, pose_uncertainty
from relformer_ros.data.image_io import read_depth, read_rgb


def _result(r) -> dict:
    if not r.localized:
        return {"localized": False, "reason": r.reason, "similarities": r.similarities}
    return {
        "localized": True,
        "pose": r.world_from_cam,
        "covariance": r.covariance,
        "method": r.method,
        "num_inliers": r.num_inliers,
        "num_matches": r.num_matches,
        "geometric_reason": r.geometric_reason,
        "candidates": r.candidates,
        "inliers": r.inliers,
        "similarities": r.similarities,
    }


def run_scene(seed: int, features: str, threads: int, depth: bool) -> list[dict]:
    case = synthetic_case(seed, depth)
    loc = make_localizer(features, threads)
    for f in tqdm(case.anchors, desc=f"{case.name} anchors", leave=False):
        d = read_depth(f.depth_path) if depth else None
        loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics, depth=d)
    frames = []
    for f in tqdm(case.queries, desc=f"{case.name} queries", leave=False):
        image = read_rgb(f.image_path)
        row = {"scene": case.name, "truth": f.world_from_cam}
        for mode in ("relformer", "hybrid"):
            set_mode(loc, mode)
            row[mode] = _result(loc.localize(image, f.intrinsics))
        frames.append(row)
    return frames


def score(frames: list[dict], mode: str) -> dict:
    """bags.uncertainty metrics of the ``mode`` poses of ``frames``, per method."""
    done = [f for f in frames if f[mode]["localized"]]
    if not done:
        return {}
    u = pose_uncertainty(
        np.stack([f[mode]["pose"] for f in done]),
        np.stack([f[mode]["covariance"] for f in done]),
        np.stack([f["truth"] for f in done]),
    )
    return metrics_by_method(u, [f[mode]["method"] for f in done])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2000, 2001, 2002, 2003])
    p.add_argument("--features", default="orb")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--depth-anchors", action="store_true")
    p.add_argument("--out", type=pathlib.Path, required=True)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    frames = []
    for seed in args.seeds:
        frames += run_scene(seed, args.features, args.threads, args.depth_anchors)
        with open(args.out / "frames.pkl", "wb") as fh:
            pickle.dump(frames, fh)
    report = {"cpu": cpu_model(), "seeds": args.seeds, "features": args.features}
    print(f"{len(frames)} queries, scenes {args.seeds}, {args.features}; CPU {report['cpu']}")
    for mode in ("relformer", "hybrid"):
        n = sum(f[mode]["localized"] for f in frames)
        print(f"\n{mode}: {n}/{len(frames)} localized")
        by = score(frames, mode)
        report[mode] = {k: dataclasses.asdict(v) for k, v in by.items()}
        report[mode]["localized"] = n
        for name, m in by.items():
            print(f"  {name}: {m.line()}")
    (args.out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
