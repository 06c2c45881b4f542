"""Trajectory matching and metrics on known errors; the eval outputs and the relformer-bag CLI."""

import json
import os
import re

import numpy as np
import pytest

from relformer_ros.bags import messages
from relformer_ros.bags.evaluation import evaluate, evaluate_bag
from relformer_ros.bags.plot import broken_at_gaps, plot_evaluation
from relformer_ros.bags.trajectory import (
    Trajectory,
    iter_messages,
    read_segments,
    read_trajectory,
)
from relformer_ros.bags.trajectory_metrics import ErrorStats, evaluate_trajectories, match_by_stamp
from relformer_ros.bags.tum import read_tum, write_tum
from relformer_ros.bags.writer import SequenceSource, write_posed_bag, write_raw_messages
from relformer_ros.data import message_edge
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry import poses, rotations
from relformer_ros.tools import bag as bag_cli

PERIOD = 33_333_333
T0 = 1_767_225_600_000_000_000


def _yaw(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _ground_truth(n=20):
    stamps = T0 + np.arange(n) * PERIOD
    circle = np.linspace(0, np.pi, n)
    t = np.stack([np.cos(circle), np.sin(circle), np.full(n, 1.2)], axis=1)
    R = np.stack([_yaw(np.degrees(c)) for c in circle])
    return Trajectory(stamps, poses.make_pose(R, t))


def _perturbed(gt, shift, yaw_deg):
    """Camera centres moved by ``shift`` metres along world x, rotated ``yaw_deg`` more."""
    est = gt.world_from_cam.copy()
    est[:, 0, 3] += shift
    est[:, :3, :3] = est[:, :3, :3] @ _yaw(yaw_deg)
    return est


def test_match_exact_tolerance_one_to_one_and_empty():
    gt = np.array([0, 100, 200, 300])
    m = match_by_stamp(np.array([0, 200, 250]), gt)
    assert m.estimate.tolist() == [0, 1] and m.ground_truth.tolist() == [0, 2]
    m = match_by_stamp(np.array([3, 96, 104, 250]), gt, tolerance_ns=10)
    # 96 and 104 both want 100; the nearer (tie: earlier) wins, 250 is 50 from anything
    assert m.estimate.tolist() == [0, 1] and m.ground_truth.tolist() == [0, 1]
    assert m.dt_ns.tolist() == [3, -4]
    assert len(match_by_stamp(np.array([], dtype=np.int64), gt)) == 0
    assert len(match_by_stamp(gt, np.array([], dtype=np.int64))) == 0
    with pytest.raises(ValueError, match="non-negative"):
        match_by_stamp(gt, gt, -1)


def test_known_errors_share_latency_and_rate():
    gt = _ground_truth(20)
    keep = np.arange(0, 20, 2)  # every other frame localized
    # 1e-9° inside the 10° bound: on it, the last bit of the computed angle would decide
    est_poses = _perturbed(gt, 0.1, 10.0 - 1e-9)[keep]
    est_poses[-1] = _perturbed(gt, 0.5, 30.0)[keep[-1]]  # one outlier
    receive = gt.stamps_ns[keep] + 25_000_000  # 25 ms late
    est = Trajectory(gt.stamps_ns[keep], est_poses, receive_ns=receive)
    matches, m = evaluate_trajectories(est, gt)
    assert (m.num_ground_truth, m.num_estimates, m.num_matched) == (20, 10, 10)
    assert m.localized_fraction == pytest.approx(0.5)
    assert m.position_m.median == pytest.approx(0.1)
    assert m.position_m.max == pytest.approx(0.5)
    assert m.position_m.mean == pytest.approx((9 * 0.1 + 0.5) / 10)
    assert m.rotation_deg.median == pytest.approx(10.0)
    assert m.rotation_deg.max == pytest.approx(30.0)
    assert m.latency_ms.median == pytest.approx(25.0) and m.latency_ms.max == pytest.approx(25.0)
    assert m.rate_hz == pytest.approx(1e9 / (2 * PERIOD))
    assert m.within == {"0.05m_5deg": 0.0, "0.25m_10deg": pytest.approx(0.45), "0.5m_15deg": 0.45}
    assert matches.ground_truth.tolist() == keep.tolist()


def test_perfect_estimate_and_no_estimate():
    gt = _ground_truth(5)
    _, m = evaluate_trajectories(gt, gt)
    assert m.position_m.max == pytest.approx(0.0, abs=1e-12)
    assert m.rotation_deg.max == pytest.approx(0.0, abs=1e-4)
    assert m.latency_ms is None  # no receive times
    empty = Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)))
    _, m = evaluate_trajectories(empty, gt)
    assert m.num_matched == 0 and m.position_m is None and m.rate_hz is None
    assert m.localized_fraction == 0.0


