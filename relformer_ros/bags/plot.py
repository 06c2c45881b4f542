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
    top.plot(gt_xy[:, 0], gt_xy[:, 1], "-", color="0.3", lw=1.5, label="ground truth")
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
        t = (ground_truth.stamps_ns[matches.ground_truth] - t0) / 1e9
        pos, rot = pose_errors(est, gt)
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
