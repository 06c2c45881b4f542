"""What runs the backbone, side by side: PyTorch eager against ONNX Runtime, per frame stage.

Run: ``.venv/bin/python benchmarks/bench_backends.py [--frames 40] [--passes 3] [--threads 1]
[--ks 3] [--modes relformer hybrid] [--backends torch onnxruntime]``

The scene and timing loop are bench_localizer.py's (a freshly rendered benchmark-camera scene,
first sequence as anchors, second as queries, every frame fused). The shipped default model
runs with ``LocalizerConfig.inference_backend`` = each ``--backends`` (fp32, symmetric
inference, the default) in each geometry ``--modes`` (``relformer``: Relformer only;
``hybrid``: the default, the geometric stage included) at k = ``--ks``. Printed: median / p95
ms of the backbone, the relative-pose stage, the geometric stage (local features, matching,
absolute and relative pose) and the whole frame, and how far each backend's poses are from the
``torch`` poses of the same frames (median).

``--accuracy-seeds``: also Relformer-only accuracy per backend on those synthetic test scenes
(bench_hybrid.py's scenes and split, rendered into its cache when missing; each backend encodes
its own anchors): localized queries and median errors, and the change against ``torch``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import pathlib
import tempfile

import numpy as np
import torch
from bench_hybrid import pose_errors, synthetic_case
from bench_localizer import (
    add_anchors,
    add_latency_arguments,
    cpu_model,
    load_average,
    pose_delta,
    render_frames,
)
from tqdm import tqdm

from relformer_ros.data.image_io import read_rgb
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.models import default_model_path

GEOMETRIC = ("local_features", "matching", "geometric_pose", "relative_geometry")
COLUMNS = ("backbone", "relative_pose", "geometric", "total")


def _ms(samples: list[float]) -> str:
    return f"{np.median(samples):.1f} / {np.percentile(samples, 95):.1f}"


def run(loc: Localizer, label: str, queries, k: int, passes: int, warmup: int):
    """(per-column samples in ms, the first pass's poses) of ``passes`` over the queries."""
    fusion = dataclasses.replace(loc.cfg.fusion, min_inlier_fraction=0.0)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=k, min_similarity=-1.0, fusion=fusion)
    n = len(queries.images)
    for i in range(warmup):
        loc.localize(queries.images[i % n], queries.intrinsics)
    samples: dict[str, list[float]] = {c: [] for c in COLUMNS}
    poses = []
    for p in tqdm(range(passes * n), desc=f"{label} k={k}", unit="frame", leave=False):
        r = loc.localize(queries.images[p % n], queries.intrinsics)
        if not r.localized:
            raise RuntimeError(f"query {p % n} not localized: {r.reason}")
        t = r.timings_ms
        samples["geometric"].append(sum(t.get(s, 0.0) for s in GEOMETRIC))
        for c in ("backbone", "relative_pose", "total"):
            samples[c].append(t.get(c, 0.0))
        if p < n:
            poses.append(r.world_from_cam)
    return samples, np.stack(poses)


def accuracy(backend: str, seeds: list[int], threads: int) -> list[tuple[float, float] | None]:
    """Relformer-only (position m, rotation deg) errors per query of ``seeds`` (None: refused)."""
    out = []
    for seed in seeds:
        case = synthetic_case(seed, depth=False)
        cfg = LocalizerConfig(
            threads=threads, inference_backend=backend, geometry=GeometryConfig(mode="relformer")
        )
        loc = Localizer.from_checkpoint(default_model_path(), cfg)
        for f in tqdm(case.anchors, desc=f"{case.name} anchors ({backend})", leave=False):
            loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
        for f in case.queries:
            r = loc.localize(read_rgb(f.image_path), f.intrinsics)
            out.append(pose_errors(r.world_from_cam, f.world_from_cam) if r.localized else None)
    return out


def accuracy_table(backends: list[str], seeds: list[int], threads: int) -> list[str]:
    errors = {b: accuracy(b, seeds, threads) for b in backends}
    base = backends[0]
    rows = [
        "| backbone runs on | localized | median position | median rotation | vs "
        f"{base}: position / rotation | same decision as {base} |",
        "|---|---|---|---|---|---|",
    ]
    medians = {}
    for b, errs in errors.items():
        ok = np.array([e for e in errs if e is not None])
        medians[b] = np.median(ok, axis=0)
        dp, dr = 100 * (medians[b] / medians[base] - 1)
        same = sum((x is None) == (y is None) for x, y in zip(errs, errors[base], strict=True))
        rows.append(
            f"| {b} | {len(ok)}/{len(errs)} | {medians[b][0]:.4f} m | {medians[b][1]:.3f}° | "
            f"{dp:+.2f} % / {dr:+.2f} % | {same}/{len(errs)} |"
        )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(p)
    p.set_defaults(threads=1, ks=[3])
    p.add_argument("--modes", nargs="+", default=["relformer", "hybrid"])
    p.add_argument("--backends", nargs="+", default=["torch", "onnxruntime"])
    p.add_argument("--accuracy-seeds", type=int, nargs="*", default=[])
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    started = datetime.datetime.now().astimezone()
    load_before = load_average()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mapping, queries = render_frames(pathlib.Path(tmp), args.seed, args.frames)
        for mode in args.modes:
            reference = {}
            for backend in args.backends:
                cfg = LocalizerConfig(
                    threads=args.threads,
                    inference_precision="fp32",
                    inference_backend=backend,
                    geometry=GeometryConfig(mode=mode),
                )
                loc = Localizer.from_checkpoint(default_model_path(), cfg)
                add_anchors(loc, mapping)
                for k in args.ks:
                    label = f"{mode} {loc.engine.backend}"
                    samples, poses = run(loc, label, queries, k, args.passes, args.warmup)
                    reference.setdefault(k, poses)
                    dp, dr = pose_delta(poses, reference[k])
                    cells = " | ".join(_ms(samples[c]) for c in COLUMNS)
                    delta = f"{dp:.4f} m / {dr:.3f}°"
                    rows.append(f"| {mode} | {loc.engine.backend} | {k} | {cells} | {delta} |")
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}, {os.cpu_count()} logical CPUs; torch "
        f"{torch.__version__}, {args.threads} thread(s); load average before {load_before}, "
        f"after {load_average()}"
    )
    print(
        f"scene seed {args.seed}: {len(mapping.images)} anchors, {len(queries.images)} queries x "
        f"{args.passes} passes (+{args.warmup} warm-up); fp32, symmetric; ms, median / p95\n"
    )
    print(
        "| mode | backbone runs on | k | backbone | relative pose | geometric stage | frame "
        f"| poses vs {args.backends[0]} (median) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if args.accuracy_seeds:
        seeds = " ".join(map(str, args.accuracy_seeds))
        print(f"\nRelformer only (geometry.mode relformer), k = 3, test scenes {seeds}:\n")
        print("\n".join(accuracy_table(args.backends, args.accuracy_seeds, args.threads)))


if __name__ == "__main__":
    main()
