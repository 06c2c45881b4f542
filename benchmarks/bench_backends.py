"""#22's report: the whole frame per stage and per backend, beside this CPU's measured peak.

Run: ``.venv/bin/python benchmarks/bench_backends.py [--frames 40] [--passes 3] [--threads 1]
[--ks 1 3 5] [--modes hybrid relformer] [--backends torch onnxruntime]``

Printed first: the CPU model and its SIMD flags, and this machine's peak in the same run (the
best fp32 ``torch.mm`` of large matrices and a 3×3 depthwise convolution, the two kinds of work
the network does) at ``--threads``. The scene and timing loop are bench_localizer.py's (a
freshly rendered benchmark-camera scene, first sequence as anchors, second as queries, every
frame fused), the queries stamped at the scene's 10 Hz as a camera stamps them, so the default
tracking applies (``--tracking-max-age 0``: off; the "tracked" column is the share of frames
that ran no network: their local features, matched to the anchors the previous fix saw, on this
thread). The shipped default model runs with
``LocalizerConfig.inference_backend`` = each ``--backends`` (``torch``: eager PyTorch fp32, the
reference; ``onnxruntime``: backbone and branches under ONNX Runtime) in each geometry
``--modes`` (``hybrid``: the default, the geometric stage included; ``relformer``: Relformer
only) at each k. Printed per row: median / p95 ms of every stage of ``Localizer.localize``
(local features and matching run on the localizer's worker thread beside the network, so the
stages add up to more than the frame; ``wait`` is the time the network waited for them) and the
whole frame, and how far the poses are from the first backend's on the same frames. Then
achieved GFLOP/s of the backbone and of the relative-pose pass (FLOPs counted by
``torch.utils.flop_counter``, the attention products analytically) against the peak.

``--model paper``: the paper preset (EfficientNet-Lite0 weights, seeded random branches) instead
of the shipped model; its poses mean nothing and the geometric stage does not use them.

``--accuracy-seeds``: also accuracy per backend on those synthetic test scenes (bench_hybrid.py's
scenes and split, rendered into its cache when missing; each backend encodes its own anchors) in
``--accuracy-mode`` (default ``hybrid``): localized queries and median errors, and the change
against the first backend.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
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
from bench_realtime import relative_pose_gflop
from timing import peak_gflops
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from relformer_ros.data.image_io import read_rgb
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.tracking import TrackingConfig
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import build_model
from relformer_ros.weights import default_model_path

STAGES = (
    ("preprocess", "preprocess"),
    ("backbone", "backbone"),
    ("retrieval", "retrieval"),
    ("relative_pose", "relative pose"),
    ("fusion", "fusion"),
    ("local_features", "local features*"),
    ("matching", "matching*"),
    ("geometric_wait", "wait"),
    ("geometric_pose", "geometric pose"),
    ("relative_geometry", "relative geometry"),
    ("total", "frame"),
)


STAMP_STEP_NS = 100_000_000  # the benchmark scene's 10 Hz


def backbone_gflop(loc: Localizer) -> float:
    """GFLOP of the backbone for one frame, with the endpoints the localizer takes."""
    net = loc.engine.net
    x = torch.zeros(1, 3, *net.cfg.input_size)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        net.backbone(x, net.needed_endpoints(True))
    return counter.get_total_flops() / 1e9


def _ms(samples: list[float]) -> str:
    if not samples:
        return "–"
    return f"{np.median(samples):.1f} / {np.percentile(samples, 95):.1f}"


def run(loc: Localizer, label: str, queries, k: int, passes: int, warmup: int):
    """(per-stage samples in ms, the first pass's poses, methods) of ``passes`` over the
    queries."""
    fusion = dataclasses.replace(loc.cfg.fusion, min_inlier_fraction=0.0)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=k, min_similarity=-1.0, fusion=fusion)
    n = len(queries.images)
    stamps = iter(range(STAMP_STEP_NS, 10**19, STAMP_STEP_NS))  # a camera at the scene's rate
    for i in range(warmup):
        loc.localize(queries.images[i % n], queries.intrinsics, next(stamps))
    samples: dict[str, list[float]] = {key: [] for key, _ in STAGES}
    poses, methods = [], []
    for p in tqdm(range(passes * n), desc=f"{label} k={k}", unit="frame", leave=False):
        r = loc.localize(queries.images[p % n], queries.intrinsics, next(stamps))
        if not r.localized:
            raise RuntimeError(f"query {p % n} not localized: {r.reason}")
        for key, _ in STAGES:
            if key in r.timings_ms:
                samples[key].append(r.timings_ms[key])
        methods.append(r.method if "backbone" in r.timings_ms else "tracked")
        if p < n:
            poses.append(r.world_from_cam)
    return samples, np.stack(poses), methods


def accuracy(backend: str, seeds: list[int], threads: int, mode: str):
    """(position m, rotation deg) errors per query of ``seeds`` (None: refused) in ``mode``."""
    out = []
    for seed in seeds:
        case = synthetic_case(seed, depth=False)
        cfg = LocalizerConfig(
            threads=threads, inference_backend=backend, geometry=GeometryConfig(mode=mode)
        )
        loc = Localizer.from_checkpoint(default_model_path(), cfg)
        for f in tqdm(case.anchors, desc=f"{case.name} anchors ({backend})", leave=False):
            loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
        for f in case.queries:
            r = loc.localize(read_rgb(f.image_path), f.intrinsics)
            out.append(pose_errors(r.world_from_cam, f.world_from_cam) if r.localized else None)
    return out


def accuracy_table(backends: list[str], seeds: list[int], threads: int, mode: str) -> list[str]:
    errors = {b: accuracy(b, seeds, threads, mode) for b in backends}
    base = backends[0]
    rows = [
        "| network runs on | localized | median position | median rotation | vs "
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


def _flops_rows(flops: list[tuple], peak: dict[str, float]) -> list[str]:
    rows = [
        "| mode | network runs on | k | backbone GFLOP | backbone GFLOP/s | relative pose "
        "GFLOP (per frame, both orders where they ran) | relative pose GFLOP/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode, backend, k, bb_gflop, bb_ms, rp_gflop, rp_ms in flops:
        rp = "– | –"  # no frame ran the branches (all tracked)
        if np.isfinite(rp_ms):
            rate = rp_gflop / rp_ms * 1e3
            rp = f"{rp_gflop:.3f} | {rate:.1f} ({100 * rate / peak['matmul']:.0f} %)"
        bb = "–"  # no frame ran the backbone (all tracked)
        if np.isfinite(bb_ms):
            rate = bb_gflop / bb_ms * 1e3
            bb = f"{rate:.1f} ({100 * rate / peak['matmul']:.0f} % of matmul peak)"
        rows.append(f"| {mode} | {backend} | {k} | {bb_gflop:.3f} | {bb} | {rp} |")
    return rows


def localizer(model: str, cfg: LocalizerConfig) -> Localizer:
    """The shipped default model, or the ``paper`` preset with the bundled Lite0 backbone and
    seeded random branches (its latency does not depend on the weights; its poses mean
    nothing)."""
    if model == "default":
        return Localizer.from_checkpoint(default_model_path(), cfg)
    torch.manual_seed(0)
    return Localizer(build_model(preset("paper")), cfg, model_fingerprint="paper-random")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(p)
    p.set_defaults(threads=1, ks=[1, 3, 5])
    p.add_argument("--modes", nargs="+", default=["hybrid", "relformer"])
    p.add_argument("--backends", nargs="+", default=["torch", "onnxruntime"])
    p.add_argument("--accuracy-seeds", type=int, nargs="*", default=[])
    p.add_argument("--accuracy-mode", default="hybrid", choices=["hybrid", "relformer"])
    p.add_argument("--model", default="default", choices=["default", "paper"])
    p.add_argument(
        "--tracking-max-age",
        type=float,
        default=TrackingConfig().max_age_s,
        help="tracking.max_age_s (0: every frame runs Relformer's relative poses)",
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    started = datetime.datetime.now().astimezone()
    load_before = load_average()
    peak = peak_gflops(args.threads)
    rows, flops = [], []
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
                    tracking=TrackingConfig(max_age_s=args.tracking_max_age),
                )
                loc = localizer(args.model, cfg)
                add_anchors(loc, mapping)
                bb_gflop = backbone_gflop(loc)
                for k in args.ks:
                    label = f"{mode} {loc.engine.backend}"
                    samples, poses, methods = run(loc, label, queries, k, args.passes, args.warmup)
                    reference.setdefault(k, poses)
                    dp, dr = pose_delta(poses, reference[k])
                    cells = " | ".join(_ms(samples[key]) for key, _ in STAGES)
                    share = methods.count("relformer") / len(methods)
                    tracked = methods.count("tracked") / len(methods)
                    rows.append(
                        f"| {mode} | {loc.engine.describe()} | {k} | {cells} | "
                        f"{100 * tracked:.0f} % | {100 * share:.0f} % | {dp:.4f} m / {dr:.3f}° |"
                    )
                    ran = samples["backbone"]  # empty when every frame was tracked
                    bb_ms = float(np.median(ran)) if ran else float("nan")
                    ran = samples["relative_pose"]  # empty when every frame was tracked
                    rp_ms = float(np.median(ran)) if ran else float("nan")
                    # the lap holds the swapped pass too on the frames Relformer answered (its
                    # median is over the frames that ran the branches: the untracked ones)
                    rp_gflop = relative_pose_gflop(loc.model, k) * (
                        1.0 + share / max(1 - tracked, 1e-9)
                    )
                    flops.append((mode, backend, k, bb_gflop, bb_ms, rp_gflop, rp_ms))
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; "
        f"torch {torch.__version__}, {args.threads} thread(s); load average "
        f"before {load_before}, after {load_average()}"
    )
    print(
        f"peak fp32 at {args.threads} thread(s), same run: matmul {peak['matmul']:.1f} GFLOP/s, "
        f"3x3 depthwise convolution {peak['depthwise']:.1f} GFLOP/s"
    )
    print(
        f"model {args.model}; scene seed {args.seed}: {len(mapping.images)} anchors, "
        f"{len(queries.images)} queries x "
        f"{args.passes} passes (+{args.warmup} warm-up), stamped at 10 Hz (the scene's "
        f"rate), tracking.max_age_s {args.tracking_max_age}; fp32, symmetric inference; ms, "
        "median / p95; * on the worker thread, beside the network\n"
    )
    names = " | ".join(name for _, name in STAGES)
    print(
        f"| mode | inference | k | {names} | tracked (no network) | Relformer's pose | "
        f"poses vs {args.backends[0]} (median) |"
    )
    print("|" + "---|" * (len(STAGES) + 6))
    print("\n".join(rows))
    print("\n" + "\n".join(_flops_rows(flops, peak)))
    if args.accuracy_seeds:
        seeds = " ".join(map(str, args.accuracy_seeds))
        print(f"\ngeometry.mode {args.accuracy_mode}, k = 3, test scenes {seeds}:\n")
        table = accuracy_table(args.backends, args.accuracy_seeds, args.threads, args.accuracy_mode)
        print("\n".join(table))


if __name__ == "__main__":
    main()
