"""add_anchor's cost in one process: the whole call, the map commit under the frames' lock,
and the recompute of the map points after it.

Adds every anchor of a synthetic benchmark scene (``bench_hybrid``'s anchors: every 3rd frame
of seq-01..03) to a localizer with the shipped model, in order, and prints the median / p90 /
max thread CPU milliseconds over the adds after the first ``--skip`` (the map is small before
them). The map's two steps under the frames' lock (``AnchorMap.insert`` at the commit,
``AnchorMap.link`` after the matching) and the recompute are timed by wrapping those methods
(the real methods run).

    .venv/bin/python benchmarks/bench_add_anchor.py --seed 2000
"""

from __future__ import annotations

import argparse
import time

import bench_hybrid
import numpy as np

from relformer_ros.data.image_io import read_rgb
from relformer_ros.localizer.geometric.anchor_map import AnchorMap


def _timed(name: str, into: list[float]) -> None:
    original = getattr(AnchorMap, name)

    def wrapper(self, *args, **kwargs):
        start = time.thread_time()
        try:
            return original(self, *args, **kwargs)
        finally:
            into.append((time.thread_time() - start) * 1e3)

    setattr(AnchorMap, name, wrapper)


def _stats(ms: list[float]) -> str:
    x = np.asarray(ms)
    return f"{np.median(x):.1f} / {np.percentile(x, 90):.1f} / {x.max():.1f}"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=2000, help="synthetic benchmark scene")
    p.add_argument("--features", choices=("orb", "sift"), default="orb")
    p.add_argument("--skip", type=int, default=30, help="first adds left out of the figures")
    args = p.parse_args(argv)
    case = bench_hybrid.synthetic_case(args.seed, False)
    loc = bench_hybrid.make_localizer(args.features, 1)
    insert, link, recompute, total = [], [], [], []
    _timed("insert", insert)
    _timed("link", link)
    _timed("recompute", recompute)
    for f in case.anchors:
        image = read_rgb(f.image_path)
        start = time.thread_time()
        loc.add_anchor(image, f.world_from_cam, intrinsics=f.intrinsics)
        total.append((time.thread_time() - start) * 1e3)
    n = len(loc.anchor_map)
    degree = np.mean([len(loc.anchor_map.neighbours(i)) for i in loc.anchor_map.ids])
    print(f"# {bench_hybrid.machine_header(1)}; code: {bench_hybrid.code_version()}")
    print(f"{case.name}: {n} anchors, {degree:.1f} neighbours each on average")
    print("thread CPU ms, median / p90 / max over the adds after the first", args.skip)
    print(f"  add_anchor             {_stats(total[args.skip :])}")
    print(f"  map insert (lock held) {_stats(insert[args.skip :])}")
    print(f"  map link (lock held)   {_stats(link[args.skip :])}")
    print(f"  points recompute       {_stats(recompute[args.skip :])}")


if __name__ == "__main__":
    main()
