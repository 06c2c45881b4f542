"""Localizer latency per stage, bytes per anchor and retrieval scaling on this CPU.

Run: ``.venv/bin/python benchmarks/bench_localizer.py [--frames 40] [--passes 3] [--threads 2]``

A scene is rendered now (``config/render/benchmark.yaml`` camera, two sequences of ``--frames``
frames): the first sequence's frames become anchors, the second's are the queries. Each query
goes through ``Localizer.localize`` ``--passes`` times (after ``--warmup`` untimed frames) and
the localizer's own stage timings are summarised (median / p95, ms). Timing runs fuse every
frame (``min_inlier_fraction = 0``) so that every frame runs every stage. Accuracy is not
measured here (docs/results.md); the bf16 rows report how far their fused poses are from the
fp32 poses of the same frames (median). Configurations:

- the shipped default model, fp32, k = 1, 3, 5 (``LocalizerConfig.top_k``);
- the same wrapped in ``torch.autocast("cpu", torch.bfloat16)`` by this script (per-call
  autocast; the localizer's own ``inference_precision`` options are compared by
  bench_realtime.py);
- the ``paper`` preset, fp32 eager, k = 1: bundled ImageNet Lite0 backbone weights and randomly
  initialised branches (its latency does not depend on the weights).

Then bytes per anchor in memory (stored tensors, as held by the buffer) and on disk (the saved
buffer file divided by the number of anchors), for fp16 and fp32 storage, and the time of
``retrieval.top_k`` over synthetic unit descriptors of the real dimension.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import os
import pathlib
import tempfile
from collections.abc import Callable, Iterator

import numpy as np
import torch
from timing import time_calls
from tqdm import tqdm

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.cpu import this_cpu
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.retrieval import top_k
from relformer_ros.model.config import preset
from relformer_ros.model.relformer import build_model
from relformer_ros.weights import default_model_path

ROOT = pathlib.Path(__file__).resolve().parents[1]
STAGES = ("preprocess", "backbone", "retrieval", "relative_pose", "fusion", "total")
# Not a training (1000-1039), validation (3000-3003), test (2000-2007) or test-suite scene.
DEFAULT_SEED = 6100


# -- the machine -------------------------------------------------------------------------------
def cpu_model() -> str:
    """This CPU told apart from others of its model name (family, model, ISA class, SIMD flags)."""
    return this_cpu().describe()


def load_average() -> str:
    with contextlib.suppress(OSError):
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    return "unknown"


# -- timing helpers ----------------------------------------------------------------------------
def median_p95(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(np.median(a)), float(np.percentile(a, 95))


# -- the scene ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Frames:
    images: list[np.ndarray]
    poses: np.ndarray  # (N, 4, 4) world_from_cam
    intrinsics: Intrinsics


def render_frames(root: pathlib.Path, seed: int, frames: int) -> tuple[Frames, Frames]:
    """(mapping, query) frames of a freshly rendered two-sequence benchmark-camera scene."""
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    data.update(num_sequences=2, frames_per_sequence=frames, test_sequences=1, write_depth=False)
    scene = render_scene(from_dict(RenderConfig, data), root / "scene", seed)
    out = []
    for split in ("train", "test"):
        posed = read_seven_scenes(scene, split)
        images = [read_rgb(f.image_path) for f in posed]
        out.append(Frames(images, np.stack([f.world_from_cam for f in posed]), posed[0].intrinsics))
    return out[0], out[1]


# -- latency -----------------------------------------------------------------------------------
@dataclasses.dataclass
class Run:
    """Per-stage samples (ms) and the fused poses of the first pass of one configuration."""

    label: str
    k: int
    stages: dict[str, list[float]]
    poses: np.ndarray  # (Q, 4, 4)
    reference: Run | None = None  # the fp32 run its poses are compared with


def bench_localize(
    loc: Localizer,
    label: str,
    queries: Frames,
    k: int,
    passes: int,
    warmup: int,
    precision: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext,
) -> Run:
    """Localize every query ``passes`` times with top-k = ``k``; collect the stage timings."""
    fusion = dataclasses.replace(loc.cfg.fusion, min_inlier_fraction=0.0)
    loc.cfg = dataclasses.replace(loc.cfg, top_k=k, min_similarity=-1.0, fusion=fusion)
    n = len(queries.images)
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    poses = []
    with precision():
        for i in range(warmup):
            loc.localize(queries.images[i % n], queries.intrinsics)
        for p in tqdm(range(passes * n), desc=f"{label} k={k}", unit="frame", leave=False):
            i = p % n
            r = loc.localize(queries.images[i], queries.intrinsics)
            if not r.localized:
                raise RuntimeError(f"query {i} not localized: {r.reason}")
            for s in STAGES:
                stages[s].append(r.timings_ms[s])
            if p < n:
                poses.append(r.world_from_cam)
    return Run(label, k, stages, np.stack(poses))


def pose_delta(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Median position (m) and rotation (deg) differences between (Q, 4, 4) pose stacks."""
    pos = position_error(a[:, :3, 3], b[:, :3, 3])
    rot = rotation_error_deg(a[:, :3, :3], b[:, :3, :3])
    return float(np.median(pos)), float(np.median(rot))


