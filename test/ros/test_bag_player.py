"""relformer-bag play / eval --live over a real ROS graph: a player process, subscribers here."""

import contextlib
import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
import rclpy.parameter
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from relformer_ros.bags.trajectory import read_live_record
from relformer_ros.bags.writer import SequenceSource, write_posed_bag
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.bag_player import PlaybackError, PlayOptions, play_bag

N = 15
PERIOD_S = 1 / 30
# best effort like the node's SENSOR_QOS, but deep enough that a busy test never drops a frame
BEST_EFFORT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT
)


@pytest.fixture
def bag(tmp_path):
    intr = Intrinsics(8, 6, 7.0, 7.0, 4.0, 3.0)
    rng = np.random.default_rng(0)
    frames = []
    for i in range(N):
        pose = np.eye(4)
        pose[:3, 3] = (0.1 * i, 0.0, 1.0)
        frames.append((rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), pose))
    path = tmp_path / "bag"
    segments = write_posed_bag(path, [SequenceSource("seq-01", "query", frames)], intr)
    return path, segments[0].start_ns, frames


def _start(args, env):
    cmd = [sys.executable, "-m", "relformer_ros.tools.bag", *args, "--wait-for-subscribers", "30"]
    return subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


@dataclasses.dataclass
class _Run:
    """A ``relformer-bag`` process; its exit code and output once the block has ended."""

    proc: subprocess.Popen
    code: int | None = None
    out: str = ""


@contextlib.contextmanager
def _running(args, env, interrupt=False):
    """Run ``relformer-bag ARGS`` for the block; at its end (SIGINT first if ``interrupt``)
    wait for the process, killing it after 20 s."""
    run = _Run(_start(args, env))
    try:
        yield run
    finally:
        run.code, run.out = _finish(run.proc, interrupt)


@contextlib.contextmanager
def _listener(name, **kwargs):
    """An rclpy node of this process (its own init and shutdown) for the block."""
    rclpy.init()
    try:
        node = rclpy.create_node(name, **kwargs)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def _finish(proc, interrupt=False):
    if interrupt and proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out


def _spin_until(node, done, proc, timeout=40.0):
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if proc.poll() is not None:  # drain what is still queued, then stop
            for _ in range(20):
                rclpy.spin_once(node, timeout_sec=0.05)
            break


def _stamp(msg):
    return conversions.time_to_ns(msg.header.stamp)


def test_play_publishes_recorded_stamps_at_recorded_rate_with_remap(bag, ros_env):
    path, start_ns, frames = bag
    images, poses, infos, unmapped = [], [], [], []
    args = ["play", str(path), "--remap", "/camera/image_raw:=/replay/image"]
    with _running(args, ros_env) as run, _listener("bag_player_test") as node:
        node.create_subscription(Image, "/replay/image", images.append, BEST_EFFORT)
        node.create_subscription(Image, "/camera/image_raw", unmapped.append, BEST_EFFORT)
        node.create_subscription(CameraInfo, "/camera/camera_info", infos.append, BEST_EFFORT)
        node.create_subscription(
            PoseStamped, "/ground_truth/pose", lambda m: poses.append((time.monotonic(), m)), 50
        )
        _spin_until(node, lambda: len(poses) == N and len(images) == N, run.proc)
    code, out = run.code, run.out
    assert code == 0, out
    expected = [start_ns + round(i * 1e9 / 30) for i in range(N)]
    assert [_stamp(m) for _, m in poses] == expected, out
    assert [_stamp(m) for m in images] == expected
    assert len(infos) == N and not unmapped
    for msg, (rgb, _) in zip(images, frames, strict=True):
        np.testing.assert_array_equal(conversions.image_to_rgb(msg), rgb)
        assert msg.header.frame_id == "camera_optical_frame"
    matrix, frame_id, _ = conversions.pose_stamped_to_matrix(poses[-1][1])
    np.testing.assert_allclose(matrix, frames[-1][1], atol=1e-12)
    assert frame_id == "map"
    span = poses[-1][0] - poses[0][0]
    recorded = (N - 1) * PERIOD_S
    # loose bounds (a loaded CI machine delays callbacks); as-fast-as-possible would be ~0.01 s
    assert 0.4 * recorded < span < 2.0 * recorded + 0.3, (
        f"replayed {recorded:.3f} s in {span:.3f} s"
    )
    assert "/replay/image" in out and f"done: {3 * N} messages" in out


