"""The demo's summary as the terminal shows it (``format_report``): the error table, stated
uncertainty, the methods table, then the node's counters, latency, rate and the output paths."""

from __future__ import annotations

from relformer_ros.bags.trajectory_metrics import ErrorStats
from relformer_ros.ros.demo.config import METHOD_ROWS, DemoReport


def _stats(stats: ErrorStats | None, digits: int) -> tuple[str, str]:
    if stats is None:
        return "-", "-"
    return f"{stats.median:.{digits}f}", f"{stats.mean:.{digits}f}"


def _share(n: int, total: int) -> str:
    return f"{n / total:.0%}" if total else "-"


def _methods_table(report: DemoReport) -> list[str]:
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


def _error_table(report: DemoReport) -> list[str]:
    """The header lines and the error table of every pass (and the baseline)."""
    cfg = report.config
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
    return lines


def _first_pass_lines(report: DemoReport) -> list[str]:
    """The first pass: frames localized and the node's counters, within, latency, rate."""
    m, d = report.evaluation.metrics, report.diagnostics
    lines = [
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
    return lines


def _depth_pass_lines(report: DemoReport) -> list[str]:
    lines = []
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
    return lines


def _paths_lines(report: DemoReport) -> list[str]:
    """The node's exit, the output files, the bags and the time of each step."""
    ev = report.evaluation
    return [
        f"node:        stopped with SIGINT, exit code {report.node_exit_code}; "
        f"log {report.node_log}",
        f"trajectories (TUM): {ev.estimate_tum}",
        f"                    {ev.ground_truth_tum}",
        *(f"                    {row.tum}" for row in report.rows[1:] if row.tum),
        f"plot:        {ev.plot_png}",
        f"metrics:     {ev.metrics_json}",
        *([f"per pose σ:  {ev.uncertainty_json}"] if ev.uncertainty_json else []),
        f"bags:        {report.mapping_bag}, {report.query_bag}"
        + (" (reused)" if report.reused_bags else ""),
        "time:        " + ", ".join(f"{k} {v:.1f} s" for k, v in report.seconds.items()),
    ]


def format_report(report: DemoReport) -> str:
    """The demo's summary: the error table, the stated uncertainty, the methods table, then
    localized share, latency, rate and paths."""
    lines = [
        *_error_table(report),
        "",
        "(the baseline is scored on the frames the node localized in its first pass)",
        "",
        *_uncertainty_lines(report),
        "",
        *_methods_table(report),
        "",
        *_first_pass_lines(report),
        *_depth_pass_lines(report),
        *_paths_lines(report),
    ]
    return "\n".join(lines)