def add_anchors(loc: Localizer, mapping: Frames) -> None:
    pairs = zip(mapping.images, mapping.poses, strict=True)
    for image, pose in tqdm(pairs, total=len(mapping.images), desc="anchors", leave=False):
        loc.add_anchor(image, pose, intrinsics=mapping.intrinsics)


@contextlib.contextmanager
def bf16_autocast() -> Iterator[None]:
    with torch.autocast("cpu", dtype=torch.bfloat16):
        yield


def paper_localizer(threads: int) -> Localizer:
    """``paper`` preset with the bundled Lite0 weights and random (seeded) branch weights."""
    torch.manual_seed(0)
    model = build_model(preset("paper"))
    cfg = LocalizerConfig(threads=threads, inference_precision="fp32")
    return Localizer(model, cfg, model_fingerprint="paper-random")


# -- memory ------------------------------------------------------------------------------------
def nbytes(x: object) -> int:
    if x is None:
        return 0
    if isinstance(x, torch.Tensor):
        return x.element_size() * x.nelement()
    if isinstance(x, np.ndarray):
        return int(x.nbytes)
    if isinstance(x, bytes):
        return len(x)
    if dataclasses.is_dataclass(x):
        return sum(nbytes(getattr(x, f.name)) for f in dataclasses.fields(x))
    raise TypeError(type(x))


def anchor_bytes(loc: Localizer, path: pathlib.Path) -> dict[str, float]:
    """Mean bytes per anchor of each stored part, in memory, and on disk (saved file / N)."""
    anchors = list(loc.anchors())
    parts: dict[str, list[int]] = {
        "features": [],
        "projected": [],
        "descriptor": [],
        "thumbnail": [],
        "image_png": [],
        "pose": [],
    }
    for a in anchors:
        parts["features"].append(nbytes(a.features))
        # The reference half of the pair projection, derived at insertion and kept by the buffer.
        parts["projected"].append(nbytes(loc.buffer._projected[a.id]))
        parts["descriptor"].append(nbytes(a.descriptor))
        parts["thumbnail"].append(nbytes(a.thumbnail))
        parts["image_png"].append(nbytes(a.image_png))
        parts["pose"].append(nbytes(a.world_from_cam))
    out = {name: float(np.mean(v)) for name, v in parts.items()}
    loc.save(path)
    out["disk"] = path.stat().st_size / len(anchors)
    return out


# -- retrieval ---------------------------------------------------------------------------------
def bench_retrieval(dim: int, sizes: list[int], k: int, repeats: int) -> dict[int, list[float]]:
    """``top_k`` times (ms) over (N, dim) float32 unit descriptors (as the buffer stacks them)."""
    rng = np.random.default_rng(0)
    out = {}
    for n in sizes:
        db = rng.standard_normal((n, dim)).astype(np.float32)
        db /= np.linalg.norm(db, axis=1, keepdims=True)
        q = rng.standard_normal(dim)
        q /= np.linalg.norm(q)
        out[n] = time_calls(lambda db=db, q=q: top_k(q, db, k), repeats)
    return out


# -- report ------------------------------------------------------------------------------------
def latency_table(runs: list[Run]) -> str:
    head = "| configuration | k | " + " | ".join(STAGES) + " | rate (1/median) | Δ pose vs fp32 |"
    rows = [head, "|" + "---|" * (len(STAGES) + 4)]
    for r in runs:
        cells = []
        for s in STAGES:
            med, p95 = median_p95(r.stages[s])
            cells.append(f"{med:.1f} / {p95:.1f}" if s != "fusion" else f"{med:.2f} / {p95:.2f}")
        rate = 1e3 / median_p95(r.stages["total"])[0]
        if r.reference is None:
            err = "-"
        else:
            d_pos, d_rot = pose_delta(r.poses, r.reference.poses)
            err = f"{1e3 * d_pos:.1f} mm / {d_rot:.2f}°"
        rows.append(f"| {r.label} | {r.k} | " + " | ".join(cells) + f" | {rate:.1f} Hz | {err} |")
    return "\n".join(rows)


