"""relformer_localizer with ``use_sim_time``: before the first /clock no ``map -> odom``; when
the clock jumps back the TF buffer forgets the old pass's odometry (as tf2 does), so
``map -> odom`` follows the new pass's fixes.

A rendered room (160x120, anchors at the even frames, queries at the odd ones), odometry on
/tf as odom -> the camera 50 ms before and after each image (never at its stamp, so the
node's lookups interpolate), the ROS clock on /clock. Pass 1: 7.2 s from 1000 s, odom = map.
Pass 2: 4.8 s from 1000.025 s (the clock jumps back about 7 s, less than the buffer's 10 s
window), odom shifted 1 m in x. Had the buffer kept pass 1, pass 2's lookups would
interpolate between the two passes' samples.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env, render_room
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage

from relformer_ros.ros import conversions, qos

CAMERA = "camera_optical_frame"
MS = 1_000_000


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return render_room(tmp_path_factory.mktemp("sim_time"), 24)


class _SimTime:
    """The client's /clock and /tf publishers and the node's map -> odom as it arrives."""

    def __init__(self, client: Client) -> None:
        n = client.node
        self.client = client
        self.clock = n.create_publisher(Clock, "/clock", 10)
        self.tf = n.create_publisher(TFMessage, "/tf", qos.TF_QOS)
        self.map_from_odom: list[tuple[float, np.ndarray]] = []  # (arrival, correction)
        self.stamps_ns: list[int] = []  # of each map -> odom broadcast
        self._lock = threading.Lock()
        n.create_subscription(TFMessage, "/tf", self._on_tf, qos.TF_QOS)

    def _on_tf(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            if t.header.frame_id == "map" and t.child_frame_id == "odom":
                with self._lock:
                    arrival = time.monotonic()
                    self.map_from_odom.append((arrival, conversions.transform_to_matrix(t)))
                    self.stamps_ns.append(conversions.time_to_ns(t.header.stamp))

    def publish_odometry(self, odom_from_cam: np.ndarray, stamp: int) -> None:
        """odom -> the camera 50 ms before and after ``stamp`` (never at it: lookups
        interpolate)."""
        transforms = [
            conversions.matrix_to_transform_stamped(odom_from_cam, "odom", CAMERA, s)
            for s in (stamp - 50 * MS, stamp + 50 * MS)
        ]
        self.tf.publish(TFMessage(transforms=transforms))

    def run_pass(self, room, start_s: float, odom_shift_m: float, rounds: int) -> np.ndarray:
        """Play ``rounds`` rounds of the queries from ``start_s``; the x of the corrections the node
        broadcast from its second second on (the first fixes of a pass may be the last's)."""
        images, poses, intr = room
        odom_from_map = np.eye(4)
        odom_from_map[0, 3] = odom_shift_m
        for rep in range(rounds):
            for k in range(1, len(images), 2):
                stamp = round((start_s + 0.1 * (k + len(images) * rep)) * 1e9)
                self.clock.publish(Clock(clock=conversions.ns_to_time(stamp)))
                self.publish_odometry(odom_from_map @ poses[k], stamp)
                self.client.publish_frame(images[k], stamp, intr)
                time.sleep(0.1)
                self.clock.publish(Clock(clock=conversions.ns_to_time(stamp + 60 * MS)))
                if rep == 0 and k == 1:
                    settled = time.monotonic() + 1.0
        time.sleep(1.0)
        with self._lock:
            return np.array([m[0, 3] for at, m in self.map_from_odom if at > settled])


@contextlib.contextmanager
def _mapped_node(room, tmp_path):
    """(node, client, _SimTime) of a node on sim time whose anchors are the even frames."""
    images, poses, _ = room
    with module_ros_env(tmp_path) as env:
        node = NodeProcess({"threads": 1, "use_sim_time": True}, env, tmp_path / "node.log")
        client = Client("sim_time_client")
        try:
            sim = _SimTime(client)
            client.wait_for_services(node)
            for k in range(0, len(images), 2):
                assert client.add_anchor(images[k], poses[k], "map").success
            yield node, client, sim
        finally:
            client.close()
            node.stop()


def test_map_to_odom_follows_the_new_pass_after_the_clock_jumps_back(room, tmp_path):
    with _mapped_node(room, tmp_path) as (node, client, sim):
        first = sim.run_pass(room, 1000.0, odom_shift_m=0.0, rounds=3)
        second = sim.run_pass(room, 1000.025, odom_shift_m=1.0, rounds=2)
        tf_state = client.wait_for_diagnostics(lambda d: True)["tf"]
    assert len(first) > 10 and len(second) > 10
    assert abs(np.median(first)) < 0.1, first
    # map_from_odom = map_from_cam @ inv(odom_from_cam) = inv(odom_from_map): x = -1 m
    assert np.median(second) == pytest.approx(-1.0, abs=0.1), (second, tf_state)
    assert "the clock jumped back: the TF buffer's odometry was cleared" in node.log()


def test_no_map_to_odom_before_the_first_clock_then_stamped_on_it(room, tmp_path):
    """With use_sim_time and no /clock yet (a bag player not started), frames are localized but
    map -> odom is not broadcast: it would be stamped 0 + transform_tolerance_s, which TF
    listeners take for no time at all; /diagnostics says why. The first /clock starts it,
    stamped from that clock."""
    images, poses, intr = room
    with _mapped_node(room, tmp_path) as (_, client, sim):
        stamps = []
        for k in range(1, len(images), 2):
            stamp = round((1000.0 + 0.1 * k) * 1e9)
            sim.publish_odometry(poses[k], stamp)
            client.publish_frame(images[k], stamp, intr)
            stamps.append(stamp)
            time.sleep(0.1)
        client.wait_until(lambda: len(set(client.pose_stamps()) & set(stamps)) >= 6, 5.0, "poses")
        time.sleep(0.5)  # five broadcast periods
        with sim._lock:
            before_clock = list(sim.stamps_ns)
        # and /diagnostics says so (it said "map -> odom from the fix ...", level OK)
        no_clock = "map -> odom not published: no /clock yet (use_sim_time)"
        health = client.wait_for_diagnostics(
            lambda d: d["localized"] == "true", newer_than=time.monotonic()
        )
        with client._lock:
            message = client.diagnostic_message
        assert health["tf"].startswith(no_clock) and no_clock in message, (health, message)
        clock_ns = stamps[-1] + 100 * MS
        deadline = time.monotonic() + 5.0
        while not sim.stamps_ns and time.monotonic() < deadline:
            sim.clock.publish(Clock(clock=conversions.ns_to_time(clock_ns)))
            time.sleep(0.1)
        with sim._lock:
            after_clock = list(sim.stamps_ns)
        health = client.wait_for_diagnostics(lambda d: d["tf"].startswith("map -> odom from"))
    assert before_clock == []
    assert after_clock, "no map -> odom after the first /clock"
    assert all(s >= clock_ns for s in after_clock), (after_clock, clock_ns)


def test_diagnostics_and_markers_go_on_without_a_clock(room, tmp_path):
    """With use_sim_time and no /clock (a bag or simulator paused or not started), the health
    report and the anchor markers run on wall time: their timers ran on the ROS clock, so no
    /diagnostics came at all and the markers of added anchors never appeared."""
    with _mapped_node(room, tmp_path) as (_, client, _sim):
        # no camera_info yet either: the anchor's assumed camera is said, not silent
        res = client.add_anchor(room[0][1], room[1][1], "map")
        assert res.success and "WARNING: no camera_info received yet on /camera_info" in res.message
        start = time.monotonic()
        client.wait_for_markers(len(room[0][::2]) + 1, timeout=5.0)
        client.wait_until(
            lambda: len(client.diagnostics_between(start, time.monotonic())) >= 2,
            10.0,
            "/diagnostics without /clock",
        )
        reports = client.diagnostics_between(start, time.monotonic())
    assert "seconds_since_fix" in reports[-1]
