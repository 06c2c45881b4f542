"""How the node starts and stops as a process: its command line, its log's names, early signals."""

import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Log, LoggerLevel
from rcl_interfaces.srv import GetLoggerLevels, SetLoggerLevels
from rclpy.logging import LoggingSeverity
from rclpy.qos import DurabilityPolicy, QoSProfile
from relformer_interfaces.srv import AddAnchor
from std_srvs.srv import Trigger

from relformer_ros.ros import conversions
from relformer_ros.ros.localizer_process import NODE_COMMAND, ros_args


@pytest.mark.parametrize(
    "args, message",
    [
        (["--params-file", "/nonexistent/params.yaml"], "Couldn't parse params file"),
        (["-r", "image:=/9bad"], "Couldn't parse remap rule: '-r image:=/9bad'"),
        (["-r", "__ns:=robot1"], "Couldn't parse remap rule: '-r __ns:=robot1'"),
        (["--log-level", "loud"], "Couldn't parse log level: '--log-level loud'"),
        (["--foo"], "unknown ROS argument(s) ['--foo']"),
    ],
)
def test_bad_ros_arguments_are_one_line_and_exit_2(ros_env, args, message):
    """Before: an 18-line RCLError / UnknownROSArgsError traceback and exit 1."""
    done = subprocess.run(
        [*NODE_COMMAND, "--ros-args", *args],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2, done.stderr
    assert f"relformer_localizer: invalid ROS arguments: {message}" in done.stderr
    assert "Traceback" not in done.stderr and "/src/rcl/" not in done.stderr


@pytest.mark.parametrize(
    "args, code, said",
    [
        (["--help"], 0, "usage: localizer_node.py [--managed] [--ros-args"),
        (["--managd"], 2, "localizer_node.py: error: unrecognized arguments: --managd"),
        (["--man"], 2, "unrecognized arguments: --man"),  # no abbreviation of --managed
        (["image:=/camera"], 2, "unrecognized arguments: image:=/camera"),  # --ros-args missing
    ],
)
def test_the_nodes_own_flags_give_usage_and_unknown_ones_are_refused(ros_env, args, code, said):
    """Before --ros-args the node takes --managed and --help only, and answers before it loads
    the model. Before, --help started a live node and a misspelt --managed an unmanaged one,
    without a word."""
    done = subprocess.run(
        [*NODE_COMMAND, *args, "--ros-args", "-p", "threads:=1"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == code, (done.stdout, done.stderr)
    assert said in done.stdout + done.stderr
    assert "loaded checkpoint" not in done.stdout + done.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_node_still_imports_ends_it_with_exit_0(ros_env, sig):
    """Before: SIGINT in the first ~1.5 s (torch importing) printed a KeyboardInterrupt
    traceback and exited -2; SIGTERM killed it (-15)."""
    for _ in range(3):  # the window between rclpy's and torch's imports is ~0.2 s: retried
        proc = subprocess.Popen(
            NODE_COMMAND, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        deadline = time.monotonic() + 20.0
        while not _loaded(proc.pid, "_rclpy_pybind11"):  # the node module imports; torch next
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.005)
        importing = not _loaded(proc.pid, "libtorch_cpu")
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
        if importing:
            break
    assert importing, "torch was imported before every signal: no start-up left to test"
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out


def _loaded(pid: int, library: str) -> bool:
    """Whether process ``pid`` has mapped a shared library whose path contains ``library``."""
    with open(f"/proc/{pid}/maps") as maps:
        return any(library in line for line in maps)


def test_a_renamed_node_logs_under_its_name_and_reaches_rosout(ros_env, tmp_path):
    """Before: the package's log records (the checkpoint line, its warnings and errors) went to
    a logger named ``relformer_localizer`` whatever ``__node`` / ``__ns`` said, so they never
    reached /rosout and ``--log-level <node>:=warn`` did not quiet them; the /diagnostics
    status was named without the namespace (two instances' statuses merged)."""
    args = ros_args({"threads": 1}, {"__node": "loc_front", "__ns": "/robot1"})
    rclpy.init()
    try:
        listener = rclpy.create_node("rosout_listener")
        names: set[str] = set()
        latched = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        listener.create_subscription(Log, "/rosout", lambda m: names.add(m.name), latched)
        statuses: set[str] = set()
        listener.create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: statuses.update(s.name for s in m.status), 10
        )
        heard = lambda: "robot1.loc_front.model.checkpoint" in names and bool(statuses)  # noqa: E731
        command = [*NODE_COMMAND, *args]
        log = _log_until_active(command, ros_env, tmp_path / "a.log", listener, heard)
        assert "robot1.loc_front.model.checkpoint" in names, sorted(names)
        assert statuses == {"robot1/loc_front: localization"}, statuses  # two instances differ
        assert "[robot1.loc_front.model.checkpoint]: loaded checkpoint " in log
        assert "[relformer_localizer" not in log

        quiet = [*NODE_COMMAND, *args, "--log-level", "robot1.loc_front:=warn"]
        log = _log_until_active(quiet, ros_env, tmp_path / "b.log", listener)
        assert "INFO" not in log, log
        listener.destroy_node()
    finally:
        rclpy.shutdown()


def _log_until_active(command, env, log_path, listener, then=lambda: True, timeout=90.0):
    """The log of ``command`` run until ``/robot1/add_anchor`` is on the graph (the node is
    active) and ``then()`` holds (spun for up to 5 s more), then stopped by SIGINT."""
    with log_path.open("w") as out:
        proc = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + timeout
            while not any(
                n == "/robot1/add_anchor" for n, _ in listener.get_service_names_and_types()
            ):
                assert proc.poll() is None, log_path.read_text()
                assert time.monotonic() < deadline, log_path.read_text()
                rclpy.spin_once(listener, timeout_sec=0.2)
            deadline = time.monotonic() + 5.0
            while not then() and time.monotonic() < deadline:
                rclpy.spin_once(listener, timeout_sec=0.1)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
    return log_path.read_text()


def test_log_levels_change_while_the_node_runs(ros_env, tmp_path):
    """Before: the node offered no ``~/set_logger_levels`` (rclpy's ``enable_logger_service``
    was off), so a level could only be set at start with ``--log-level``; and the package's
    records kept the level of the start (a debug one never showed)."""
    params = {"threads": 1, "buffer.capacity": 1}
    args = ros_args(params, {"__node": "loc_front", "__ns": "/robot1"})
    command = [*NODE_COMMAND, *args, "--log-level", "robot1.loc_front:=warn"]
    rclpy.init()
    try:
        client = rclpy.create_node("level_setter")
        get_levels = client.create_client(GetLoggerLevels, "/robot1/loc_front/get_logger_levels")
        set_levels = client.create_client(SetLoggerLevels, "/robot1/loc_front/set_logger_levels")
        clear = client.create_client(Trigger, "/robot1/clear_anchors")
        add = client.create_client(AddAnchor, "/robot1/add_anchor")

        def call(service, request):
            assert service.wait_for_service(timeout_sec=30.0), service.srv_name
            future = service.call_async(request)
            rclpy.spin_until_future_complete(client, future, timeout_sec=30.0)
            assert future.done(), service.srv_name
            return future.result()

        def add_anchor(x: float):
            pose = np.eye(4)
            pose[0, 3] = x
            rgb = np.random.default_rng(int(x)).integers(0, 256, (120, 160, 3), dtype=np.uint8)
            stamp = time.time_ns()
            return call(
                add,
                AddAnchor.Request(
                    image=conversions.rgb_to_image(rgb, stamp, "cam"),
                    pose=conversions.matrix_to_pose_stamped(pose, "map", stamp),
                ),
            )

        answers = []

        def quiet_then_loud() -> bool:
            call(clear, Trigger.Request())  # logs "removed 0 anchors" at INFO: not shown
            names = GetLoggerLevels.Request(names=["robot1.loc_front"])
            answers.append(call(get_levels, names).levels[0].level)
            level = LoggerLevel(name="robot1.loc_front", level=LoggingSeverity.DEBUG)
            answers.append(call(set_levels, SetLoggerLevels.Request(levels=[level])))
            call(clear, Trigger.Request())  # now shown
            answers.extend([add_anchor(0.0), add_anchor(1.0)])  # the second evicts the first
            return True

        log = _log_until_active(command, ros_env, tmp_path / "c.log", client, quiet_then_loud)
        assert answers[0] == LoggingSeverity.WARN, answers
        assert answers[1].results[0].successful, answers[1]
        assert answers[2].success and answers[3].success, answers[2:]
        assert log.count("removed 0 anchors") == 1, log
        # the package's own debug record (its Python logger), through the node's logger
        assert "[robot1.loc_front.localizer.anchors]: anchor 2 added, [1] removed" in log, log
        client.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_node_whose_camera_never_sends_reports_lost(ros_env, tmp_path):
    """Before: without any frame the status stayed "no image received yet" (WARN) for ever,
    however long: the time without a fix counted only from the first processed frame."""
    args = ros_args({"threads": 1, "lost_timeout_s": 1.0, "lost_error_s": 5.0})
    rclpy.init()
    try:
        listener = rclpy.create_node("lost_listener")
        statuses: list[tuple[bytes, str]] = []
        listener.create_subscription(
            DiagnosticArray,
            "/diagnostics",
            lambda m: statuses.extend((s.level, s.message) for s in m.status),
            10,
        )
        proc = subprocess.Popen(
            [*NODE_COMMAND, *args], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
        )
        try:
            deadline = time.monotonic() + 90.0
            while not any(level == DiagnosticStatus.ERROR for level, _ in statuses):
                assert proc.poll() is None and time.monotonic() < deadline, statuses
                rclpy.spin_once(listener, timeout_sec=0.2)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
        listener.destroy_node()
    finally:
        rclpy.shutdown()
    message = next(m for level, m in statuses if level == DiagnosticStatus.ERROR)
    assert message.startswith("lost: no fix for "), message
    assert message.endswith("(lost_error_s 5); no image received yet on /image"), message
    warned = [m for level, m in statuses if level == DiagnosticStatus.WARN]  # 1 Hz: a few
    assert any(m.startswith("no image received yet on /image; no fix for") for m in warned)
