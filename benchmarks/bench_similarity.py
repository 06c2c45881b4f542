"""Retrieval similarity of mapped and unmapped queries: what ``min_similarity`` would separate.

Run: ``.venv/bin/python benchmarks/bench_similarity.py [--seeds 2000 ... 2004]
[--realdata ../shared/realdata-dev] [--inference-precision fp32] [--plot out.png]``.

Per scene (the scenes of ``bench_hybrid.py``: anchors and queries split as there), the best
retrieval similarity (``Localizer.retrieve``, cosine of the global descriptors) of

- its own queries against its own anchors (**mapped**: the place is in the anchors), and
- the next scene's queries against its anchors (**unmapped**: a place the anchors never saw;
  synthetic rooms against synthetic rooms, real sets against real sets).

It prints the percentiles of both and, for a few thresholds, the share of each that a
``min_similarity`` of that value would refuse, and what the default localizer (hybrid, ORB,
``min_similarity`` 0) answers for the unmapped queries: how many by each method and their
stated position σ (the largest axis); the plot shows the two histograms.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import numpy as np
from bench_hybrid import (
    TEST_SEEDS,
    Case,
    machine_header,
    realdata_cases,
    synthetic_case,
)
from tqdm import tqdm

from relformer_ros.data.image_io import read_rgb
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.inference import PRECISIONS
from relformer_ros.weights import default_model_path

THRESHOLDS = (0.4, 0.5, 0.6, 0.7)
PERCENTILES = (0, 1, 5, 50, 95, 99, 100)


@dataclasses.dataclass
class Group:
    """Best similarities of the mapped and unmapped queries; the unmapped ones' answers."""

    mapped: list[float] = dataclasses.field(default_factory=list)
    unmapped: list[float] = dataclasses.field(default_factory=list)
    answers: list[tuple[str, float]] = dataclasses.field(default_factory=list)  # method, σ m


def best_similarities(loc: Localizer, case: Case, answers: list | None = None) -> list[float]:
    """The best retrieval similarity of each query of ``case`` against ``loc``'s anchors;
    with ``answers``, each query's (method or "none", largest position σ) appended to it."""
    out = []
    for f in tqdm(case.queries, desc=f"{case.name} queries", leave=False):
        image = read_rgb(f.image_path)
        _, sims = loc.retrieve(image, f.intrinsics)
        out.append(sims[0] if sims else -1.0)  # none above min_similarity (0)
        if answers is not None:
            r = loc.localize(image, f.intrinsics, stream=False)
            sigma = float(np.sqrt(np.max(np.diag(r.covariance)[:3]))) if r.localized else np.nan
            answers.append((r.method if r.localized else "none", sigma))
    return out


def mapped_and_unmapped(cases: list[Case], precision: str) -> Group:
    """Best similarities of each scene's own queries and of the next scene's, pooled."""
    group = Group()
    cfg = LocalizerConfig(threads=1, inference_precision=precision)
    for i, case in enumerate(tqdm(cases, desc="scenes")):
        loc = Localizer.from_checkpoint(default_model_path(), cfg)
        for f in tqdm(case.anchors, desc=f"{case.name} anchors", leave=False):
            loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
        loc.wait_for_map()
        group.mapped += best_similarities(loc, case)
        other = cases[(i + 1) % len(cases)]
        group.unmapped += best_similarities(loc, other, group.answers)
    return group


def answers_line(answers: list[tuple[str, float]]) -> str:
    """How the unmapped queries were answered: count and median σ per method."""
    parts = []
    for method in ("absolute", "relative", "relformer", "none"):
        sigmas = [s for m, s in answers if m == method]
        if sigmas:
            median = "" if method == "none" else f", position σ median {np.median(sigmas):.2f} m"
            parts.append(f"{method} {len(sigmas)}{median}")
    return "unmapped queries answered by the default localizer: " + "; ".join(parts)


def table(title: str, group: Group) -> str:
    head = " | ".join(f"p{p}" for p in PERCENTILES)
    refused = " | ".join(f"< {t}" for t in THRESHOLDS)
    lines = [f"\n{title}", f"| queries | n | {head} | {refused} |"]
    lines.append("|" + " --- |" * (2 + len(PERCENTILES) + len(THRESHOLDS)))
    for name, sims in (("mapped", group.mapped), ("unmapped", group.unmapped)):
        a = np.asarray(sims)
        pct = " | ".join(f"{v:.3f}" for v in np.percentile(a, PERCENTILES))
        below = " | ".join(f"{np.mean(a < t):.0%}" for t in THRESHOLDS)
        lines.append(f"| {name} | {len(a)} | {pct} | {below} |")
    lines.append(answers_line(group.answers))
    return "\n".join(lines)


def plot(path: pathlib.Path, groups: dict[str, Group]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.5), squeeze=False)
    for ax, (title, g) in zip(axes[0], groups.items(), strict=True):
        bins = np.linspace(min(g.mapped + g.unmapped), 1.0, 30)
        ax.hist(g.mapped, bins, alpha=0.6, label="mapped (own anchors)")
        ax.hist(g.unmapped, bins, alpha=0.6, label="unmapped (another scene's anchors)")
        ax.set(title=title, xlabel="best retrieval similarity", ylabel="queries")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"plot: {path}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="*", default=TEST_SEEDS, help="synthetic scenes")
    p.add_argument("--realdata", type=pathlib.Path, default=None, help="posed-image sets root")
    p.add_argument("--inference-precision", choices=PRECISIONS, default="auto")
    p.add_argument("--plot", type=pathlib.Path, default=None, help="write the histograms here")
    args = p.parse_args(argv)
    groups = {}
    if len(args.seeds) >= 2:
        cases = [synthetic_case(s, False) for s in args.seeds]
        groups["synthetic rooms"] = mapped_and_unmapped(cases, args.inference_precision)
    if args.realdata is not None and not args.realdata.is_dir():
        print(f"{args.realdata}: not found, the real-data sets are skipped")
    elif args.realdata is not None:
        groups["real sets"] = mapped_and_unmapped(
            realdata_cases(args.realdata), args.inference_precision
        )
    import bench_hybrid

    bench_hybrid.PRECISION = args.inference_precision  # for the header line
    print(machine_header(1))
    for title, group in groups.items():
        print(table(title, group))
    if args.plot is not None and groups:
        plot(args.plot, groups)


if __name__ == "__main__":
    main()
