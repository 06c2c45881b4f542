"""Pose error metrics, paper-style tables and plots on known values."""

import json

import numpy as np
import pytest

from relformer_ros.evaluation.metrics import (
    PAPER_THRESHOLDS,
    average_of_medians,
    summarize,
    threshold_key,
)
from relformer_ros.evaluation.plots import horizontal_axes, plot_error_cdfs, plot_trajectories
from relformer_ros.evaluation.report import median_table, results_to_json, threshold_table
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.geometry.poses import make_pose
from relformer_ros.geometry.rotations import axis_angle_to_matrix


def _poses(angles_deg, offsets):
    R = axis_angle_to_matrix(np.deg2rad(np.asarray(angles_deg))[:, None] * np.array([0, 0, 1.0]))
    return make_pose(R, np.asarray(offsets, dtype=np.float64))


def test_pose_errors_known_values():
    gt = _poses([0, 0, 0], [[0, 0, 0], [1, 0, 0], [0, 2, 0]])
    est = _poses([10, 0, 90], [[0.3, 0.4, 0], [1, 0, 0], [0, 2, 1]])
    pos, rot = pose_errors(est, gt)
    np.testing.assert_allclose(pos, [0.5, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(rot, [10.0, 0.0, 90.0], atol=1e-9)
    with pytest.raises(ValueError, match="4, 4"):
        pose_errors(est[:, :3], gt[:, :3])


def test_summary_medians_and_threshold_shares():
    pos = np.array([0.1, 0.2, 0.3, 0.6, 6.0])
    rot = np.array([1.0, 4.0, 1.5, 4.0, 9.0])
    s = summarize(pos, rot)
    assert s.count == 5
    assert s.median_position_m == pytest.approx(0.3)
    assert s.median_rotation_deg == pytest.approx(4.0)
    # (0.25 m, 2°): only the first; (0.5, 5): three; (5, 10): four (6 m fails)
    assert s.within == {
        threshold_key(*PAPER_THRESHOLDS[0]): pytest.approx(0.2),
        threshold_key(*PAPER_THRESHOLDS[1]): pytest.approx(0.6),
        threshold_key(*PAPER_THRESHOLDS[2]): pytest.approx(0.8),
    }
    assert threshold_key(0.25, 2.0) == "0.25m_2deg"


@pytest.mark.parametrize(
    ("pos", "rot", "msg"),
    [([], [], "zero queries"), ([1.0], [1.0, 2.0], "differ"), ([np.nan], [1.0], "NaN")],
)
def test_summary_rejects_bad_input(pos, rot, msg):
    with pytest.raises(ValueError, match=msg):
        summarize(pos, rot)


def test_average_of_medians_and_tables():
    a = summarize([0.1, 0.1, 0.1], [2.0, 2.0, 2.0])
    b = summarize([0.3, 0.3, 0.3], [6.0, 6.0, 6.0])
    results = {"relformer": {"chess": a, "fire": b}, "nearest anchor": {"chess": b}}
    assert average_of_medians(results["relformer"]) == pytest.approx((0.2, 4.0))
    table = median_table(results, scenes=["chess", "fire"])
    lines = table.splitlines()
    assert lines[0] == "| Method | chess | fire | Avg. |"
    assert lines[2] == "| relformer | 0.10/2.00 | 0.30/6.00 | 0.20/4.00 |"
    assert lines[3] == "| nearest anchor | 0.30/6.00 | -- | 0.30/6.00 |"
    shares = threshold_table(results).splitlines()
    assert shares[2].startswith("| relformer | 6 | 50.0% |")
    payload = json.loads(results_to_json(results, extra={"protocol": "unseen"}))
    assert payload["meta"] == {"protocol": "unseen"}
    rel = payload["results"]["relformer"]
    assert rel["average_of_medians"]["rotation_deg"] == pytest.approx(4.0)
    assert rel["scenes"]["fire"]["count"] == 3


def test_plots_are_written_as_png(tmp_path):
    rng = np.random.default_rng(0)
    errors = {"a": (rng.random(50), 10 * rng.random(50)), "b": (rng.random(20), rng.random(20))}
    out = plot_error_cdfs(errors, tmp_path / "sub" / "cdf.png", title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # many methods, each with its symmetric twin (drawn dashed in the same colour)
    many = {f"m{i}{s}": errors["a"] for i in range(8) for s in ("", ", symmetric")}
    out = plot_error_cdfs(many, tmp_path / "many.png", paired_suffix=", symmetric")
    assert out.stat().st_size > 1000
    gt = np.c_[np.linspace(0, 4, 30), np.zeros(30) + 1.5, np.sin(np.linspace(0, 3, 30))]
    est = gt + 0.05
    est[3] = np.nan
    assert horizontal_axes(gt) == (0, 2)
    out = plot_trajectories(gt, {"relformer": est}, tmp_path / "traj.png", anchors=gt[::10])
    assert out.stat().st_size > 1000 and not list(tmp_path.glob(".*.tmp.png"))