def test_play_with_clock_publishes_the_bag_time_for_use_sim_time(bag, ros_env):
    """``--clock``: /clock runs on the bag's timeline (from its first stamp, at the rate), and a
    node with use_sim_time reads it as its time."""
    path, start_ns, _ = bag
    clocks, images = [], []
    args = ["play", str(path), "--clock", "200", "--rate", "0.5", "--loop", "--delay", "0.5"]
    sim_time = [rclpy.parameter.Parameter("use_sim_time", value=True)]
    with (
        _running(args, ros_env, interrupt=True) as run,
        _listener("clock_test", parameter_overrides=sim_time) as node,
    ):
        node.create_subscription(Clock, "/clock", clocks.append, qos.CLOCK_QOS)
        node.create_subscription(Image, "/camera/image_raw", images.append, BEST_EFFORT)
        _spin_until(node, lambda: len(clocks) >= 100 and len(images) >= N // 2, run.proc)
        sim_now = node.get_clock().now().nanoseconds
    assert run.code == 0, run.out  # a loop ends by SIGINT
    stamps = [conversions.time_to_ns(c.clock) for c in clocks]
    end_ns = start_ns + round((N - 1) * 1e9 / 30)
    assert all(start_ns <= t <= end_ns + 0.2e9 for t in stamps), (start_ns, stamps[:3], end_ns)
    first_pass = stamps[
        : next((i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]), None)
    ]
    assert first_pass == sorted(first_pass) and first_pass[-1] > first_pass[0]
    assert start_ns <= sim_now <= end_ns + 0.2e9, "the node's clock is not the bag's"
    # during --delay (and the wait for subscribers) /clock holds the bag's start, as ros2 bag
    # play's; it began only with the first message
    assert stamps[0] == start_ns and stamps.count(start_ns) > 10, stamps[:3]


def test_play_stopped_before_the_end_exits_130(bag, ros_env):
    """As eval --live, the converters and record-synthetic: Ctrl-C before the end of the bag
    is not a complete replay (it exited 0); a --loop, which ends only so, exits 0 (above)."""
    path, _, _ = bag
    poses = []
    with (
        _running(["play", str(path), "--rate", "0.05"], ros_env, interrupt=True) as run,
        _listener("bag_player_stop_test") as node,
    ):
        node.create_subscription(PoseStamped, "/ground_truth/pose", poses.append, 50)
        _spin_until(node, lambda: len(poses) >= 2, run.proc)
    assert run.code == 130, run.out
    assert "stopped:" in run.out and 2 <= len(poses) < N


def test_play_rate_loop_offset_duration_and_clean_sigint(bag, ros_env):
    path, start_ns, _ = bag
    args = [
        "play",
        str(path),
        "--loop",
        "--rate",
        "3",
        "--start-offset",
        "0.21",
        "--duration",
        "0.2",
    ]
    poses, images = [], []
    with (
        _running([*args, "--topics", "ground_truth/pose"], ros_env, interrupt=True) as run,
        _listener("bag_player_loop_test") as node,
    ):
        node.create_subscription(
            PoseStamped, "/ground_truth/pose", lambda m: poses.append((time.monotonic(), m)), 50
        )
        node.create_subscription(Image, "/camera/image_raw", images.append, BEST_EFFORT)
        _spin_until(node, lambda: len(poses) >= 20, run.proc)
    assert run.code == 0, run.out  # a loop ends by SIGINT
    assert "stopped:" in run.out and not images  # only the selected topic
    per_pass = [start_ns + round(i * 1e9 / 30) for i in range(7, 13)]  # 0.21 s to 0.41 s
    stamps = [_stamp(m) for _, m in poses]
    assert stamps[: 2 * len(per_pass)] == per_pass * 2, stamps
    gaps = np.diff([t for t, _ in poses[: len(per_pass)]])
    assert 0.3 * PERIOD_S / 3 < np.median(gaps) < 3 * PERIOD_S / 3, gaps


