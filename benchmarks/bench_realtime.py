"""Issue 8's report: the paper-size fp32 eager baseline and every optimised path, side by side.

Run: ``.venv/bin/python benchmarks/bench_realtime.py`` (about 6 min on the 2-core machine;
``--help`` for the knobs). It prints, in one run:

1. **Latency** of ``Localizer.localize`` per stage (median / p95 ms) and total, for k = 1, 3, 5,
   for the ``paper`` preset and the shipped default model at each inference precision
   (``relformer_ros.model.inference``: fp32; bf16 branches; bf16_full = bf16 backbone too; int8
   dynamic quantisation of the branches' linear layers). Throughput is 1 / mean
   total (frames per second back to back). Each configuration runs in its own fresh process,
   so its **peak memory** (the process's VmHWM, and its increase over the process before the
   model was loaded) is its own. The pose column is the median difference of its fused poses
   from the fp32 run of the same model on the same frames.
2. **Achieved GFLOP/s** of the relative-pose stage (both branches: pair projection, Transformer
   Encoder, heads; the attention products counted analytically, the rest by
   ``torch.utils.flop_counter``) next to the **matmul peak** of this machine measured in the
   same run (best ``torch.mm`` over a few shapes, fp32 and bf16, the same threads).
3. **Accuracy delta** on the synthetic unseen benchmark (``data_cache/benchmark/test``, rendered
   here by the committed command when it is missing): the default model's pairs exactly as in
   docs/results.md (test-split queries, most similar mapping frame within 1 m / 30°, up to 100
   queries per scene), median errors per scene and their average, per precision, and the change
   against fp32 (issue 8's bar: at most 5 %).

The ``paper`` rows use the bundled ImageNet Lite0 backbone with randomly initialised (seeded)
branches: their latency does not depend on the weights, their poses mean nothing, so they get
no accuracy row. Latency scene: a fresh room (seed 6100, ``config/render/benchmark.yaml``
camera, two sequences: anchors and queries), every frame fused (``min_inlier_fraction = 0``).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import multiprocessing
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from bench_localizer import (
    ROOT,
    STAGES,
    Frames,
    Run,
    add_anchors,
    add_latency_arguments,
    bench_localize,
    cpu_model,
    load_average,
    median_p95,
    pose_delta,
)
from tqdm import tqdm

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.localizer.fusion import FusionConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.config import preset
from relformer_ros.model.inference import InferenceModel, resolve_precision
from relformer_ros.model.relformer import Relformer, build_model
from relformer_ros.weights import default_model_path

TEST_ROOT = ROOT / "data_cache" / "benchmark" / "test"
RENDER_TEST = [  # relformer-render, with this interpreter (the venv need not be activated)
    sys.executable, "-m", "relformer_ros.tools.render", str(TEST_ROOT), "--num-scenes", "8",
    "--seed", "2000", "--config", str(ROOT / "config" / "render" / "benchmark.yaml"),
]  # fmt: skip
PRECISIONS = ("fp32", "bf16", "bf16_full", "int8")


# -- one configuration, in its own process -------------------------------------------------------
def _status_kib(field: str) -> int:
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _frames(scene: pathlib.Path, split: str) -> Frames:
    posed = read_seven_scenes(scene, split)
    images = [read_rgb(f.image_path) for f in posed]
    return Frames(images, np.stack([f.world_from_cam for f in posed]), posed[0].intrinsics)


def _model(kind: str) -> tuple[Relformer, str]:
    if kind == "paper":
        torch.manual_seed(0)
        return build_model(preset("paper")).eval(), "paper-random"
    loc = Localizer.from_checkpoint(default_model_path(), LocalizerConfig(threads=0))
    return loc.model, loc.model_fingerprint


def relative_pose_gflop(model: Relformer, k: int) -> float:
    """GFLOP of one relative-pose pass of 1 query against ``k`` projected anchors."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.inference_mode():
        x = torch.zeros(1, 3, *model.cfg.input_size)
        q = model.extract(x)
        ref = model.project_reference(model.extract(x.expand(k, -1, -1, -1)))
        counter = FlopCounterMode(display=False)
        with counter:
            model.relative_pose(q, ref)
    flops = counter.get_total_flops()
    if model.cfg.variant == "transformer":  # QKᵀ and AV: 2 · 2 · N² · d per layer and pair
        for name in ("trans", "rot"):
            b = getattr(model.cfg, name)
            h, w = (getattr(q, name).shape[-2], getattr(q, name).shape[-1])
            n = h * w + 1
            flops += 4 * n * n * b.transformer.d_model * b.transformer.layers * k
    return flops / 1e9


