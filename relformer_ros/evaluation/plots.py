"""PNG plots of evaluation results: error CDFs per method and top-down trajectories."""

from __future__ import annotations

import pathlib
from collections.abc import Mapping

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from relformer_ros.atomic import atomic_open


def plot_error_cdfs(
    errors: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | pathlib.Path,
    title: str = "",
    paired_suffix: str = "",
) -> pathlib.Path:
    """Cumulative distributions of position (m) and rotation (deg) errors, one line per method.

    Args:
        errors: method -> (position errors (N,), rotation errors (N,)).
        paired_suffix: a method named ``<base><suffix>`` is drawn dashed in ``<base>``'s colour
            (e.g. a model's symmetric row next to its forward one).
    """
    fig = Figure(figsize=(12, 4.5))
    axes = fig.subplots(1, 2)
    bases = list(dict.fromkeys(_base(m, paired_suffix) for m in errors))
    palette = matplotlib.colormaps["tab10" if len(bases) <= 10 else "tab20"]
    colours = {b: palette(i % palette.N) for i, b in enumerate(bases)}
    upper = [0.0, 0.0]
    for method, (pos, rot) in errors.items():
        base = _base(method, paired_suffix)
        style = "--" if base != method else "-"
        for k, (ax, values) in enumerate(zip(axes, (pos, rot), strict=True)):
            v = np.sort(np.asarray(values, dtype=np.float64).reshape(-1))
            if v.size:
                ax.plot(v, np.arange(1, v.size + 1) / v.size, style, color=colours[base],
                        label=method, linewidth=1.2)  # fmt: skip
                upper[k] = max(upper[k], float(np.percentile(v, 98)))
    for ax, unit, hi in zip(
        axes, ("position error [m]", "rotation error [deg]"), upper, strict=True
    ):
        ax.set_xlabel(unit)
        ax.set_ylabel("share of queries")
        ax.set_ylim(0, 1)
        ax.set_xlim(0, hi * 1.05 if hi > 0 else None)
        ax.grid(alpha=0.3)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=8)
    if title:
        fig.suptitle(f"{title} (the 2% largest errors are off the axes)")
    fig.tight_layout(rect=(0, 0, 0.74, 1))
    return _save(fig, path)


def _base(method: str, suffix: str) -> str:
    return method[: -len(suffix)] if suffix and method.endswith(suffix) else method


def horizontal_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two world axes along which ``positions`` (N, 3) spread most (a top-down view)."""
    spread = np.ptp(np.asarray(positions, dtype=np.float64).reshape(-1, 3), axis=0)
    a, b = sorted(np.argsort(spread)[-2:].tolist())
    return int(a), int(b)


def plot_trajectories(
    true_positions: np.ndarray,
    estimates: Mapping[str, np.ndarray],
    path: str | pathlib.Path,
    anchors: np.ndarray | None = None,
    title: str = "",
    axes: tuple[int, int] | None = None,
) -> pathlib.Path:
    """Top-down view of true and estimated camera positions.

    Args:
        true_positions: (N, 3) ground-truth camera centres.
        estimates: label -> (N, 3) estimated centres (NaN rows, e.g. not localized, are skipped).
        anchors: optional (M, 3) anchor/reference centres.
        axes: the two world axes to draw; default: the two of largest ground-truth spread.
    """
    gt = np.asarray(true_positions, dtype=np.float64).reshape(-1, 3)
    a, b = axes if axes is not None else horizontal_axes(gt)
    fig = Figure(figsize=(6, 6))
    ax = fig.subplots()
    ax.plot(gt[:, a], gt[:, b], "k-", lw=1.5, label="ground truth")
    for label, est in estimates.items():
        e = np.asarray(est, dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(e), axis=1)
        ax.plot(e[ok, a], e[ok, b], ".", ms=3, label=label)
    if anchors is not None and len(anchors):
        an = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
        ax.plot(an[:, a], an[:, b], "^", ms=6, mfc="none", label="anchors")
    names = "xyz"
    ax.set_xlabel(f"{names[a]} [m]")
    ax.set_ylabel(f"{names[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: str | pathlib.Path) -> pathlib.Path:
    # A Figure without pyplot: no global backend state, nothing to close; written atomically.
    path = pathlib.Path(path)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=120, format="png")
    return path