def test_eval_live_records_the_node_outputs(bag, ros_env, tmp_path):
    path, _, _ = bag
    out_dir = tmp_path / "eval"
    answered = []
    args = ["eval", str(path), "--live", "--out", str(out_dir)]
    with _running(args, ros_env) as run, _listener("fake_relocalizer") as node:
        pub = node.create_publisher(PoseStamped, "/pose", qos.POSE_QOS)

        def relocalize(msg):  # a "node" that is 5 cm off in x and answers every image
            matrix, frame_id, stamp = conversions.pose_stamped_to_matrix(msg)
            matrix[0, 3] += 0.05
            pub.publish(conversions.matrix_to_pose_stamped(matrix, frame_id, stamp))
            answered.append(stamp)

        node.create_subscription(PoseStamped, "/ground_truth/pose", relocalize, 50)
        _spin_until(node, lambda: False, run.proc)
    code, out = run.code, run.out
    assert code == 0, out
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["num_ground_truth"] == N
    assert metrics["num_matched"] >= N - 2, out  # the last answers may miss the 0.5 s grace
    assert metrics["position_m"]["median"] == pytest.approx(0.05)
    assert 0 <= metrics["latency_ms"]["median"] < 1000
    assert (out_dir / "trajectory.png").is_file() and (out_dir / "estimate_bag").is_dir()


@pytest.mark.parametrize("given", [[], ["--estimate-type", "PoseWithCovarianceStamped"]])
def test_eval_live_records_a_pose_with_covariance_topic_as_such(bag, ros_env, tmp_path, given):
    """The node's pose_with_covariance is PoseWithCovarianceStamped: the recorder takes the
    type its publisher offers. Before, it subscribed as PoseStamped, matched nothing and
    scored 0 of N with exit 0. It takes the reliability offered too: this publisher is best
    effort, which the recorder's reliable subscription never heard (0 recorded, exit 0), with
    the type given or looked up."""
    from rosbags.rosbag2 import Reader

    path, _, _ = bag
    out_dir = tmp_path / "eval"
    with _listener("fake_relocalizer_cov") as node:
        pub = node.create_publisher(
            PoseWithCovarianceStamped, "/pose_with_covariance", qos.keep_last(10, reliable=False)
        )

        def relocalize(msg):
            matrix, frame_id, stamp = conversions.pose_stamped_to_matrix(msg)
            out = conversions.matrix_to_pose_with_covariance(
                matrix, np.eye(6) * 1e-4, frame_id, stamp
            )
            pub.publish(out)

        node.create_subscription(PoseStamped, "/ground_truth/pose", relocalize, 50)
        args = ["eval", str(path), "--live", "--estimate-topic", "/pose_with_covariance", *given]
        with _running([*args, "--out", str(out_dir)], ros_env) as run:
            _spin_until(node, lambda: False, run.proc)
    code, out = run.code, run.out
    assert code == 0, out
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["num_matched"] >= N - 2, out
    with Reader(out_dir / "estimate_bag") as reader:
        (conn,) = reader.connections
    assert conn.msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped"


def test_eval_live_stopped_by_a_signal_scores_nothing_and_keeps_the_poses(bag, ros_env, tmp_path):
    """SIGINT mid-replay: exit 130, no metrics of a partial replay, the recorded bag kept, and
    none of the results an earlier run left in --out (they stayed beside the new bag). Before,
    it scored the half it had played and exited 0."""
    path, _, _ = bag
    out_dir = tmp_path / "eval"
    earlier = tmp_path / "earlier"
    _copy_bag(path, earlier, extra_topic="/pose")
    code, out = _finish(_start(["eval", str(earlier), "--out", str(out_dir)], ros_env))
    assert code == 0 and (out_dir / "metrics.json").is_file(), out
    args = ["eval", str(path), "--live", "--rate", "0.05", "--estimate-type", "PoseStamped"]
    poses = []
    with (
        _running([*args, "--out", str(out_dir)], ros_env, interrupt=True) as run,
        _listener("eval_live_listener") as node,
    ):
        node.create_subscription(PoseStamped, "/ground_truth/pose", poses.append, 50)
        _spin_until(node, lambda: len(poses) >= 2, run.proc)
    code, out = run.code, run.out
    assert 2 <= len(poses) < N, out
    assert code == 130, out
    assert "not scored" in out
    assert sorted(p.name for p in out_dir.iterdir()) == ["estimate_bag"]
    assert (out_dir / "estimate_bag" / "metadata.yaml").is_file()
    # the bag says its replay was stopped, and scoring it says so (it read as a whole run)
    stopped = out_dir / "estimate_bag"
    assert read_live_record(stopped) == {"replayed": str(path), "complete": False}
    score = ["eval", str(stopped), "--ground-truth-bag", str(path), "--out", str(tmp_path / "s")]
    _, out = _finish(_start(score, ros_env))  # no node answered: exit 1, nothing scored
    assert f"{stopped} records a replay of {path} that was stopped before its end" in out, out
    # a live run again into the same --out replaces it (it was refused: "exists")
    with (
        _running([*args, "--rate", "20", "--out", str(out_dir)], ros_env) as again,
        _listener("eval_live_again") as node,
    ):
        node.create_subscription(PoseStamped, "/ground_truth/pose", lambda m: None, 50)
        _spin_until(node, lambda: False, again.proc)
    assert f"removed {stopped} (an earlier run's)" in again.out, again.out
    assert read_live_record(stopped) == {"replayed": str(path), "complete": True}