def test_error_stats_percentiles():
    s = ErrorStats.of(np.arange(101, dtype=float))
    assert (s.median, s.p90, s.p95, s.max) == (50.0, 90.0, 95.0, 100.0)
    assert ErrorStats.of(np.zeros(0)) is None


def test_frames_must_agree():
    gt = _ground_truth(3)
    other = Trajectory(gt.stamps_ns, gt.world_from_cam, frame_id="odom")
    with pytest.raises(ValueError, match=r"'odom'.*'map'"):
        evaluate_trajectories(other, gt)


def test_trajectory_validation_and_sorting():
    with pytest.raises(ValueError, match="strictly increasing"):
        Trajectory(np.array([2, 1]), np.stack([np.eye(4)] * 2))
    t = Trajectory.from_unsorted(np.array([5, 1, 5]), np.stack([np.eye(4) * k for k in (1, 2, 3)]))
    assert t.stamps_ns.tolist() == [1, 5] and t.world_from_cam[1, 0, 0] == 1  # first 5 kept


def test_evaluate_writes_tum_json_and_png(tmp_path):
    gt = _ground_truth(12)
    est = Trajectory(gt.stamps_ns[2:], _perturbed(gt, 0.2, 5.0)[2:])
    report = evaluate(est, gt, tmp_path / "eval")
    assert report.plot_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(report.metrics_json.read_text())
    assert data["num_matched"] == 10 and data["position_m"]["median"] == pytest.approx(0.2)
    assert len(read_tum(report.estimate_tum)) == 10 and len(read_tum(report.ground_truth_tum)) == 12


def test_metrics_json_says_the_errors_are_unaligned(tmp_path):
    gt = _ground_truth(6)
    report = evaluate(Trajectory(gt.stamps_ns, _perturbed(gt, 0.1, 0.0)), gt, tmp_path / "e")
    assert json.loads(report.metrics_json.read_text())["alignment"] == "none"


def test_repeated_stamps_are_named_when_a_tum_file_is_read(tmp_path, caplog):
    gt = _ground_truth(4)
    path = write_tum(gt, tmp_path / "a.tum")
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[2], lines[3]]) + "\n")
    with caplog.at_level("WARNING"):
        assert len(read_tum(path)) == 4
    assert "2 pose(s) repeat an earlier header stamp" in caplog.text and "a.tum" in caplog.text


def test_plot_lines_break_where_the_stamps_leave_a_gap():
    stamps = np.array([0, 10, 20, 30, 1000, 1010, 1020])
    broken = broken_at_gaps(stamps, np.arange(7.0))
    assert np.isnan(broken[4]) and np.count_nonzero(np.isnan(broken)) == 1
    assert broken[~np.isnan(broken)].tolist() == list(range(7))
    assert not np.isnan(broken_at_gaps(stamps[:4], np.zeros((4, 2)))).any()


def test_plot_without_matches(tmp_path):
    gt = _ground_truth(4)
    empty = match_by_stamp(np.zeros(0, np.int64), gt.stamps_ns)
    path = plot_evaluation(gt, gt, empty, tmp_path / "p.png", plane="xz")
    assert path.stat().st_size > 1000
    with pytest.raises(ValueError, match="plane"):
        plot_evaluation(gt, gt, empty, tmp_path / "q.png", plane="ab")


def _gt_bag(tmp_path, n=6):
    intr = Intrinsics(4, 3, 3.0, 3.0, 2.0, 1.5)
    gt = _ground_truth(2 * n)
    frames = [(np.zeros((3, 4, 3), np.uint8), p) for p in gt.world_from_cam]
    bag = tmp_path / "gt"
    segments = write_posed_bag(
        bag,
        [
            SequenceSource("seq-01", "mapping", frames[:n]),
            SequenceSource("seq-02", "query", frames[n:]),
        ],
        intr,
    )
    return bag, read_trajectory(bag, "/ground_truth/pose"), segments