def run_configuration(job: dict) -> dict:
    """Child process: one model at one precision, every k; timings, poses, memory, GFLOP."""
    torch.set_num_threads(job["threads"])
    rss_before = _status_kib("VmRSS")
    model, fingerprint = _model(job["kind"])
    cfg = LocalizerConfig(threads=job["threads"], inference_precision=job["precision"])
    loc = Localizer(model, cfg, fingerprint)
    scene = pathlib.Path(job["scene"])
    mapping, queries = _frames(scene, "train"), _frames(scene, "test")
    if job["frames"]:
        queries = Frames(queries.images[: job["frames"]], queries.poses, queries.intrinsics)
    add_anchors(loc, mapping)
    out: dict = {"precision": loc.engine.precision, "runs": [], "gflop": {}}
    for k in job["ks"]:
        run = bench_localize(
            loc, job["label"], queries, k, passes=job["passes"], warmup=job["warmup"]
        )
        out["runs"].append(dataclasses.asdict(run))
        out["gflop"][k] = relative_pose_gflop(model, k)
    out["peak_rss_mib"] = _status_kib("VmHWM") / 1024
    out["peak_increase_mib"] = (_status_kib("VmHWM") - rss_before) / 1024
    return out


def in_fresh_process(job: dict) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(run_configuration, (job,))


# -- the machine's matmul peak ---------------------------------------------------------------------
MATMUL_SHAPES = ((1024, 1024, 1024), (2048, 2048, 2048), (785, 512, 2048))  # last: paper FF


def matmul_peak(threads: int, repeats: int = 10) -> dict[str, float]:
    """Best GFLOP/s of ``torch.mm`` (m × k) @ (k × n) over ``MATMUL_SHAPES``, per dtype."""
    torch.set_num_threads(threads)
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        best = 0.0
        for m, k, n in MATMUL_SHAPES:
            a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
            for _ in range(2):
                torch.mm(a, b)
            for _ in range(repeats):
                t = time.perf_counter()
                torch.mm(a, b)
                best = max(best, 2 * m * k * n / (time.perf_counter() - t) / 1e9)
        out[name] = best
    return out


class _Backbone:
    """What ``compute_bank`` needs of a model, with an InferenceModel's backbone path."""

    def __init__(self, engine: InferenceModel) -> None:
        self.engine, self.cfg, self.training = engine, engine.cfg, False

    def eval(self) -> _Backbone:
        return self

    def train(self, mode: bool = True) -> _Backbone:
        return self

    def extract(self, images: torch.Tensor, with_global: bool | None = None):
        return self.engine.extract(images, with_global)


# -- accuracy on the unseen benchmark --------------------------------------------------------------
def _with_average(
    out: dict[str, dict[str, tuple[float, float]]],
) -> dict[str, dict[str, tuple[float, float]]]:
    """Adds 'Avg.' (mean of the per-scene medians, as in the paper's tables) per precision."""
    for by_scene in out.values():
        values = list(by_scene.values())
        by_scene["Avg."] = (
            statistics.mean(v[0] for v in values),
            statistics.mean(v[1] for v in values),
        )
    return out


def accuracy(threads: int, max_queries: int) -> dict[str, dict[str, tuple[float, float]]]:
    """precision -> scene -> (median position m, median rotation deg), plus 'Avg.'."""
    from relformer_ros.data.datasets import DatasetConfig
    from relformer_ros.evaluation.evaluate import EvalConfig, build_pairs
    from relformer_ros.geometry.errors import pose_errors
    from relformer_ros.geometry.poses import apply_relative_pose
    from relformer_ros.training.feature_bank import compute_bank

    torch.set_num_threads(threads)
    if not TEST_ROOT.is_dir():
        print("rendering the unseen test scenes:", " ".join(RENDER_TEST), file=sys.stderr)
        subprocess.run(RENDER_TEST, check=True)
    model, _ = _model("default")
    cfg = EvalConfig(
        data=DatasetConfig(root=str(TEST_ROOT)),
        models={},
        references="overlap",
        max_queries_per_scene=max_queries,
    )
    engines = {p: InferenceModel(model, p, bf16_native=True) for p in PRECISIONS}
    out: dict[str, dict[str, tuple[float, float]]] = {p: {} for p in PRECISIONS}
    for sp in build_pairs(cfg):
        frames = list(dict.fromkeys([*sp.queries, *sp.references]))
        index = {id(f): i for i, f in enumerate(frames)}
        qi = torch.as_tensor([index[id(f)] for f in sp.queries])
        ri = torch.as_tensor([index[id(f)] for f in sp.references])
        view = torch.zeros(len(qi), dtype=torch.long)
        banks = {}  # one per backbone precision
        gt = np.stack([f.world_from_cam for f in sp.queries])
        world_from_ref = np.stack([f.world_from_cam for f in sp.references])
        for p, engine in engines.items():
            key = "bf16" if p == "bf16_full" else "fp32"
            if key not in banks:
                banks[key] = compute_bank(
                    _Backbone(engine), frames, dtype=torch.float32, desc=f"{sp.scene} {key}"
                )
            bank = banks[key]
            query, ref = bank.gather(qi, view, "cpu"), bank.gather(ri, view, "cpu")
            pred = engine.relative_pose(query, ref)
            est = apply_relative_pose(
                world_from_ref,
                pred["R"].double().numpy(),
                pred["t"].double().numpy(),
                frame=model.cfg.translation_frame,
            )
            pos, rot = pose_errors(np.asarray(est), gt)
            out[p][sp.scene] = (float(np.median(pos)), float(np.median(rot)))
    return _with_average(out)


