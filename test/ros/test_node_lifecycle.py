"""The node as a managed (lifecycle) process: configure, activate, deactivate, cleanup and
shutdown through its ``change_state`` service, as launch or nav2's lifecycle manager drive it.

A deactivated node publishes nothing and offers no services; a failed configure (an unusable
anchor file) leaves it unconfigured and running, and configuring again works once the file is
fixed; shutdown ends the process with exit code 0.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from localizer_harness import Client, NodeProcess, module_ros_env
from relformer_interfaces.srv import AddAnchor
from tf2_msgs.msg import TFMessage

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.node import NODE_NAME

INTR = Intrinsics(64, 48, 60.0, 60.0, 32.0, 24.0)
QUIET_S = 2.5  # > 2 diagnostics periods


class Lifecycle:
    """Clients of the node's lifecycle services."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.change = client.node.create_client(ChangeState, f"/{NODE_NAME}/change_state")
        self.get = client.node.create_client(GetState, f"/{NODE_NAME}/get_state")
        # both: a request to a service not matched yet is lost, and its future never completes
        assert self.change.wait_for_service(timeout_sec=60.0), "no change_state service"
        assert self.get.wait_for_service(timeout_sec=60.0), "no get_state service"

    def _call(self, cli, req, timeout: float = 60.0, resend_s: float | None = None):
        """The response; ``resend_s``: send an idempotent request again when unanswered that
        long (a response the client's reader was not matched for yet is lost)."""
        deadline = time.monotonic() + timeout
        while True:
            future = cli.call_async(req)
            until = deadline if resend_s is None else min(deadline, time.monotonic() + resend_s)
            while not future.done() and time.monotonic() < until:
                time.sleep(0.02)
            if future.done():
                return future.result()
            assert time.monotonic() < deadline, "the lifecycle service did not answer"

    def state(self) -> str:
        return self._call(self.get, GetState.Request(), resend_s=5.0).current_state.label

    def transition(self, transition_id: int) -> bool:
        req = ChangeState.Request()
        req.transition.id = transition_id
        return self._call(self.change, req).success


@contextlib.contextmanager
def _managed(tmp_path, params, client_name: str = "localizer_test_client"):
    """A managed node process on a private domain and a client with its lifecycle services:
    (node, client, Lifecycle); the node is stopped at the end."""
    with module_ros_env(tmp_path) as env:
        node = NodeProcess(params, env, tmp_path / "node.log", managed=True)
        client = Client(client_name)
        try:
            yield node, client, Lifecycle(client)
        finally:
            client.close()
            node.stop()


def _frames_answered(client: Client, n: int = 5) -> int:
    """Publish ``n`` frames; how many got a localization_info back."""
    rgb = np.random.default_rng(0).integers(0, 256, (INTR.height, INTR.width, 3), np.uint8)
    stamps = []
    for _ in range(n):
        stamps.append(time.time_ns())
        client.publish_frame(rgb, stamps[-1], INTR)
        time.sleep(0.1)
    time.sleep(1.0)
    with client._lock:
        return sum(s in client.infos for s in stamps)


def _wait_for_image_subscription(client: Client) -> None:
    """Until the active node's image and camera_info subscriptions have matched the client's
    publishers: frames published before that are lost on the way (best effort)."""
    client.wait_until(
        lambda: (
            client.image_pub.get_subscription_count() > 0
            and client.info_pub.get_subscription_count() > 0
        ),
        10.0,
        "the node's image subscription",
    )


def _services_up(client: Client) -> bool:
    return client.clients["add_anchor"].wait_for_service(timeout_sec=0.5)