def test_eval_live_refuses_an_estimate_bag_it_did_not_record(bag, ros_env, tmp_path):
    """An --out whose estimate_bag is not an earlier live run's record is left as it is."""
    path, _, _ = bag
    out_dir = tmp_path / "eval"
    _copy_bag(path, out_dir / "estimate_bag")
    before = sorted(p.name for p in (out_dir / "estimate_bag").iterdir())
    args = ["eval", str(path), "--live", "--out", str(out_dir)]
    code, out = _finish(_start(args, ros_env))
    assert code == 2 and "is no estimate bag of an earlier eval --live" in out, out
    assert sorted(p.name for p in (out_dir / "estimate_bag").iterdir()) == before


def test_play_refuses_to_remap_a_topic_onto_one_of_another_type(bag, ros_env):
    path, _, _ = bag
    proc = _start(["play", str(path), "--remap", "/ground_truth/pose:=/camera/image_raw"], ros_env)
    code, out = _finish(proc)
    assert code == 1, out
    assert "one topic, one type" in out and "Traceback" not in out
    assert "publishing" not in out  # refused before any publisher (it logged one first)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--start-offset", "100"], "past the end of"),
        (["--remap", "/camera/image_raw:=bad name!"], "is not a valid ROS topic name"),
    ],
)
def test_play_refuses_an_offset_past_the_end_and_a_bad_topic_name(bag, ros_env, args, message):
    """Before: 0 messages and exit 0; rclpy's InvalidTopicNameException traceback."""
    path, _, _ = bag
    code, out = _finish(_start(["play", str(path), *args], ros_env))
    assert code == 1, out
    assert message in out and "Traceback" not in out


def test_a_player_refused_at_construction_leaves_no_open_descriptor(bag, ros_env):
    """A start offset past the end, ten times in one process: the bag and the stop event's
    pipe are closed each time (the pipe leaked two descriptors a refusal)."""
    import os
    import pathlib

    from relformer_ros.ros.bag_player import Player

    def pipes() -> int:  # DDS may open and close sockets meanwhile; it opens no pipe here
        fds = pathlib.Path("/proc/self/fd")
        return sum(os.readlink(fd).startswith("pipe:") for fd in fds.iterdir() if fd.exists())

    path, _, _ = bag
    with _listener("player_refusals") as node:
        before = pipes()
        for _ in range(10):
            with pytest.raises(PlaybackError, match="past the end"):
                Player(node, path, PlayOptions(start_offset_s=100.0))
        assert pipes() == before


def test_segment_option_selects_the_recorded_time_range(tmp_path):
    from relformer_ros.ros.bag_player import message_type, parse_remaps
    from relformer_ros.tools import bag as bag_cli

    frames = [(np.zeros((2, 2, 3), np.uint8), np.eye(4))] * 3
    path = tmp_path / "two"
    intr = Intrinsics(2, 2, 2.0, 2.0, 1.0, 1.0)
    sources = [
        SequenceSource("seq-01", "mapping", frames),
        SequenceSource("seq-02", "query", frames),
    ]
    mapping, query = write_posed_bag(path, sources, intr, gap_s=1.0)
    args = bag_cli.build_parser().parse_args(["play", str(path), "--segment", "query"])
    options = bag_cli._play_options(args)
    assert options.start_offset_s == pytest.approx((query.start_ns - mapping.start_ns) / 1e9)
    assert options.duration_s == pytest.approx((query.end_ns - query.start_ns) / 1e9)
    assert parse_remaps(["a:=/b", "/c:=d"]) == {"/a": "/b", "/c": "d"}
    with pytest.raises(PlaybackError, match="bad remapping"):
        parse_remaps(["/a=/b"])
    # the same source twice: rcl keeps the first, a dict kept the last, without a word
    with pytest.raises(PlaybackError, match=r"/a is remapped twice \(/b and /c\); give one"):
        parse_remaps(["/a:=/b", "a:=/c"])
    with pytest.raises(PlaybackError, match="rate must be > 0"):
        PlayOptions(rate=0)
    assert message_type("sensor_msgs/msg/Image") is Image
    with pytest.raises(PlaybackError, match="'nope_msgs/msg/Thing' is not importable"):
        message_type("nope_msgs/msg/Thing")
    with pytest.raises(PlaybackError, match="expected pkg/msg/Type"):
        message_type("Image")