def localizer_accuracy(
    threads: int, scenes: int, anchor_step: int, queries: int
) -> dict[str, dict[str, tuple[float, float]]]:
    """End to end, retrieval included: per precision and test scene, the median errors of the
    localizer's fused poses (k = 3; anchors: every ``anchor_step``-th mapping frame; queries:
    ``queries`` evenly spaced test-split frames), plus 'Avg.'."""
    from relformer_ros.data.datasets import subsample
    from relformer_ros.geometry.errors import pose_errors

    torch.set_num_threads(threads)
    model, fingerprint = _model("default")
    out: dict[str, dict[str, tuple[float, float]]] = {p: {} for p in PRECISIONS}
    for scene in sorted(TEST_ROOT.iterdir())[:scenes]:
        mapping = read_seven_scenes(scene, "train")[::anchor_step]
        test = subsample(read_seven_scenes(scene, "test"), queries)
        images = {f.image_path: read_rgb(f.image_path) for f in [*mapping, *test]}
        gt = np.stack([f.world_from_cam for f in test])
        for p in PRECISIONS:
            fusion = FusionConfig(min_inlier_fraction=0.0)  # every frame fused, none refused
            cfg = LocalizerConfig(threads=threads, inference_precision=p, fusion=fusion)
            loc = Localizer(model, cfg, fingerprint)
            for f in tqdm(mapping, desc=f"{scene.name} {p} anchors", leave=False):
                loc.add_anchor(images[f.image_path], f.world_from_cam, intrinsics=f.intrinsics)
            est = []
            for f in test:
                r = loc.localize(images[f.image_path], f.intrinsics)
                if not r.localized:
                    raise RuntimeError(f"{scene.name} {f.image_path.name}: {r.reason}")
                est.append(r.world_from_cam)
            pos, rot = pose_errors(np.stack(est), gt)
            out[p][scene.name] = (float(np.median(pos)), float(np.median(rot)))
    return _with_average(out)


# -- report ----------------------------------------------------------------------------------------
def latency_table(rows: list[dict]) -> str:
    head = (
        "| configuration | k | " + " | ".join(STAGES) + " | throughput | peak RSS (+ model) "
        "| GFLOP / pass | relative pose GFLOP/s | Δ pose vs fp32 |"
    )
    lines = [head, "|" + "---|" * (len(STAGES) + 7)]
    for r in rows:
        run: Run = r["run"]
        cells = []
        for s in STAGES:
            med, p95 = median_p95(run.stages[s])
            cells.append(f"{med:.1f} / {p95:.1f}")
        throughput = 1e3 / float(np.mean(run.stages["total"]))
        rel_med = median_p95(run.stages["relative_pose"])[0]
        gflops = r["gflop"] / (rel_med / 1e3)
        delta = (
            "-"
            if r["reference"] is None
            else "{:.1f} mm / {:.2f}°".format(1e3 * r["delta"][0], r["delta"][1])
        )
        lines.append(
            f"| {r['label']} | {run.k} | " + " | ".join(cells) + f" | {throughput:.1f} /s | "
            f"{r['peak']:.0f} MiB (+{r['increase']:.0f}) | {r['gflop']:.2f} | {gflops:.0f} | "
            f"{delta} |"
        )
    return "\n".join(lines)