def test_lifecycle_transitions_drive_what_the_node_does(tmp_path):
    bad = tmp_path / "anchors.pt"
    bad.write_bytes(b"not an anchor file")
    params = {
        "threads": 1,
        "anchor_file": str(bad),
        "anchor_directory": str(tmp_path),
        "max_image_age_s": 0.0,
    }
    with _managed(tmp_path, params) as (node, client, life):
        assert life.state() == "unconfigured"
        assert not _services_up(client) and not client.diagnostics

        # an unusable anchor file: configure fails, the node stays up and unconfigured
        assert not life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == "unconfigured" and node.alive()
        assert "anchor_file cannot be loaded" in node.wait_for_log("anchor_file cannot")
        bad.unlink()  # the operator moves it away; configuring again works
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == "inactive"
        time.sleep(QUIET_S)
        assert not _services_up(client) and not client.diagnostics
        assert _frames_answered(client) == 0, "an inactive node processed frames"

        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert life.state() == "active"
        client.wait_for_services(node)
        client.wait_for_diagnostics(lambda d: True, timeout=5.0)
        _wait_for_image_subscription(client)
        assert _frames_answered(client) >= 3  # "not localized: no anchors", each answered

        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.state() == "inactive"
        quiet_from = time.monotonic() + 0.5
        assert _frames_answered(client) == 0, "a deactivated node processed frames"
        time.sleep(QUIET_S)
        assert not client.diagnostics_between(quiet_from, time.monotonic())
        assert not _services_up(client)

        # activate again, then the way down: deactivate, cleanup, configure, shutdown
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        client.wait_for_services(node)
        _wait_for_image_subscription(client)
        assert _frames_answered(client) >= 3
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.transition(Transition.TRANSITION_CLEANUP)
        assert life.state() == "unconfigured"
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert node.wait(timeout=30.0) == 0
    log = node.log()
    assert log.count("] [relformer_localizer]: model ") == 3  # loaded at each configure
    assert "Traceback" not in log


def test_an_invalid_transition_is_refused_and_the_node_goes_on(tmp_path):
    """A transition the state does not have (configure twice, deactivate while inactive: a
    retrying or a second manager) is answered success=False; the node keeps running."""
    with _managed(tmp_path, {"threads": 1}, "lifecycle_invalid_client") as (node, client, life):
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert not life.transition(Transition.TRANSITION_CONFIGURE)
        assert not life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.state() == "inactive" and node.alive()
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        client.wait_for_services(node)
        assert life.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert node.wait(timeout=30.0) == 0
    log = node.log()
    assert log.count("change_state refused: transition 1 ") == 1, log
    assert "is not valid in state inactive" in log
    assert "Traceback" not in log


def test_deactivate_and_cleanup_while_an_add_anchor_runs(tmp_path):
    """The add (kept running 2 s: with depth_topic set it waits depth_wait_s for its depth
    image, which never comes) is answered before the deactivation takes the services away; the
    cleanup after it finds nothing running; the node stays up, unconfigured."""
    rgb = np.random.default_rng(1).integers(0, 256, (INTR.height, INTR.width, 3), np.uint8)
    params = {"threads": 1, "depth_topic": "depth", "depth_wait_s": 2.0}
    with _managed(tmp_path, params, "lifecycle_busy_client") as (node, client, life):
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        client.wait_for_services(node)
        req = AddAnchor.Request(
            image=conversions.rgb_to_image(rgb, 0, "camera_optical_frame"),
            pose=conversions.matrix_to_pose_stamped(np.eye(4), "map", 0),
        )
        future = client.clients["add_anchor"].call_async(req)
        time.sleep(0.5)
        assert not future.done(), "answered before the deactivation: the test proves nothing"
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert future.done(), "deactivated before answering the running add_anchor"
        assert future.result().success, future.result().message
        assert life.transition(Transition.TRANSITION_CLEANUP)
        assert life.state() == "unconfigured" and node.alive()
        time.sleep(0.5)
        assert node.alive()
    assert "Traceback" not in node.log()


def _stream(client: Client, stop: threading.Event, period_s: float = 0.1) -> None:
    """A 10 Hz camera stamping its frames by its own clock, until ``stop``."""
    rgb = np.zeros((INTR.height, INTR.width, 3), np.uint8)
    while not stop.wait(period_s):
        client.publish_frame(rgb, time.time_ns(), INTR)


