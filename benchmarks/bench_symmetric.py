"""What symmetric inference costs: localizer latency with it off and on, per precision and k.

Run: ``.venv/bin/python benchmarks/bench_symmetric.py [--frames 40] [--passes 3] [--threads 2]``

The scene and timing loop are bench_localizer.py's (a freshly rendered benchmark-camera scene,
first sequence as anchors, second as queries, every frame fused). The shipped default model
runs at each ``--precisions`` (``auto`` resolves on this CPU) with ``LocalizerConfig.symmetric``
False (the forward pass only) and True (both pair orders, averaged), k = ``--ks``. Printed:
median / p95 ms of the relative-pose stage and of the whole frame, and how far the symmetric
poses are from the forward ones (median). Accuracy against ground truth is relformer-eval's
(docs/results.md: ``--pair-orders both``).
"""

from __future__ import annotations

import argparse
import datetime
import pathlib
import tempfile

import numpy as np
import torch
from bench_localizer import (
    add_anchors,
    add_latency_arguments,
    bench_localize,
    cpu_model,
    load_average,
    pose_delta,
    render_frames,
)

from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.inference import resolve_precision
from relformer_ros.weights import default_model_path


def _ms(samples: list[float]) -> str:
    return f"{np.median(samples):.1f} / {np.percentile(samples, 95):.1f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(p)
    p.add_argument("--precisions", nargs="+", default=["auto", "fp32"])
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    started = datetime.datetime.now().astimezone()
    load_before = load_average()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mapping, queries = render_frames(pathlib.Path(tmp), args.seed, args.frames)
        timing = {"passes": args.passes, "warmup": args.warmup}
        for precision in args.precisions:
            runs = {}
            for symmetric in (False, True):
                cfg = LocalizerConfig(
                    threads=args.threads, inference_precision=precision, symmetric=symmetric
                )
                loc = Localizer.from_checkpoint(default_model_path(), cfg)
                add_anchors(loc, mapping)
                runs[symmetric] = [
                    bench_localize(loc, f"{precision} sym={symmetric}", queries, k, **timing)
                    for k in args.ks
                ]
            ran = resolve_precision(precision)
            for fwd, sym in zip(runs[False], runs[True], strict=True):
                dp, dr = pose_delta(sym.poses, fwd.poses)
                rows.append(
                    f"| {precision} ({ran}) | {fwd.k} | {_ms(fwd.stages['relative_pose'])} | "
                    f"{_ms(sym.stages['relative_pose'])} | {_ms(fwd.stages['total'])} | "
                    f"{_ms(sym.stages['total'])} | {dp:.3f} m / {dr:.2f}° |"
                )
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; "
        f"torch {torch.__version__}, {args.threads} threads; "
        f"load average before {load_before}, after {load_average()}"
    )
    print(
        f"scene seed {args.seed}: {len(mapping.images)} anchors, {len(queries.images)} queries x "
        f"{args.passes} passes (+{args.warmup} warm-up); ms, median / p95\n"
    )
    print(
        "| precision | k | relative pose, forward | relative pose, symmetric | frame, forward "
        "| frame, symmetric | symmetric vs forward pose (median) |"
    )
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