def test_a_topic_of_a_type_not_importable_here_is_skipped_unless_asked_for(ros_env, tmp_path):
    """A bag with a custom message type beside the camera's (a robot's own package): the rest
    is replayed, as ``ros2 bag play`` does; it refused the whole bag. Asked for by --topics, or
    all there is: refused, naming it."""
    from rosbags.rosbag2 import Writer

    from relformer_ros.bags import messages

    path = tmp_path / "mixed"
    with Writer(path, version=9) as writer:
        odd = writer.add_connection(
            "/odd", "my_pkg/msg/Foo", msgdef="int32 a", rihs01="RIHS01_" + "0" * 64
        )
        info = writer.add_connection(
            "/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=messages.typestore()
        )
        cdr = messages.serialize(
            messages.camera_info_message(Intrinsics(8, 6, 7.0, 7.0, 4.0, 3.0), 10, "cam")
        )
        for i in range(3):
            writer.write(odd, 10 + i, b"\x00\x01\x00\x00\x07\x00\x00\x00")
            writer.write(info, 10 + i, cdr)
    options = PlayOptions(wait_for_subscribers_s=0.0)
    report = play_bag(path, options, handle_signals=False)
    assert report.counts == {"/camera/camera_info": 3}
    only_odd = dataclasses.replace(options, topics=("/odd",))
    with pytest.raises(PlaybackError, match="'my_pkg/msg/Foo' is not importable"):
        play_bag(path, only_odd, handle_signals=False)


def test_a_pass_over_a_bag_its_metadata_overcounts_says_what_is_missing(bag, ros_env, tmp_path):
    """A metadata.yaml that lists more messages than the storage holds (a damaged file): the
    pass said "done" as if whole; it now counts what is missing (eval refuses such a bag)."""
    import shutil

    import yaml

    path = tmp_path / "overcounted"
    shutil.copytree(bag[0], path)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["topics_with_message_count"][0]["message_count"] += 5
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta))
    report = play_bag(path, PlayOptions(wait_for_subscribers_s=0.0), handle_signals=False)
    assert report.missing == 5 and not report.stopped
    whole = play_bag(bag[0], PlayOptions(wait_for_subscribers_s=0.0), handle_signals=False)
    assert whole.missing == 0


def test_a_query_segment_replay_still_publishes_the_static_transforms(ros_env, tmp_path):
    """Before: /tf_static, written once at the mapping segment's start, was never replayed for
    ``--segment query``, so a node started for it got no base_link -> camera (no TF, no base
    pose)."""
    from tf2_msgs.msg import TFMessage

    from relformer_ros.bags.odometry import OdometryDrift

    frames = [(np.zeros((2, 2, 3), np.uint8), np.eye(4))] * 3
    path = tmp_path / "odom"
    sources = [
        SequenceSource("seq-01", "mapping", frames),
        SequenceSource("seq-02", "query", frames),
    ]
    write_posed_bag(
        path, sources, Intrinsics(2, 2, 2.0, 2.0, 1.0, 1.0), gap_s=1.0, odometry=OdometryDrift()
    )
    static, images = [], []
    args = ["play", str(path), "--segment", "query", "--topics", "/tf_static", "/camera/image_raw"]
    with _running(args, ros_env) as run, _listener("bag_player_static_test") as node:
        node.create_subscription(TFMessage, "/tf_static", static.append, qos.TF_STATIC_QOS)
        node.create_subscription(Image, "/camera/image_raw", images.append, BEST_EFFORT)
        _spin_until(node, lambda: static and len(images) >= 3, run.proc)
    assert run.code == 0, run.out
    assert len(images) == 3 and len(static) == 1, run.out
    edge = static[0].transforms[0]
    assert (edge.header.frame_id, edge.child_frame_id) == ("base_link", "camera_optical_frame")