def test_the_frames_a_deactivated_node_missed_are_not_reported_lost(tmp_path):
    """Deactivated for 3 s while the camera streams on: back active, /diagnostics counts none
    of those 30 frames as missing and does not report the inactive time as time without a fix.
    Before, ~30 frames were "missing (gaps in their stamps)", a warning meant for transport
    losses, and "no fix for" counted the inactive time."""
    # no anchors: no frame localizes, so "no fix" would be due 4 s after the first frame
    params = {"threads": 1, "max_image_age_s": 0.0, "lost_timeout_s": 4.0}
    with _managed(tmp_path, params, "lifecycle_gap_client") as (node, client, life):
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        client.wait_for_services(node)
        _wait_for_image_subscription(client)
        stop = threading.Event()
        camera = threading.Thread(target=_stream, args=(client, stop), daemon=True)
        camera.start()
        try:
            first = client.wait_for_diagnostics(
                lambda d: int(d["frames_received"]) >= 15 and d["frame_period_ms"] != "",
                timeout=20.0,
            )
            assert life.transition(Transition.TRANSITION_DEACTIVATE)
            time.sleep(3.0)
            assert life.transition(Transition.TRANSITION_ACTIVATE)
            back = time.monotonic()
            after = client.wait_for_diagnostics(
                lambda d: int(d["frames_received"]) >= int(first["frames_received"]) + 10,
                timeout=20.0,
                newer_than=back,
            )
            with client._lock:
                messages = [m for t, m in client.status_log if t > back]
        finally:
            stop.set()
            camera.join(timeout=5.0)
    print(f"before {first}\nafter {after}\n{messages}")
    assert first["frames_missing_estimate"] == "0", first
    assert int(after["frames_missing_estimate"]) <= 2, after  # not the ~30 sent while inactive
    assert messages and not [m for m in messages if "missing" in m or "no fix" in m], messages


def test_map_to_odom_is_kept_over_a_deactivation_and_dropped_by_cleanup(tmp_path):
    """A lifecycle manager's pause and resume: the correction an initialpose set is published
    again at activation, before any fix, as AMCL keeps its own; a cleanup forgets it."""
    params = {"threads": 1, "anchor_directory": str(tmp_path)}
    with _managed(tmp_path, params) as (node, client, life):
        n = client.node
        tf_pub = n.create_publisher(TFMessage, "/tf", qos.TF_QOS)
        initial_pub = n.create_publisher(PoseWithCovarianceStamped, "initialpose", qos.POSE_QOS)
        seen: list[tuple[float, np.ndarray]] = []
        lock = threading.Lock()

        def on_tf(msg: TFMessage) -> None:
            for t in msg.transforms:
                if (t.header.frame_id, t.child_frame_id) == ("map", "odom"):
                    with lock:
                        seen.append((time.monotonic(), conversions.transform_to_matrix(t)))

        def map_odom_since(since: float) -> list[np.ndarray]:
            with lock:
                return [m for at, m in seen if at > since]

        n.create_subscription(TFMessage, "/tf", on_tf, qos.TF_QOS)
        odom_from_base = np.eye(4)
        odom_from_base[:3, 3] = 0.4, -0.1, 0.0

        def odometry() -> None:
            edge = conversions.matrix_to_transform_stamped(
                odom_from_base, "odom", "base_link", time.time_ns()
            )
            tf_pub.publish(TFMessage(transforms=[edge]))

        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        client.wait_for_services(node)
        client.wait_until(lambda: initial_pub.get_subscription_count() > 0, 10.0, "initialpose")
        map_from_base = np.eye(4)
        map_from_base[:3, 3] = 2.0, 1.0, 0.0
        msg = conversions.matrix_to_pose_with_covariance(
            map_from_base, np.diag([0.1] * 6), "map", 0
        )
        odometry()
        time.sleep(0.3)
        initial_pub.publish(msg)
        expected = map_from_base @ np.linalg.inv(odom_from_base)
        client.wait_until(
            lambda: any(np.allclose(m, expected) for m in map_odom_since(0.0)), 10.0, "map->odom"
        )

        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        time.sleep(0.5)
        paused = time.monotonic()
        time.sleep(1.0)
        assert not map_odom_since(paused), "a deactivated node published map -> odom"
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        resumed = time.monotonic()
        client.wait_until(lambda: len(map_odom_since(resumed)) >= 3, 10.0, "map -> odom again")
        assert all(np.allclose(m, expected) for m in map_odom_since(resumed))

        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.transition(Transition.TRANSITION_CLEANUP)
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        fresh = time.monotonic()
        client.wait_for_diagnostics(lambda d: "no fix yet" in d["tf"], timeout=10.0)
        odometry()
        time.sleep(1.0)
        assert not map_odom_since(fresh), "map -> odom survived a cleanup"


