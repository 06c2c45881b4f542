"""The demo (``make demo``): the relformer_localizer node relocalizes in a room it never saw.

Renders (or reuses) a small synthetic room as a mapping bag and a query bag, starts the node
(hybrid localizer) with the shipped model as its own process on a private ROS graph, adds
anchors from the mapping pass through its ``add_anchor`` service, replays the query pass at its
recorded rate, then again against the same anchors given with depth images, and prints the
node's errors against ground truth in both passes next to the nearest-anchor baseline, the
share of query frames each method localized (absolute, relative, relformer), the share
localized, latency, output rate and the paths of the TUM trajectories and the plot. The work
is ``relformer_ros.ros.demo.run_demo``; this is its command line.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys
import time

from relformer_ros.resources import config_path, default_cache_dir
from relformer_ros.tools.flags import add_render_size

RENDER_CONFIG = ("render", "benchmark.yaml")
"""The camera and trajectories of the synthetic benchmark (docs/results.md), in a new room."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-demo", description=__doc__.split("\n\n")[1])
    p.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="cache (scene-SEED/: the bags, reused) and outputs (run/: replaced each run); "
        "default: data_cache/demo of a source checkout, else ~/.cache/relformer_ros/demo",
    )
    p.add_argument("--seed", type=int, default=None, help="room seed (default 9001, unseen)")
    p.add_argument(
        "--config",
        type=pathlib.Path,
        default=None,
        help="render config (default: the installed config/render/benchmark.yaml)",
    )
    p.add_argument("--width", type=int, help="image width (overrides the config)")
    p.add_argument("--height", type=int, help="image height")
    add_render_size(p, sequences="sequences (the last one is the query pass)")
    p.add_argument("--anchor-every", type=int, default=5, help="mapping frames per anchor")
    p.add_argument("--model", type=pathlib.Path, default=None, help="checkpoint (default: shipped)")
    p.add_argument("--threads", type=int, default=1, help="the node's torch threads")
    p.add_argument("--top-k", type=int, default=3, help="anchors fused per frame")
    p.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    p.add_argument(
        "--no-depth-pass",
        action="store_true",
        help="skip the second query pass against the anchors with depth images",
    )
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: random)")
    p.add_argument("--log-level", default="WARNING", help="level of the package's other loggers")
    return p


def _setup_logging(level: str) -> None:
    from relformer_ros.tools.logging_setup import setup_logging

    setup_logging(level)
    progress = logging.getLogger("relformer_ros.ros.demo")
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("[demo %(asctime)s] %(message)s", datefmt="%H:%M:%S"))
    progress.addHandler(handler)
    progress.setLevel(logging.INFO)
    progress.propagate = False


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the demo, print its summary; 0 on success, 1 if it failed, 2 bad usage."""
    args = build_parser().parse_args(argv)
    _setup_logging(args.log_level)
    start = time.monotonic()
    from relformer_ros.config import ConfigError
    from relformer_ros.tools.render import config_from_args

    try:
        if args.config is None:
            args.config = config_path(*RENDER_CONFIG)
        if args.out is None:
            args.out = default_cache_dir("demo")
        overrides = argparse.Namespace(**vars(args), test_sequences=1, no_depth=True)
        render = config_from_args(overrides)
        from relformer_ros.ros.demo import DEMO_SEED, DemoConfig, run_demo
        from relformer_ros.ros.demo.summary import format_report

        cfg = DemoConfig(
            out=args.out,
            render=render,
            seed=DEMO_SEED if args.seed is None else args.seed,
            anchor_every=args.anchor_every,
            model_path=args.model,
            threads=args.threads,
            top_k=args.top_k,
            rate=args.rate,
            depth_pass=not args.no_depth_pass,
            domain_id=args.domain_id,
        )
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"relformer-demo: error: {e}", file=sys.stderr)
        return 2
    try:
        report = run_demo(cfg)
    except (RuntimeError, ValueError, OSError) as e:  # DemoError, NodeProcessError, playback
        print(f"relformer-demo: error: {e}", file=sys.stderr)
        return 1
    print(format_report(report))
    print(f"\ndemo done in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