def test_play_carries_1280x720_frames_to_a_best_effort_subscriber(ros_env, tmp_path):
    """The player publishes with the large-images Fast DDS profile (config/), so full-size
    frames reach a best-effort subscriber that has no profile of its own."""
    from rclpy.serialization import serialize_message

    from relformer_ros.bags.writer import write_raw_messages
    from relformer_ros.fastdds_profile import PROFILE_VARS

    frames, period_ns = 30, 50_000_000  # 20 Hz
    msg = Image(width=1280, height=720, encoding="rgb8", step=1280 * 3)
    msg.data = np.random.default_rng(0).integers(0, 256, 1280 * 720 * 3, np.uint8).tobytes()
    records = []
    for i in range(frames):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod((i + 1) * period_ns, 10**9)
        records.append(((i + 1) * period_ns, serialize_message(msg)))
    write_raw_messages(tmp_path / "big", "/camera/image_raw", "sensor_msgs/msg/Image", records)
    del records
    env = {k: v for k, v in ros_env.items() if k not in PROFILE_VARS}
    sizes = []
    with (
        _running(["play", str(tmp_path / "big")], env) as run,
        _listener("bag_player_large_test") as node,
    ):
        node.create_subscription(
            Image, "/camera/image_raw", lambda raw: sizes.append(len(raw)), BEST_EFFORT, raw=True
        )
        _spin_until(node, lambda: len(sizes) == frames, run.proc)
    code, out = run.code, run.out
    assert code == 0, out
    print(f"{len(sizes)} of {frames} 1280x720 frames arrived")
    assert len(sizes) >= 0.95 * frames and min(sizes) > 1280 * 720 * 3, out


def test_a_loop_publishes_its_clock_jump_before_the_new_pass_messages(bag, ros_env):
    """Each pass's /clock goes out before its first message: the clock thread published the
    jump back at its next tick, so a new pass's first messages (odometry on /tf among them)
    could come while /clock still said the last pass's end, and a node on sim time then
    cleared them with the old pass's odometry when the jump came. The order is the player's:
    by the messages' source timestamps (DDS does not keep it across topics on delivery), with
    every /clock kept."""
    path, _, _ = bag
    clocks = []  # (source timestamp, /clock in ns) of every /clock
    pass_starts = []  # (the image stamp, its source timestamp) of each pass's first image
    last_image = [None]

    def on_clock(msg, info):
        clocks.append((info["source_timestamp"], conversions.time_to_ns(msg.clock)))

    def on_image(msg, info):
        stamp = _stamp(msg)
        if last_image[0] is None or stamp < last_image[0]:
            pass_starts.append((stamp, info["source_timestamp"]))
        last_image[0] = stamp

    args = ["play", str(path), "--clock", "20", "--rate", "2", "--loop"]
    with (
        _running(args, ros_env, interrupt=True) as run,
        _listener("loop_clock_test") as node,
    ):
        # every /clock: at keep-last 1 a tick overwrote the jump before the listener took it
        node.create_subscription(Clock, "/clock", on_clock, qos.keep_last(100))
        node.create_subscription(Image, "/camera/image_raw", on_image, BEST_EFFORT)
        _spin_until(node, lambda: len(pass_starts) >= 5, run.proc)
    assert run.code == 0, run.out  # a loop ends by SIGINT
    assert len(pass_starts) >= 5, pass_starts
    # the first pass: the clock may not be heard yet. A tick may follow the jump before the
    # image is sent (the bag's time runs on): within 0.1 s, where the last pass ended 0.47 s on
    for stamp, sent in pass_starts[1:]:
        before = [clock for at, clock in clocks if at <= sent]
        assert before and before[-1] <= stamp + 100_000_000, (stamp, before[-3:])


def test_the_clock_thread_ends_with_the_playback_at_any_clock_rate(bag, ros_env):
    """At 0.2 Hz the /clock thread sleeps 5 s between messages; it still ends when the bag does
    (rather than outliving the node it publishes from)."""
    path, _, _ = bag
    report = play_bag(
        path, PlayOptions(clock_hz=0.2, wait_for_subscribers_s=0.0), handle_signals=False
    )
    assert sum(report.counts.values()) > 0
    clock_threads = ("player-clock", "(_publish_clock)")  # its name, or the default one
    alive = [t.name for t in threading.enumerate() if t.name.endswith(clock_threads)]
    assert alive == []