def _estimate_bag(path, trajectory, latency_ns=0, shift=0.0, stamp_shift_ns=0):
    records = []
    for stamp, pose in zip(trajectory.stamps_ns, trajectory.world_from_cam, strict=True):
        moved = pose.copy()
        moved[0, 3] += shift
        stamp = int(stamp) + stamp_shift_ns  # an estimator stamping its own times
        msg = messages.pose_message(moved, stamp, "map")
        records.append((int(stamp) + latency_ns, messages.serialize(msg)))
    write_raw_messages(path, "/pose", messages.POSE_STAMPED, records)
    return path


def test_evaluate_bag_counts_only_query_segments(tmp_path):
    bag, gt, _ = _gt_bag(tmp_path)
    est_bag = _estimate_bag(tmp_path / "est", gt, latency_ns=40_000_000, shift=0.3)
    report = evaluate_bag(est_bag, tmp_path / "eval", ground_truth_bag=bag)
    m = report.metrics
    assert (m.num_ground_truth, m.num_estimates, m.num_matched) == (6, 6, 6)
    assert m.position_m.median == pytest.approx(0.3)
    assert m.latency_ms.median == pytest.approx(40.0)
    everything = evaluate_bag(est_bag, tmp_path / "eval_all", ground_truth_bag=bag, role=None)
    assert everything.metrics.num_ground_truth == 12


@pytest.mark.parametrize("shift_ms", [3, -3])
def test_estimates_within_the_tolerance_of_a_segments_edge_are_scored(tmp_path, shift_ms):
    """Estimates stamped 3 ms after (or before) their frames, matched within 5 ms: the one of
    the segment's last (first) frame lies outside the segment by its own stamp and was
    dropped before matching (5 of 6 localized)."""
    bag, gt, _ = _gt_bag(tmp_path)
    est = _estimate_bag(tmp_path / "est", gt, stamp_shift_ns=shift_ms * 1_000_000)
    m = evaluate_bag(est, tmp_path / "e", ground_truth_bag=bag, tolerance_ns=5_000_000).metrics
    assert (m.num_ground_truth, m.num_estimates, m.num_matched) == (6, 6, 6)


def test_a_role_needs_segments_of_that_role(tmp_path, capsys):
    """A ground-truth bag without segment metadata is scored whole only when asked to (or by
    the default ``auto``, which says so); asking for query segments it lacks is an error, not a
    silent count of the mapping frames as queries."""
    bag, gt, _ = _gt_bag(tmp_path)
    plain = _estimate_bag(tmp_path / "plain", gt)  # the same poses, no segment metadata
    est = _estimate_bag(tmp_path / "est", gt, shift=0.2)
    auto = evaluate_bag(est, tmp_path / "e1", ground_truth_bag=plain, ground_truth_topic="/pose")
    assert auto.scored == "all poses" and auto.metrics.num_ground_truth == 12
    assert json.loads(auto.metrics_json.read_text())["scored"] == "all poses"
    with pytest.raises(ValueError, match="no query segment"):
        evaluate_bag(
            est, tmp_path / "e2", ground_truth_bag=plain, ground_truth_topic="/pose", role="query"
        )
    segmented = evaluate_bag(est, tmp_path / "e3", ground_truth_bag=bag)
    assert segmented.scored == "query segments" and segmented.metrics.num_ground_truth == 6
    argv = ["eval", str(est), "--ground-truth-bag", str(plain), "--ground-truth-topic", "/pose"]
    assert bag_cli.main([*argv, "--role", "query", "--out", str(tmp_path / "e4")]) == 1
    assert "no query segment" in capsys.readouterr().err
    assert bag_cli.main([*argv, "--out", str(tmp_path / "e5")]) == 0
    assert re.search(r"scored +all poses", capsys.readouterr().out)