def memory_table(per_dtype: dict[str, dict[str, float]]) -> str:
    names = ("features", "projected", "descriptor", "thumbnail", "image_png", "pose")
    head = (
        "| storage | features | projected ref | descriptor | thumbnail | stored (feat + desc + "
        "thumb) | image PNG | all in memory | on disk |"
    )
    rows = [head, "|---|---|---|---|---|---|---|---|---|"]
    for dtype, b in per_dtype.items():
        stored = b["features"] + b["descriptor"] + b["thumbnail"]
        total = sum(b[n] for n in names)
        cells = [b["features"], b["projected"], b["descriptor"], b["thumbnail"], stored]
        cells += [b["image_png"], total, b["disk"]]
        rows.append(f"| {dtype} | " + " | ".join(f"{c / 1024:.1f} KiB" for c in cells) + " |")
    return "\n".join(rows)


def retrieval_table(times: dict[int, list[float]], dim: int, k: int) -> str:
    rows = [f"| anchors (D = {dim}, k = {k}) | median ms | p95 ms |", "|---|---|---|"]
    for n, t in times.items():
        med, p95 = median_p95(t)
        rows.append(f"| {n:,} | {med:.3f} | {p95:.3f} |")
    return "\n".join(rows)


def add_latency_arguments(p: argparse.ArgumentParser) -> None:
    """The scene and timing-loop options shared by the localizer benchmarks."""
    p.add_argument("--frames", type=int, default=40, help="frames per sequence (anchors/queries)")
    p.add_argument("--passes", type=int, default=3, help="timed passes over the queries")
    p.add_argument("--warmup", type=int, default=10, help="untimed frames per configuration")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="scene seed")
    p.add_argument("--ks", type=int, nargs="+", default=[1, 3, 5])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_latency_arguments(p)
    p.add_argument("--paper-ks", type=int, nargs="*", default=[1], help="[] skips the paper run")
    p.add_argument("--no-bf16", action="store_true", help="skip the bf16 autocast runs")
    p.add_argument("--retrieval-sizes", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--retrieval-repeats", type=int, default=200)
    args = p.parse_args(argv)

    started = datetime.datetime.now().astimezone()
    load_before = load_average()
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = pathlib.Path(tmp_dir)
        mapping, queries = render_frames(tmp, args.seed, args.frames)
        cfg = LocalizerConfig(threads=args.threads, inference_precision="fp32")
        loc = Localizer.from_checkpoint(default_model_path(), cfg)
        add_anchors(loc, mapping)
        timing = {"passes": args.passes, "warmup": args.warmup}
        runs = [bench_localize(loc, "default fp32", queries, k, **timing) for k in args.ks]
        if not args.no_bf16:
            label = "default bf16 autocast"
            runs += [
                bench_localize(loc, label, queries, k, precision=bf16_autocast, **timing)
                for k in args.ks
            ]
            for fp32, bf16 in zip(runs[: len(args.ks)], runs[len(args.ks) :], strict=True):
                bf16.reference = fp32
        memory = {"float16 (default)": anchor_bytes(loc, tmp / "fp16.pt")}
        loc32 = Localizer(
            loc.model, dataclasses.replace(loc.cfg, feature_dtype="float32"), loc.model_fingerprint
        )
        add_anchors(loc32, mapping)
        memory["float32"] = anchor_bytes(loc32, tmp / "fp32.pt")
        dim = int(loc.buffer.descriptors.shape[1])
        if args.paper_ks:
            paper = paper_localizer(args.threads)
            add_anchors(paper, mapping)
            runs += [
                bench_localize(paper, "paper fp32 eager", queries, k, **timing)
                for k in args.paper_ks
            ]
    retrieval_k = LocalizerConfig().top_k
    retrieval = bench_retrieval(dim, args.retrieval_sizes, retrieval_k, args.retrieval_repeats)

    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; "
        f"load average before {load_before}, after {load_average()}"
    )
    print(
        f"scene seed {args.seed}: {len(mapping.images)} anchors, {len(queries.images)} queries x "
        f"{args.passes} passes (+{args.warmup} warm-up); times in ms, median / p95\n"
    )
    print(latency_table(runs))
    print("\nBytes per anchor (mean over the anchors; on disk: saved buffer file / anchors)\n")
    print(memory_table(memory))
    print(f"\n`retrieval.top_k` over synthetic unit descriptors ({args.retrieval_repeats} calls)\n")
    print(retrieval_table(retrieval, dim, retrieval_k))


if __name__ == "__main__":
    main()
