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
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from relformer_ros.bags.trajectory_metrics import ErrorStats
    from relformer_ros.ros.demo import DemoReport

from relformer_ros.resources import config_path, default_cache_dir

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
    p.add_argument("--sequences", type=int, help="sequences (the last one is the query pass)")
    p.add_argument("--frames", type=int, help="frames per sequence")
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


def _stats(stats: ErrorStats | None, digits: int) -> tuple[str, str]:
    if stats is None:
        return "-", "-"
    return f"{stats.median:.{digits}f}", f"{stats.mean:.{digits}f}"


def _share(n: int, total: int) -> str:
    return f"{n / total:.0%}" if total else "-"


def _methods_table(report: DemoReport) -> list[str]:
    from relformer_ros.ros.demo import METHOD_ROWS

    node_rows = [row for row in report.rows if row.methods is not None]
    total = report.num_query_frames
    lines = [
        f"how the {total} query frames were localized (the node's localization_info, by stamp; "
        "not processed: dropped while the node was busy):",
        "",
        "| poses | " + " | ".join(METHOD_ROWS) + " |",
        "|---" * (len(METHOD_ROWS) + 1) + "|",
    ]
    for row in node_rows:
        shares = (_share(row.methods[m], total) for m in METHOD_ROWS)
        lines.append(f"| {row.name} | " + " | ".join(shares) + " |")
    return lines


def _uncertainty_lines(report: DemoReport) -> list[str]:
    """Per node pass: how the stated σ of pose_with_covariance tracks the error (all poses, then
    per method)."""
    lines = [
        "stated uncertainty (pose_with_covariance; σ = sqrt(trace/3) of the position and "
        "rotation blocks; beyond 5σ: position or rotation Mahalanobis distance > 5):"
    ]
    for row in report.rows:
        for name, u in (row.uncertainty or {}).items():
            lines.append(f"  {row.name}, {name}: {u.line()}")
    return lines if len(lines) > 1 else []


def format_report(report: DemoReport) -> str:
    """The demo's summary: the error table, the methods table, then localized share, latency,
    rate and paths."""
    cfg, m = report.config, report.evaluation.metrics
    r = cfg.render
    lines = [
        "",
        f"relformer_localizer in synthetic room {cfg.seed} (never seen in training), "
        f"{r.width}x{r.height}, model {report.model_path}",
        f"{report.num_anchors} anchors from the mapping pass via add_anchor"
        + (" (then again with 16UC1 depth images)" if cfg.depth_pass else "")
        + f"; {report.num_query_frames} query frames replayed at "
        f"{r.trajectory.fps * cfg.rate:g} Hz" + (" in each pass" if cfg.depth_pass else ""),
        "",
        "| poses | frames | median position [m] | mean position [m] "
        "| median rotation [deg] | mean rotation [deg] |",
        "|---|---|---|---|---|---|",
    ]
    for row in report.rows:
        pos = _stats(row.metrics.position_m, 3)
        rot = _stats(row.metrics.rotation_deg, 2)
        frames = f"{row.metrics.num_matched}/{row.metrics.num_ground_truth}"
        lines.append(f"| {row.name} | {frames} | {pos[0]} | {pos[1]} | {rot[0]} | {rot[1]} |")
    d = report.diagnostics
    lines += [
        "",
        "(the baseline is scored on the frames the node localized in its first pass)",
        "",
        *_uncertainty_lines(report),
        "",
        *_methods_table(report),
        "",
        f"localized:   {m.num_matched}/{m.num_ground_truth} query frames "
        f"({m.localized_fraction:.1%}); the node received {d.get('frames_received', '?')}, "
        f"dropped {d.get('frames_dropped', '?')} (a newer frame came while it was busy), "
        f"rejected {d.get('frames_rejected', '?')}, did not localize "
        f"{d.get('frames_not_localized', '?')}",
    ]
    within = ", ".join(
        f"{k.replace('m_', ' m and ').replace('deg', '°')}: {v:.0%}" for k, v in m.within.items()
    )
    lines.append(f"within:      {within} of the query frames")
    if m.latency_ms is not None:
        lines.append(
            f"latency:     image stamp -> pose received: median {m.latency_ms.median:.0f} ms, "
            f"p95 {m.latency_ms.p95:.0f} ms, max {m.latency_ms.max:.0f} ms; node inference "
            f"median {d.get('inference_ms_median') or '?'} ms"
        )
    if m.rate_hz is not None:
        lines.append(f"output rate: {m.rate_hz:.1f} Hz of poses")
    for row in report.rows[1:]:
        if row.counters is None:
            continue
        dm, c = row.metrics, row.counters
        latency = "" if dm.latency_ms is None else f", latency median {dm.latency_ms.median:.0f} ms"
        rate = "" if dm.rate_hz is None else f", output rate {dm.rate_hz:.1f} Hz"
        lines.append(
            f"depth pass:  localized {dm.num_matched}/{dm.num_ground_truth} "
            f"({dm.localized_fraction:.1%}); received {c['received']}, dropped {c['dropped']}, "
            f"did not localize {c['not_localized']}{latency}{rate}"
        )
    lines += [
        f"node:        stopped with SIGINT, exit code {report.node_exit_code}; "
        f"log {report.node_log}",
        f"trajectories (TUM): {report.evaluation.estimate_tum}",
        f"                    {report.evaluation.ground_truth_tum}",
        *(f"                    {row.tum}" for row in report.rows[1:] if row.tum),
        f"plot:        {report.evaluation.plot_png}",
        f"metrics:     {report.evaluation.metrics_json}",
        *(
            [f"per pose σ:  {report.evaluation.uncertainty_json}"]
            if report.evaluation.uncertainty_json
            else []
        ),
        f"bags:        {report.mapping_bag}, {report.query_bag}"
        + (" (reused)" if report.reused_bags else ""),
        "time:        " + ", ".join(f"{k} {v:.1f} s" for k, v in report.seconds.items()),
    ]
    return "\n".join(lines)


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