def test_the_base_pose_publishers_live_from_configure_to_cleanup(tmp_path):
    """``base_pose*`` are transient local as ``amcl_pose``: their writers keep the latest pose
    for a subscriber that joins later, also while the node is inactive. They were made at
    activate and destroyed at deactivate, so every pause lost the latched pose."""
    params = {"threads": 1, "anchor_directory": str(tmp_path)}
    with _managed(tmp_path, params) as (_node, client, life):

        def writers() -> tuple[int, int]:
            count = client.node.count_publishers
            return count("/base_pose"), count("/base_pose_with_covariance")

        def settle(want: tuple[int, int]) -> tuple[int, int]:
            deadline = time.monotonic() + 5.0
            while writers() != want and time.monotonic() < deadline:
                time.sleep(0.05)
            return writers()

        assert settle((0, 0)) == (0, 0)
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert settle((1, 1)) == (1, 1), "no base pose writer while inactive"
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # the graph may take a while to show a removal
            assert writers() == (1, 1), "a deactivation dropped the latched base pose"
            time.sleep(0.1)
        assert life.transition(Transition.TRANSITION_CLEANUP)
        assert settle((0, 0)) == (0, 0)


def test_an_active_node_keeps_a_bond_with_its_lifecycle_manager(tmp_path):
    """nav2's lifecycle manager, after activating a node, waits half its bond_timeout (2 s by
    default) for an active bond/Status of that node's name from another instance on ``bond``
    and takes heartbeats silent for bond_timeout for a crash; the test plays the manager's
    side as bondcpp does (its own instance, active statuses every 0.1 s)."""
    from bond.msg import Status
    from rclpy.qos import QoSProfile

    params = {"threads": 1, "anchor_directory": str(tmp_path)}
    with _managed(tmp_path, params) as (node, client, life):
        n = client.node
        heard: list[tuple[float, Status]] = []
        lock = threading.Lock()

        def on_status(msg: Status) -> None:
            if msg.id == NODE_NAME and msg.instance_id != "the-manager":
                with lock:
                    heard.append((time.monotonic(), msg))

        def since(t: float) -> list[Status]:
            with lock:
                return [m for at, m in heard if at > t]

        n.create_subscription(Status, "/bond", on_status, QoSProfile(depth=100))
        manager = n.create_publisher(Status, "/bond", QoSProfile(depth=5))
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        time.sleep(1.0)
        assert not since(0.0), "an inactive node sent bond heartbeats"
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        activated = time.monotonic()
        client.wait_until(lambda: since(activated), 2.0, "an active bond status within 2 s")
        for _ in range(20):  # the manager's side, for 2 s
            manager.publish(Status(id=NODE_NAME, instance_id="the-manager", active=True))
            time.sleep(0.1)
        beats = since(activated + 1.0)
        assert len(beats) >= 5, f"{len(beats)} heartbeats in a second"  # 0.1 s period
        assert all(m.active and m.heartbeat_period == pytest.approx(0.1) for m in beats)
        assert len({m.instance_id for m in beats}) == 1
        diag = client.wait_for_diagnostics(lambda d: "the-manager" in d.get("bond", ""))
        assert diag["bond"] == "formed on /bond with the-manager"
        assert "bond formed with the-manager" in node.log()

        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        client.wait_until(
            lambda: any(not m.active for m in since(activated)), 2.0, "the bond broken"
        )
        time.sleep(1.0)
        statuses = [m.active for m in since(activated)]
        broken = statuses.index(False)
        assert not any(statuses[broken:]), "an active status after the bond was broken"


def test_the_bond_beats_on_wall_time_under_use_sim_time(tmp_path):
    """With use_sim_time and no /clock yet (a simulator not started, or paused), nav2's manager
    still counts wall seconds: the heartbeats must go on (they ran on the ROS clock: 1 status)."""
    from bond.msg import Status
    from rclpy.qos import QoSProfile

    params = {"threads": 1, "anchor_directory": str(tmp_path), "use_sim_time": True}
    with _managed(tmp_path, params) as (_node, client, life):
        heard: list[float] = []
        client.node.create_subscription(
            Status, "/bond", lambda m: heard.append(time.monotonic()), QoSProfile(depth=100)
        )
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        activated = time.monotonic()
        time.sleep(2.0)
        beats = [t for t in heard if t > activated + 1.0]
        assert len(beats) >= 5, f"{len(beats)} heartbeats in a second without /clock"
