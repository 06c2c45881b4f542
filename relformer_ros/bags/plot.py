"""PNG plot of an evaluation: top-down trajectories and error over time (matplotlib Agg)."""

from __future__ import annotations

import pathlib

import numpy as np

from relformer_ros.atomic import atomic_write
from relformer_ros.bags.trajectory import Trajectory
from relformer_ros.bags.trajectory_metrics import Matches
from relformer_ros.geometry.errors import pose_errors

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
"""Horizontal plane per world convention: ``xy`` for a z-up ``map`` (REP 103, the default),
``xz`` for y-up/y-down datasets such as 7-Scenes."""


GAP_FACTOR = 5.0
"""A line is broken where consecutive stamps lie more than this many median intervals apart
(segments left out of the scoring, a camera that stopped): it would draw a path never taken."""


def broken_at_gaps(stamps_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (N, ...) with a NaN row inserted at each gap of ``stamps_ns`` (matplotlib
    breaks a line at NaN)."""
    values = np.asarray(values, dtype=np.float64)
    if len(stamps_ns) < 3:
        return values
    step = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    gaps = np.nonzero(step > GAP_FACTOR * np.median(step))[0] + 1
    return np.insert(values, gaps, np.nan, axis=0)


def plot_evaluation(
    estimate: Trajectory,
    ground_truth: Trajectory,
    matches: Matches,
    path: str | pathlib.Path,
    plane: str = "xy",
    title: str = "",
) -> pathlib.Path:
    """Write a two-panel PNG: estimated vs true camera centres seen from above, errors vs time."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    if plane not in PLANES:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    a, b = PLANES[plane]
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    top, err = fig.subplots(1, 2, width_ratios=(1, 1.4))
    gt_xy = ground_truth.positions[:, [a, b]]
    est_xy = estimate.positions[:, [a, b]]
    gt_line = broken_at_gaps(ground_truth.stamps_ns, gt_xy)
    top.plot(gt_line[:, 0], gt_line[:, 1], "-", color="0.3", lw=1.5, label="ground truth")
    top.plot(est_xy[:, 0], est_xy[:, 1], ".", color="tab:red", ms=3, label="estimate")
    if len(matches):
        pairs = np.stack([gt_xy[matches.ground_truth], est_xy[matches.estimate]], axis=1)
        for seg in pairs[:: max(1, len(pairs) // 200)]:
            top.plot(seg[:, 0], seg[:, 1], "-", color="tab:red", lw=0.4, alpha=0.4)
    top.set_xlabel(f"{'xyz'[a]} [m]")
    top.set_ylabel(f"{'xyz'[b]} [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.set_title(f"top-down ({plane}, frame {ground_truth.frame_id})")
    top.legend(loc="best", fontsize="small")

    t0 = int(ground_truth.stamps_ns[0]) if len(ground_truth) else 0
    if len(matches):
        est, gt = (
            estimate.world_from_cam[matches.estimate],
            ground_truth.world_from_cam[matches.ground_truth],
        )
        stamps = ground_truth.stamps_ns[matches.ground_truth]
        pos, rot = pose_errors(est, gt)
        t, pos, rot = broken_at_gaps(stamps, np.stack([(stamps - t0) / 1e9, pos, rot], 1)).T
        err.plot(t, pos, ".-", color="tab:blue", ms=3, lw=0.8)
        rot_ax = err.twinx()
        rot_ax.plot(t, rot, ".-", color="tab:orange", ms=3, lw=0.8)
        rot_ax.set_ylabel("rotation error [deg]", color="tab:orange")
    else:
        err.text(0.5, 0.5, "no matched poses", ha="center", va="center", transform=err.transAxes)
    err.set_xlabel("time since first ground-truth frame [s]")
    err.set_ylabel("position error [m]", color="tab:blue")
    err.set_title(f"errors ({len(matches)}/{len(ground_truth)} frames localized)")
    if title:
        fig.suptitle(title)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    return path