def test_ground_truth_from_a_tum_file_scores_a_users_own_bag(tmp_path, capsys):
    """A user's recording: estimates in a bag, the truth from a TUM file (motion capture, or
    ``evo``'s format), any topic names; the TUM written back is the same trajectory."""
    _, gt, _ = _gt_bag(tmp_path)
    est = _estimate_bag(tmp_path / "est", gt, shift=0.25)
    truth = write_tum(gt, tmp_path / "truth.tum")
    report = evaluate_bag(est, tmp_path / "e", ground_truth_tum=truth, estimate_topic="/pose")
    m = report.metrics
    assert (m.num_ground_truth, m.num_matched) == (12, 12)
    assert m.position_m.median == pytest.approx(0.25)
    back = read_tum(report.ground_truth_tum)
    np.testing.assert_array_equal(back.stamps_ns, gt.stamps_ns)
    np.testing.assert_allclose(back.world_from_cam, gt.world_from_cam, atol=1e-9)
    with pytest.raises(ValueError, match="not both"):
        evaluate_bag(est, tmp_path / "x", ground_truth_tum=truth, ground_truth_bag=est)
    with pytest.raises(ValueError, match="a TUM file has none"):
        evaluate_bag(est, tmp_path / "x", ground_truth_tum=truth, role="query")
    argv = ["eval", str(est), "--ground-truth-tum", str(truth), "--estimate-topic", "/pose"]
    assert bag_cli.main([*argv, "--out", str(tmp_path / "cli")]) == 0
    assert "median 0.25 m" in capsys.readouterr().out


def test_a_ground_truth_tum_file_in_the_output_folder_is_never_replaced(tmp_path, capsys):
    """The truth at OUT/ground_truth.tum (where eval writes its copy; an earlier run's output
    taken as input): refused before anything is touched. A live run removed it as "an earlier
    run's" before the replay, and then failed to read it; a plain one overwrote it. An
    output folder that is a file is named as such."""
    _, gt, _ = _gt_bag(tmp_path)
    est = _estimate_bag(tmp_path / "est", gt, shift=0.25)
    out = tmp_path / "out"
    out.mkdir()
    truth = write_tum(gt, out / "ground_truth.tum")
    before = truth.read_bytes()
    (out / "metrics.json").write_text("{}")  # an earlier run's: kept too
    with pytest.raises(ValueError, match=r"ground_truth\.tum is where the evaluation writes"):
        evaluate_bag(est, out, ground_truth_tum=truth, estimate_topic="/pose")
    argv = ["eval", str(est), "--ground-truth-tum", str(truth), "--estimate-topic", "/pose"]
    for live in ([], ["--live"]):
        assert bag_cli.main([*argv, *live, "--out", str(out)]) == 2
        assert "is where the evaluation writes its ground_truth.tum" in capsys.readouterr().err
    assert truth.read_bytes() == before and (out / "metrics.json").read_text() == "{}"
    (tmp_path / "a_file").write_text("x")
    assert bag_cli.main([*argv, "--out", str(tmp_path / "a_file")]) == 2
    assert f"the output folder {tmp_path / 'a_file'} is a file" in capsys.readouterr().err
    assert bag_cli.main([*argv, "--out", "/proc/relformer-eval"]) == 2  # no new entry there
    err = capsys.readouterr().err
    assert "the output folder /proc/relformer-eval cannot be written" in err and ".tmp" not in err
    # a killed run's temporary file goes with the earlier results (it stayed for good)
    stale = out / f".estimate.tum.{os.getpid()}.zz99zz99.tmp"  # this process: not writing it
    stale.write_text("half")
    other = write_tum(gt, tmp_path / "truth.tum")
    assert evaluate_bag(est, out, ground_truth_tum=other, estimate_topic="/pose").metrics_json
    assert not stale.exists()


def test_a_tum_file_of_rounded_times_gets_the_tolerance_hint(tmp_path, capsys):
    """Times written with 6 decimals (as evo and motion-capture exports do) match few stamps
    exactly; the hint said nothing unless none matched."""
    _, gt, _ = _gt_bag(tmp_path)
    est = _estimate_bag(tmp_path / "est", gt, shift=0.25)
    truth = write_tum(gt, tmp_path / "truth.tum")
    lines = truth.read_text().splitlines()
    rounded = [
        line if line.startswith("#") else f"{float(line.split()[0]):.6f} " + line.split(" ", 1)[1]
        for line in lines
    ]
    (tmp_path / "rounded.tum").write_text("\n".join(rounded) + "\n")
    argv = ["eval", str(est), "--ground-truth-tum", str(tmp_path / "rounded.tum")]
    argv += ["--estimate-topic", "/pose", "--out", str(tmp_path / "cli")]
    assert bag_cli.main(argv) == 0
    captured = capsys.readouterr()
    matched = int(re.search(r"frames localized +(\d+)/12", captured.out).group(1))
    assert matched < 6, captured.out
    assert f"only {matched} of 12 estimates' stamps equal a ground-truth stamp" in captured.err
    assert bag_cli.main([*argv, "--tolerance-ms", "1"]) == 0
    assert re.search(r"frames localized +12/12", capsys.readouterr().out)