def _copy_bag(src, dst, shift_s: float = 0.0, extra_topic: str | None = None):
    """``src`` rewritten to ``dst`` with every log time moved by ``shift_s`` (header stamps as
    they were, as a bag recorded by another machine's clock has them), and with ``extra_topic``
    holding a copy of the ground truth poses (an earlier live run's estimates)."""
    from rosbags.rosbag2 import Reader, Writer

    from relformer_ros.bags import messages

    shift = round(shift_s * 1e9)
    with Reader(src) as reader, Writer(dst, version=9) as writer:
        conns = {
            c.id: writer.add_connection(c.topic, c.msgtype, typestore=messages.typestore())
            for c in reader.connections
        }
        extra = None
        if extra_topic:
            extra = writer.add_connection(
                extra_topic, messages.POSE_STAMPED, typestore=messages.typestore()
            )
        for conn, log_ns, raw in reader.messages():
            writer.write(conns[conn.id], log_ns + shift, raw)
            if extra is not None and conn.topic == "/ground_truth/pose":
                writer.write(extra, log_ns + shift, raw)


def _echo_node(node):
    """A "node" that answers each ground-truth pose at once with a pose of its stamp."""
    pub = node.create_publisher(PoseStamped, "/pose", qos.POSE_QOS)
    node.create_subscription(PoseStamped, "/ground_truth/pose", pub.publish, 50)


@pytest.mark.parametrize("shift_s", [5.0, -0.5])
def test_eval_live_latency_is_the_nodes_whatever_the_log_times_and_the_rate(
    bag, ros_env, tmp_path, shift_s
):
    """Log times 5 s after the stamps (or 0.5 s before), replayed at 4x: the latency is the
    echo's (a few ms). Before, it was the log-time offset plus the latency x rate: 5002 ms and
    -497 ms."""
    path, _, _ = bag
    shifted = tmp_path / "shifted"
    _copy_bag(path, shifted, shift_s=shift_s)
    out_dir = tmp_path / "eval"
    args = ["eval", str(shifted), "--live", "--rate", "4", "--estimate-type", "PoseStamped"]
    with _listener("echo_relocalizer") as node:
        _echo_node(node)
        with _running([*args, "--out", str(out_dir)], ros_env) as run:
            _spin_until(node, lambda: False, run.proc)
    assert run.code == 0, run.out
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["num_matched"] >= N - 2, run.out
    assert 0 <= metrics["latency_ms"]["median"] < 500, metrics["latency_ms"]
    assert "latency is measured on the bag's clock" not in run.out


def test_eval_live_does_not_replay_the_bags_own_estimates(bag, ros_env, tmp_path):
    """A bag that holds /pose (an earlier live run's): its poses are not replayed, so with no
    localizer running nothing is recorded. Before: "20/20 localized, 0.01 m", exit 0."""
    path, _, _ = bag
    with_estimates = tmp_path / "with_estimates"
    _copy_bag(path, with_estimates, extra_topic="/pose")
    out_dir = tmp_path / "eval"
    args = ["eval", str(with_estimates), "--live", "--estimate-type", "PoseStamped"]
    with (
        _running([*args, "--out", str(out_dir)], ros_env) as run,
        _listener("own_estimates_listener") as node,
    ):
        node.create_subscription(PoseStamped, "/ground_truth/pose", lambda m: None, 50)
        _spin_until(node, lambda: False, run.proc)
    assert "not replaying /pose" in run.out, run.out
    assert "recorded 0 poses" in run.out, run.out


def test_a_clock_rate_of_zero_is_refused(bag, ros_env):
    """``--clock 0`` played the bag and published no /clock, exit 0: a use_sim_time node got
    no time at all."""
    path, _, _ = bag
    code, out = _finish(_start(["play", str(path), "--clock", "0"], ros_env))
    assert code == 2, out
    assert "argument --clock: must be a finite number > 0, got 0" in out, out


def test_a_loop_over_no_time_is_refused(bag, ros_env):
    """--loop --duration 0 republished one stamp as fast as the CPU allowed (12.8 M messages
    in 10 minutes at 98 % CPU)."""
    path, _, _ = bag
    code, out = _finish(_start(["play", str(path), "--loop", "--duration", "0"], ros_env))
    assert code == 1, out
    assert "a loop needs a duration > 0 s" in out and "Traceback" not in out