def accuracy_table(acc: dict[str, dict[str, tuple[float, float]]]) -> str:
    scenes = list(acc["fp32"])
    lines = [
        "| precision | " + " | ".join(scenes) + " | Δ avg position | Δ avg rotation |",
        "|" + "---|" * (len(scenes) + 3),
    ]
    ref = acc["fp32"]["Avg."]
    for p, by_scene in acc.items():
        cells = [f"{by_scene[s][0]:.3f}/{by_scene[s][1]:.2f}" for s in scenes]
        avg = by_scene["Avg."]
        dp, dr = (avg[0] - ref[0]) / ref[0], (avg[1] - ref[1]) / ref[1]
        lines.append(f"| {p} | " + " | ".join(cells) + f" | {dp:+.1%} | {dr:+.1%} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_latency_arguments(p)
    p.add_argument("--paper-queries", type=int, default=20, help="queries timed for paper rows")
    p.add_argument("--max-queries", type=int, default=100, help="accuracy queries per scene")
    p.add_argument("--localizer-scenes", type=int, default=4, help="end-to-end accuracy scenes")
    p.add_argument("--anchor-step", type=int, default=3, help="every n-th mapping frame")
    p.add_argument("--localizer-queries", type=int, default=50, help="per scene, end to end")
    p.add_argument("--no-accuracy", action="store_true")
    args = p.parse_args(argv)

    from bench_localizer import render_frames

    started = datetime.datetime.now().astimezone()
    load_before = load_average()
    jobs = [("paper", prec) for prec in PRECISIONS] + [("default", prec) for prec in PRECISIONS]
    results: dict[tuple[str, str], dict] = {}
    with tempfile.TemporaryDirectory() as tmp_dir:
        render_frames(pathlib.Path(tmp_dir), args.seed, args.frames)
        scene = pathlib.Path(tmp_dir) / "scene"
        for kind, prec in tqdm(jobs, desc="configurations", unit="config"):
            paper = kind == "paper"
            job = {
                "kind": kind,
                "precision": prec,
                "label": f"{kind} {prec}" + (" eager" if prec == "fp32" else ""),
                "scene": str(scene),
                "ks": args.ks,
                "frames": args.paper_queries if paper else 0,
                "passes": 1 if paper else args.passes,
                "warmup": 3 if paper else args.warmup,
                "threads": args.threads,
            }
            results[(kind, prec)] = {**in_fresh_process(job), "label": job["label"]}
    peak = matmul_peak(args.threads)
    acc = loc_acc = None
    if not args.no_accuracy:
        acc = accuracy(args.threads, args.max_queries)
        loc_acc = localizer_accuracy(
            args.threads, args.localizer_scenes, args.anchor_step, args.localizer_queries
        )

    rows = []
    for (kind, prec), res in results.items():
        for i, run_dict in enumerate(res["runs"]):
            run = Run(**{**run_dict, "reference": None})
            run.poses = np.asarray(run.poses)
            ref = None if prec == "fp32" else results[(kind, "fp32")]["runs"][i]
            delta = None
            if ref is not None:
                delta = pose_delta(run.poses, np.asarray(ref["poses"])[: len(run.poses)])
            rows.append(
                {
                    "label": res["label"] + ("" if res["precision"] == prec else " (fell back)"),
                    "run": run,
                    "peak": res["peak_rss_mib"],
                    "increase": res["peak_increase_mib"],
                    "gflop": res["gflop"][run.k],
                    "reference": ref,
                    "delta": delta,
                }
            )
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; "
        f"torch {torch.__version__}, {args.threads} threads; "
        f"'auto' resolves to {resolve_precision('auto')}; load average before {load_before}, "
        f"after {load_average()}"
    )
    print(
        f"latency scene seed {args.seed}: {args.frames} anchors; default rows {args.frames} "
        f"queries x {args.passes} passes (+{args.warmup} warm-up), paper rows "
        f"{args.paper_queries} queries x 1 pass (+3); times in ms, median / p95\n"
    )
    print(latency_table(rows))
    shapes = ", ".join("×".join(map(str, s)) for s in MATMUL_SHAPES)
    print(
        f"\nmatmul peak (best torch.mm of {shapes}, {args.threads} threads): "
        f"fp32 {peak['fp32']:.0f} GFLOP/s, bf16 {peak['bf16']:.0f} GFLOP/s"
    )
    if acc is not None:
        print(
            "\nAccuracy on the unseen benchmark (default model; median position m / rotation deg "
            "per scene; Δ = change of the average against fp32)\n"
        )
        print(accuracy_table(acc))
        print(
            f"\nEnd to end through the localizer (retrieval included, k = 3; the first "
            f"{args.localizer_scenes} test scenes, every {args.anchor_step}th mapping frame an "
            f"anchor, {args.localizer_queries} test-split queries each; median fused errors)\n"
        )
        print(accuracy_table(loc_acc))


if __name__ == "__main__":
    main()