def test_cli_eval_and_info(tmp_path, capsys):
    bag, gt, _ = _gt_bag(tmp_path)
    est_bag = _estimate_bag(tmp_path / "est", gt, shift=0.1)
    out = tmp_path / "cli"
    argv = ["eval", str(est_bag), "--ground-truth-bag", str(bag), "--out", str(out)]
    assert bag_cli.main([*argv, "--tolerance-ms", "1"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"frames localized +6/6 \(100.0%\)", text) and "median 0.1 m" in text
    assert {p.name for p in out.iterdir()} >= {
        "estimate.tum",
        "ground_truth.tum",
        "metrics.json",
        "trajectory.png",
    }
    assert bag_cli.main(["info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert "/camera/image_raw" in text and "segment query" in text
    assert bag_cli.main([*argv, "--estimate-topic", "/nope"]) == 1
    assert "no topic ['/nope']" in capsys.readouterr().err
    # a folder that is not a bag: rosbags' own error, reported without a traceback
    (tmp_path / "not-a-bag").mkdir()
    assert bag_cli.main(["info", str(tmp_path / "not-a-bag")]) == 1
    assert capsys.readouterr().err.startswith("error: ")


@pytest.mark.parametrize(
    "bad",
    [
        ["--gap-s", "-1"],
        ["--gap-s", "nan"],
        ["--gap-s", "inf"],
        ["--max-frames", "0"],
        ["--stride", "0"],
        ["--rate-hz", "inf"],
        ["--rate-hz", "1e12"],  # frames 1 ps apart: every stamp the same nanosecond
        ["--start-ns", "0"],  # the node refuses frames stamped 0
        ["--start-ns", "-5"],
    ],
)
def test_cli_refuses_bad_gaps_rates_and_frame_counts(tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as exit_:
        bag_cli.main(["from-7scenes", str(tmp_path), str(tmp_path / "out"), *bad])
    assert exit_.value.code == 2 and "must be" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("bad", [["--tolerance-ms", "inf"], ["--tolerance-ms", "nan"]])
def test_cli_eval_refuses_non_finite_tolerances(tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as exit_:
        bag_cli.main(["eval", str(tmp_path / "bag"), *bad])
    assert exit_.value.code == 2 and "must be a finite number" in capsys.readouterr().err


def test_cli_record_synthetic_refuses_an_existing_bag_before_rendering(tmp_path, capsys):
    out = tmp_path / "synth"
    out.mkdir()
    render = tmp_path / "render"
    argv = ["record-synthetic", str(out), "--frames", "2", "--keep-render", str(render)]
    assert bag_cli.main(argv) == 1
    assert "exists already" in capsys.readouterr().err
    assert not render.exists()  # nothing was rendered


def test_cli_record_synthetic_warns_of_a_ros1_bag_name(tmp_path, caplog):
    argv = ["record-synthetic", str(tmp_path / "x.bag"), "--frames", "2", "--sequences", "2"]
    assert bag_cli.main([*argv, "--width", "16", "--height", "12"]) == 0
    assert "taken for a ROS 1 file" in caplog.text


def test_cli_record_synthetic_renders_into_mapping_and_query_ranges(tmp_path, capsys):
    out = tmp_path / "synth"
    argv = ["record-synthetic", str(out), "--frames", "3", "--width", "16", "--height", "12"]
    assert bag_cli.main([*argv, "--sequences", "2", "--seed", "1"]) == 0
    mapping, query = read_segments(out)
    assert (mapping.role, mapping.count, query.role, query.count) == ("mapping", 3, "query", 3)
    trajectory = read_trajectory(out, "/ground_truth/pose")
    assert len(trajectory) == 6 and "query    seq-02" in capsys.readouterr().out
    with_odometry = tmp_path / "odom"
    argv[1] = str(with_odometry)
    assert bag_cli.main([*argv, "--sequences", "2", "--seed", "1", "--odometry"]) == 0
    topics = {topic for topic, _, _, _ in iter_messages(with_odometry)}
    assert {"/tf", "/tf_static"} <= topics and "/tf" not in {t for t, *_ in iter_messages(out)}


@pytest.mark.parametrize(
    ("option", "said"),
    [
        (["--seed", "-1"], "argument --seed: must be >= 0, got -1"),
        (["--start-ns", str(2**63)], "argument --start-ns: must be below 2^62 ns"),
        (["--gap-s", "1e12"], "argument --gap-s: must be at most 1e+06 s"),
    ],
)
def test_cli_record_synthetic_refuses_out_of_range_options_before_rendering(
    tmp_path, capsys, option, said
):
    """They failed in the bag writer after the render, without the option's name."""
    argv = ["record-synthetic", str(tmp_path / "b"), "--frames", "2", *option]
    with pytest.raises(SystemExit) as exit_:
        bag_cli.main(argv)
    assert exit_.value.code == 2 and said in capsys.readouterr().err


def test_cli_separate_bags_are_not_written_inside_a_bag(tmp_path, capsys):
    """A bag folder holds its storage and metadata only: mapping/ and query/ went inside it."""
    out = tmp_path / "b"
    argv = ["record-synthetic", str(out), "--frames", "2", "--width", "16", "--height", "12"]
    assert bag_cli.main(argv) == 0
    before = sorted(p.name for p in out.iterdir())
    assert bag_cli.main([*argv, "--separate-bags"]) == 1
    assert f"{out} is a bag: its folder holds no other bags" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before


def test_cli_record_synthetic_with_a_lens_writes_its_calibration(tmp_path, capsys):
    out = tmp_path / "lens"
    argv = ["record-synthetic", str(out), "--frames", "2", "--width", "16", "--height", "12"]
    assert bag_cli.main([*argv, "--lens", "equidistant:-0.02,0.003,0,0"]) == 0
    infos = [m for _, _, _, m in iter_messages(out, ("/camera/camera_info",))]
    assert {(m.distortion_model, tuple(m.d)) for m in infos} == {
        ("equidistant", (-0.02, 0.003, 0.0, 0.0))
    }
    with pytest.raises(SystemExit) as exit_:
        bag_cli.main([*argv, "--lens", "plumb_bob:0.1,0.2"])
    assert exit_.value.code == 2
    assert "plumb_bob takes 4 or 5 finite coefficients" in capsys.readouterr().err


def test_cli_record_synthetic_queries_revisit_the_mapped_path_by_default(tmp_path):
    """Before, the query sequence explored on its own (revisit none), so a relocalization test
    on the bag could see none of the mapped places (a probe: 0 of 81 poses within 0.5 m)."""
    centres = {}
    for revisit in ("test", "none"):
        out = tmp_path / revisit
        argv = ["record-synthetic", str(out), "--frames", "40", "--width", "16", "--height", "12"]
        extra = [] if revisit == "test" else ["--revisit", "none"]
        assert bag_cli.main([*argv, "--seed", "5", *extra]) == 0
        _, query = read_segments(out)
        trajectory = read_trajectory(out, "/ground_truth/pose")
        c = trajectory.world_from_cam[:, :3, 3]
        in_query = trajectory.stamps_ns >= query.start_ns
        gaps = np.linalg.norm(c[in_query][:, None] - c[~in_query][None], axis=2).min(axis=1)
        centres[revisit] = float(np.median(gaps))
    print(centres)
    assert centres["test"] < 0.5 < centres["none"], centres


def test_quaternion_helpers_reorder_at_the_bag_edge():
    q_wxyz = np.array([0.5, 0.5, -0.5, 0.5])
    T = poses.make_pose(rotations.quat_to_matrix(q_wxyz), np.zeros(3))
    _, q_xyzw = message_edge.pose_to_xyzw(T)
    np.testing.assert_allclose(q_xyzw, [0.5, -0.5, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(message_edge.pose_from_xyzw(np.zeros(3), q_xyzw), T, atol=1e-12)


def _covariance_bag(path, trajectory, sigma_m: float, shift: float, replaced=None):
    """PoseWithCovarianceStamped poses shifted by ``shift`` m in x, stated σ ``sigma_m`` (the
    covariances of ``replaced``, {index: (36,)}, instead where it says)."""
    types = messages.typestore().types
    plain_cov = np.diag([sigma_m**2] * 3 + [1e-4] * 3).reshape(36)
    records = []
    for i, (stamp, pose) in enumerate(
        zip(trajectory.stamps_ns, trajectory.world_from_cam, strict=True)
    ):
        cov = (replaced or {}).get(i, plain_cov)
        moved = pose.copy()
        moved[0, 3] += shift
        plain = messages.pose_message(moved, int(stamp), "map")
        body = types["geometry_msgs/msg/PoseWithCovariance"](pose=plain.pose, covariance=cov)
        msg = types[messages.POSE_WITH_COVARIANCE_STAMPED](header=plain.header, pose=body)
        records.append((int(stamp), messages.serialize(msg)))
    write_raw_messages(path, "/pose_cov", messages.POSE_WITH_COVARIANCE_STAMPED, records)
    return path


def test_eval_of_a_covariance_topic_scores_the_stated_uncertainty(tmp_path, capsys):
    bag, gt, _ = _gt_bag(tmp_path)
    est_bag = _covariance_bag(tmp_path / "est", gt, sigma_m=0.05, shift=0.4)  # 8σ off
    report = evaluate_bag(
        est_bag, tmp_path / "eval", ground_truth_bag=bag, estimate_topic="/pose_cov"
    )
    u = report.uncertainty["all"]
    assert u.count == 6 and u.beyond == 6 and u.coverage_position == 0.0
    assert u.max_position_mahalanobis == pytest.approx(8.0)
    data = json.loads(report.metrics_json.read_text())
    assert data["uncertainty"]["all"]["beyond"] == 6
    per_pose = json.loads((tmp_path / "eval" / "uncertainty.json").read_text())
    assert per_pose["position_sigma_m"] == pytest.approx([0.05] * 6)
    # each entry's pose by its stamp, exactly (the query segment's, ns since the epoch)
    assert per_pose["stamp_ns"] == [int(s) for s in gt.stamps_ns[6:]]
    # a PoseStamped topic states no covariance: nothing to score
    plain = evaluate_bag(
        _estimate_bag(tmp_path / "plain", gt), tmp_path / "e2", ground_truth_bag=bag
    )
    assert plain.uncertainty is None and plain.uncertainty_json is None
    assert sorted(plain.files) == sorted((tmp_path / "e2").iterdir())
    argv = ["eval", str(est_bag), "--ground-truth-bag", str(bag), "--estimate-topic", "/pose_cov"]
    assert bag_cli.main([*argv, "--out", str(tmp_path / "cli")]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"uncertainty \(all\) +Spearman.*beyond 5σ: 6 of 6", printed)
    listed = re.findall(r"^wrote (.+)$", printed, flags=re.M)  # every file it wrote, once
    assert sorted(listed) == sorted(str(p) for p in (tmp_path / "cli").iterdir())
    assert listed[-1].endswith("metrics.json") and len(listed) == 5


def _strict_json(path):
    def refuse(name):
        raise ValueError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_covariances_that_claim_nothing_are_not_scored_for_uncertainty(tmp_path):
    """NaN, ROS's "unknown" (-1 first), all zeros and a negative variance: those poses keep
    their error but leave the uncertainty scores, and the JSON files stay strict JSON. Before,
    a NaN covariance counted as inside the 95 % ellipsoid and NaN went into metrics.json."""
    bag, gt, _ = _gt_bag(tmp_path)
    unknown = np.zeros(36)
    unknown[0] = -1.0
    negative = np.diag([-0.01] + [0.01] * 5).reshape(36)
    replaced = {6: np.full(36, np.nan), 7: unknown, 8: np.zeros(36), 9: negative}
    est_bag = _covariance_bag(tmp_path / "est", gt, 0.05, 0.4, replaced)
    report = evaluate_bag(
        est_bag, tmp_path / "eval", ground_truth_bag=bag, estimate_topic="/pose_cov"
    )
    assert report.metrics.num_matched == 6
    u = report.uncertainty["all"]
    assert u.count == 2 and u.beyond == 2 and u.coverage == 0.0
    assert _strict_json(report.metrics_json)["uncertainty"]["all"]["count"] == 2
    assert len(_strict_json(tmp_path / "eval" / "uncertainty.json")["mahalanobis"]) == 2


def test_a_folder_of_an_earlier_run_keeps_only_the_files_of_the_latest(tmp_path):
    """A run without covariances removes the earlier uncertainty.json; a run that fails leaves
    no metrics.json (which would describe the earlier run beside its files)."""
    bag, gt, _ = _gt_bag(tmp_path)
    out = tmp_path / "eval"
    cov_bag = _covariance_bag(tmp_path / "est", gt, 0.05, 0.0)
    evaluate_bag(cov_bag, out, ground_truth_bag=bag, estimate_topic="/pose_cov")
    assert (out / "uncertainty.json").is_file()
    evaluate_bag(_estimate_bag(tmp_path / "plain", gt), out, ground_truth_bag=bag)
    assert not (out / "uncertainty.json").exists() and (out / "metrics.json").is_file()
    odom = Trajectory(gt.stamps_ns, gt.world_from_cam, frame_id="odom")
    with pytest.raises(ValueError, match="not comparable"):
        evaluate(odom, gt, out)
    assert not (out / "metrics.json").exists()


def test_sigterm_during_record_synthetic_leaves_neither_a_render_nor_a_partial_bag(tmp_path):
    """SIGTERM while it renders: exit 130 and its temporary render folder removed. Before, the
    process died at once and left the render (218 MB at 640×480) behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out" / "synth"
    cmd = [sys.executable, "-m", "relformer_ros.tools.bag", "record-synthetic", str(out)]
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp.glob("relformer-render-*/*/*.png")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, output
    assert list(tmp.iterdir()) == []
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_an_empty_ground_truth_is_an_error_not_zero_of_zero(tmp_path):
    _, gt, _ = _gt_bag(tmp_path)
    empty = tmp_path / "empty.tum"
    empty.write_text("# timestamp tx ty tz qx qy qz qw\n")
    est = _estimate_bag(tmp_path / "est", gt)
    with pytest.raises(ValueError, match=r"empty\.tum: no ground-truth poses to score against"):
        evaluate_bag(est, tmp_path / "eval", ground_truth_tum=empty)


def test_cli_eval_hints_at_the_tolerance_and_refuses_to_write_into_a_bag(tmp_path, capsys):
    bag, gt, _ = _gt_bag(tmp_path)
    est = _estimate_bag(tmp_path / "est", gt, latency_ns=0)
    shifted = Trajectory(gt.stamps_ns + 7_000_000, gt.world_from_cam)  # stamps 7 ms later
    late = _estimate_bag(tmp_path / "late", shifted)
    argv = ["eval", str(late), "--ground-truth-bag", str(bag), "--out", str(tmp_path / "e")]
    assert bag_cli.main(argv) == 1  # nothing scored: an error, not "0/6 localized" and exit 0
    err = capsys.readouterr().err
    assert re.search(r"none of the \d+ estimates' stamps equals a ground-truth stamp \(estimates "
                     r"[\d.]+ to [\d.]+ s, ground truth [\d.]+ to [\d.]+ s", err), err  # fmt: skip
    assert "--tolerance-ms" in err
    assert bag_cli.main([*argv, "--tolerance-ms", "1"]) == 1
    assert "estimates' stamps is within 1 ms of a ground-truth stamp" in capsys.readouterr().err
    assert bag_cli.main([*argv, "--tolerance-ms", "10"]) == 0
    elsewhere = _estimate_bag(
        tmp_path / "later", Trajectory(gt.stamps_ns + 100 * 10**9, gt.world_from_cam)
    )
    argv = ["eval", str(elsewhere), "--ground-truth-bag", str(bag), "--out", str(tmp_path / "e")]
    assert bag_cli.main(argv) == 1
    assert "none of the 12 estimates is stamped in the query segments" in capsys.readouterr().err
    assert bag_cli.main(["eval", str(est), "--ground-truth-bag", str(bag), "--out", str(bag)]) == 2
    assert "is a bag" in capsys.readouterr().err
    assert not (bag / "metrics.json").exists()


def test_cli_from_7scenes_refuses_separate_bags_of_one_sequence(tmp_path, capsys):
    from relformer_ros.data.synthetic.writer import SevenScenesWriter

    seq = tmp_path / "scene" / "seq-01"
    intr = Intrinsics(4, 3, 3.0, 3.0, 2.0, 1.5)
    with SevenScenesWriter(tmp_path / "scene", intr) as writer:
        writer.write_frame(1, 0, np.zeros((3, 4, 3), np.uint8), None, np.eye(4))
        writer.write_splits((1,), ())
    argv = ["from-7scenes", str(seq), str(tmp_path / "out"), "--separate-bags"]
    assert bag_cli.main(argv) == 2
    assert "--separate-bags needs a scene" in capsys.readouterr().err
