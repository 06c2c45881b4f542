"""Per-frame geometry on numpy arrays: the numpy implementations against the torch dispatch path.

Run: ``taskset -c 1 .venv/bin/python benchmarks/bench_geometry_dispatch.py [--repeats 7]
[--localize-frames 8]``

Every function that runs per localized frame is called with numpy inputs of k = 1 and k = 5
poses (rotations (k, 3, 3), vectors (k, 3), poses (k, 4, 4); the robust means get k candidates)
two ways: as numpy inputs run now (the registered numpy implementation), and inside
`torch_reference` (tensors made from the arrays, the torch body, arrays back: the path every
numpy call took before). Then `relformer_ros.localizer.fusion.fuse` for k = 3 agreeing
candidates both ways. Each figure is the median over ``--repeats`` blocks of µs per call, the
two ways alternating block by block, a block lasting about ``--block-ms``. Printed as a
markdown table, after the date, the CPU model (first "model name" of /proc/cpuinfo) and the
load average.

With ``--localize-frames N`` it also renders bench_localizer.py's benchmark scene (N mapping and
N query frames), loads the shipped model (default config, 1 thread, k = 3, every frame fused)
and profiles ``Localizer.localize`` over the queries both ways (cProfile, which inflates Python
time): the time per frame inside the dispatch wrapper, and which callers spend it.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import dataclasses
import datetime
import os
import pathlib
import pstats
import statistics
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch

from relformer_ros import geometry as g
from relformer_ros.cpu import this_cpu
from relformer_ros.geometry._dispatch import torch_reference
from relformer_ros.localizer.fusion import fuse


def _rotations(rng: np.random.Generator, k: int) -> np.ndarray:
    return g.quat_to_matrix(rng.normal(size=(k, 4)))


def _near(rng: np.random.Generator, R: np.ndarray, scale: float) -> np.ndarray:
    return R @ g.axis_angle_to_matrix(rng.normal(scale=scale, size=(len(R), 3)))


def cases(k: int, rng: np.random.Generator) -> dict[str, Callable[[], object]]:
    """name -> a call with numpy inputs of k poses."""
    R, v, q, t = (_rotations(rng, k), *(rng.normal(size=(k, n)) for n in (3, 4, 3)))
    T, R_b, M = g.make_pose(R, t), _near(rng, R, 0.3), rng.normal(size=(k, 3, 3))
    d6, w = rng.normal(size=(k, 6)), rng.uniform(0.5, 2.0, size=k)
    Rs, ts = _near(rng, R[:1].repeat(k, 0), 0.05), t[:1] + rng.normal(scale=0.1, size=(k, 3))
    return {
        "matrix_to_axis_angle": lambda: g.matrix_to_axis_angle(R),
        "axis_angle_to_matrix": lambda: g.axis_angle_to_matrix(v),
        "matrix_to_quat": lambda: g.matrix_to_quat(R),
        "quat_to_matrix": lambda: g.quat_to_matrix(q),
        "rot6d_to_matrix": lambda: g.rot6d_to_matrix(d6),
        "project_to_so3": lambda: g.project_to_so3(M),
        "interpolate_rotation": lambda: g.interpolate_rotation(R, R_b, 0.5),
        "make_pose": lambda: g.make_pose(R, t),
        "apply_relative_pose": lambda: g.apply_relative_pose(T, R_b, t),
        "invert": lambda: g.invert(T),
        "pose_to_quat_translation": lambda: g.pose_to_quat_translation(T),
        "pose_from_quat_translation": lambda: g.pose_from_quat_translation(q, t),
        "rotation_error_deg": lambda: g.rotation_error_deg(R, R_b),
        "chordal_mean_rotation": lambda: g.chordal_mean_rotation(Rs, w),
        "robust_mean_rotation": lambda: g.robust_mean_rotation(Rs, w),
        "robust_mean_position": lambda: g.robust_mean_position(ts, w),
    }


def fuse_call(rng: np.random.Generator, k: int = 3) -> Callable[[], object]:
    """fuse() of k anchors whose relative poses imply nearly the same query pose."""
    world_from_anchor = g.make_pose(_rotations(rng, k), rng.normal(size=(k, 3)))
    world_from_query = g.make_pose(_rotations(rng, 1)[0], rng.normal(size=3))
    R_rel, t_rel = g.relative_pose(world_from_anchor, world_from_query)
    R_rel = _near(rng, R_rel, 0.02)
    t_rel = t_rel + rng.normal(scale=0.05, size=t_rel.shape)
    return lambda: fuse(world_from_anchor, R_rel, t_rel, "reference")


def _per_call_us(fn: Callable[[], object], number: int) -> float:
    start = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - start) / number * 1e6


def _reference(fn: Callable[[], object]) -> Callable[[], object]:
    def call() -> object:
        with torch_reference():
            return fn()

    return call


def compare(fn: Callable[[], object], repeats: int, block_ms: float) -> tuple[float, float]:
    """Median µs per call of (numpy path, torch path), alternating blocks of ~block_ms."""
    ways = (fn, _reference(fn))
    numbers = []
    for way in ways:
        way()  # warm up
        once = _per_call_us(way, 1)
        numbers.append(max(1, int(block_ms * 1e3 / max(once, 1e-3))))
    samples: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for way, number, out in zip(ways, numbers, samples, strict=True):
            out.append(_per_call_us(way, number))
    return statistics.median(samples[0]), statistics.median(samples[1])


def _dispatch_profile(stats: pstats.Stats, frames: int) -> tuple[float, float, dict[str, float]]:
    """(ms per frame in localize, ms per frame in the dispatch wrapper, caller -> ms per frame)."""
    localize = wrapper = 0.0
    callers: dict[str, float] = {}
    for (path, _, name), (_, _, _, cumulative, by_caller) in stats.stats.items():
        if name == "localize" and path.endswith("localizer.py"):
            localize += cumulative
        if name == "wrapper" and path.endswith("_dispatch.py"):
            wrapper += cumulative
            for (c_path, _, c_name), c_stats in by_caller.items():
                if not c_path.endswith("_dispatch.py"):
                    key = f"{pathlib.Path(c_path).name}:{c_name}"
                    callers[key] = callers.get(key, 0.0) + c_stats[3] / frames * 1e3
    return localize / frames * 1e3, wrapper / frames * 1e3, callers


def profile_localize(frames: int, seed: int) -> list[str]:
    """Markdown rows: dispatch time per localized frame, numpy path and torch path."""
    from bench_localizer import add_anchors, render_frames

    from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
    from relformer_ros.weights import default_model_path

    with tempfile.TemporaryDirectory() as tmp:
        mapping, queries = render_frames(pathlib.Path(tmp), seed, frames)
        loc = Localizer.from_checkpoint(default_model_path(), LocalizerConfig(threads=1))
        add_anchors(loc, mapping)
    fusion = dataclasses.replace(loc.cfg.fusion, min_inlier_fraction=0.0)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=3, min_similarity=-1.0, fusion=fusion)
    for image in queries.images[:2]:
        loc.localize(image, queries.intrinsics)  # warm up
    rows = []
    for label, way in (("numpy", contextlib.nullcontext), ("torch dispatch", torch_reference)):
        profile = cProfile.Profile()
        with way():
            profile.enable()
            results = [loc.localize(image, queries.intrinsics) for image in queries.images]
            profile.disable()
        localize, wrapper, callers = _dispatch_profile(pstats.Stats(profile), frames)
        top = sorted(callers.items(), key=lambda item: -item[1])[:5]
        rows.append(
            f"| {label} | {sum(r.localized for r in results)}/{frames} | {localize:.1f} | "
            f"{wrapper:.2f} | {', '.join(f'`{c}` {ms:.2f}' for c, ms in top)} |"
        )
    return rows


def _load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7, help="alternating blocks per way")
    p.add_argument("--block-ms", type=float, default=15.0, help="length of one block")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--localize-frames", type=int, default=0, help="also profile localize (0: skip)")
    p.add_argument("--scene-seed", type=int, default=6100, help="bench_localizer's scene")
    args = p.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    started = datetime.datetime.now().astimezone()
    load_before = _load_average()
    rows = []
    by_k = {k: cases(k, rng) for k in (1, 5)}
    for name in by_k[1]:
        for k, calls in by_k.items():
            fast, reference = compare(calls[name], args.repeats, args.block_ms)
            rows.append(
                f"| `{name}` | {k} | {fast:.1f} | {reference:.1f} | {reference / fast:.1f}× |"
            )
    fast, reference = compare(fuse_call(rng), args.repeats, args.block_ms)
    rows.append(
        f"| `fusion.fuse` (mean mode) | 3 | {fast:.1f} | {reference:.1f} | "
        f"{reference / fast:.1f}× |"
    )
    affinity = sorted(os.sched_getaffinity(0))
    print(f"`{' '.join(['python', *sys.argv])}`")
    print()
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {this_cpu().describe()}, running on "
        f"CPU(s) {affinity}; numpy {np.__version__}, torch {torch.__version__} (1 thread); "
        f"load average before {load_before}, after {_load_average()}; median of "
        f"{args.repeats} blocks of ~{args.block_ms:g} ms per way"
    )
    print()
    print("| function | k | numpy path, µs | torch dispatch path, µs | speed-up |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))
    if args.localize_frames > 0:
        print()
        print(
            f"Localizer.localize under cProfile, scene seed {args.scene_seed}, "
            f"{args.localize_frames} queries, k = 3 (ms per frame):"
        )
        print()
        print(
            "| geometry on numpy inputs runs | localized | localize | in dispatch | top callers |"
        )
        print("|---|---|---|---|---|")
        print("\n".join(profile_localize(args.localize_frames, args.scene_seed)))


if __name__ == "__main__":
    main()
