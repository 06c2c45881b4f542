"""map -> odom as a navigation stack takes it: seeded by an initialpose of the robot base (as
AMCL's), moved only by fixes whose stated σ is at most ``tf_max_sigma_m`` (a run-time setting),
and planar with ``tf_two_d``. The node runs as a process on a small rendered scene; the test
plays the robot: its odometry on /tf (the truth seen through a fixed ``map -> odom``), its
camera mount on /tf_static. One node serves the module and its tests are one story, run in
order: the initialpose seeds map -> odom, a gated fix leaves it, then the gate is opened.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from localizer_harness import Client, NodeProcess, module_ros_env, render_room
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from tf2_msgs.msg import TFMessage

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.map_odom import planar

FRAMES = 32
CAMERA = "camera_optical_frame"
BASE_FROM_CAM = np.array(  # optical z along the base's x, 0.2 m ahead and 0.5 m up
    [[0.0, 0.0, 1.0, 0.2], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]]
)


def _yaw_shift(yaw_deg: float, x: float, y: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:2, 3] = x, y
    return out


MAP_FROM_ODOM = _yaw_shift(20.0, 1.0, -2.0)
"""The truth the node should find: odometry that is off by a yaw and a shift."""


def test_planar_keeps_x_y_and_the_yaw_of_the_x_axis():
    tilted = MAP_FROM_ODOM.copy()
    roll = np.radians(3.0)
    tilted[:3, :3] = tilted[:3, :3] @ np.array(
        [[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]]
    )
    tilted[2, 3] = 0.4
    assert np.allclose(planar(tilted), MAP_FROM_ODOM, atol=1e-12)
    assert np.allclose(planar(MAP_FROM_ODOM), MAP_FROM_ODOM, atol=1e-15)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(images, map_from_cam poses, intrinsics) of one 160x120 sequence at 10 Hz."""
    return render_room(tmp_path_factory.mktemp("scene"), FRAMES)


class Robot:
    """The test's side of the graph: odometry and the mount on TF, what comes back on /tf."""

    def __init__(self, client: Client) -> None:
        n = client.node
        self.tf_pub = n.create_publisher(TFMessage, "/tf", qos.TF_QOS)
        self.static_pub = n.create_publisher(TFMessage, "/tf_static", qos.TF_STATIC_QOS)
        self.initial_pub = n.create_publisher(
            PoseWithCovarianceStamped, "initialpose", qos.POSE_QOS
        )
        self._lock = threading.Lock()
        self.map_odom: list[np.ndarray] = []
        n.create_subscription(TFMessage, "/tf", self._on_tf, qos.TF_QOS)
        mount = conversions.matrix_to_transform_stamped(BASE_FROM_CAM, "base_link", CAMERA, 0)
        self.static_pub.publish(TFMessage(transforms=[mount]))

    def _on_tf(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            if (t.header.frame_id, t.child_frame_id) == ("map", "odom"):
                with self._lock:
                    self.map_odom.append(conversions.transform_to_matrix(t))

    def latest(self) -> np.ndarray | None:
        with self._lock:
            return self.map_odom[-1] if self.map_odom else None

    def odometry(self, map_from_cam: np.ndarray, stamp_ns: int) -> None:
        """odom -> base_link of the robot whose camera is at ``map_from_cam``."""
        odom_from_base = np.linalg.inv(MAP_FROM_ODOM) @ map_from_cam @ np.linalg.inv(BASE_FROM_CAM)
        edge = conversions.matrix_to_transform_stamped(
            odom_from_base, "odom", "base_link", stamp_ns
        )
        self.tf_pub.publish(TFMessage(transforms=[edge]))


@pytest.fixture(scope="module")
def running(tmp_path_factory, scene):
    """(node, client, robot) with the even frames as anchors; tf_max_sigma_m 1e-6 at start."""
    tmp = tmp_path_factory.mktemp("map_odom")
    params = {
        "threads": 1,
        "anchor_directory": str(tmp),
        "tf_two_d": True,
        "tf_max_sigma_m": 1e-6,
    }
    images, poses, intr = scene
    with module_ros_env(tmp) as env:
        node = NodeProcess(params, env, tmp / "node.log")
        client = Client("map_odom_client")
        setter = client.node.create_client(SetParameters, "/relformer_localizer/set_parameters")
        client.clients["set_parameters"] = setter
        try:
            client.wait_for_services(node)
            robot = Robot(client)
            for _ in range(50):  # camera_info first: the anchors share the frames' camera
                client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, 1, CAMERA))
                if client.diagnostics.get("intrinsics", "").startswith("160x120"):
                    break
                time.sleep(0.1)
            for i in range(0, FRAMES, 2):
                assert client.add_anchor(images[i], poses[i], "map", stamp_ns=1000 + i).success
            yield node, client, robot
        finally:
            client.close()
            node.stop()


def _play(client: Client, robot: Robot, scene, ks) -> list[int]:
    """Odometry then each frame ``k``, stamped now; the stamps that came back as poses."""
    images, poses, intr = scene
    stamps = []
    for k in ks:
        stamp = time.time_ns()
        robot.odometry(poses[k], stamp)
        client.publish_frame(images[k], stamp, intr)
        stamps.append(stamp)
        time.sleep(0.3)  # one frame at a time: each is processed
    time.sleep(0.5)
    return [s for s in stamps if s in client.pose_stamps()]


def test_an_initialpose_of_the_base_sets_map_to_odom_before_any_fix(running, scene):
    _, client, robot = running
    _, poses, _ = scene
    stamp = time.time_ns()
    robot.odometry(poses[1], stamp)
    time.sleep(0.5)  # odometry before the pose: /tf and initialpose are separate topics
    map_from_base = poses[1] @ np.linalg.inv(BASE_FROM_CAM)
    cov = np.diag([0.25, 0.25, 0.0, 0.0, 0.0, 0.07])
    msg = conversions.matrix_to_pose_with_covariance(map_from_base, cov, "map", stamp)
    client.wait_until(lambda: robot.initial_pub.get_subscription_count() > 0, 5.0, "the sub")
    robot.initial_pub.publish(msg)
    diag = client.wait_for_diagnostics(lambda d: f"from the initialpose at {stamp}" in d["tf"])
    assert diag["tf"].startswith(f"map -> odom from the initialpose at {stamp}"), diag["tf"]
    client.wait_until(lambda: robot.latest() is not None, 5.0, "map -> odom on /tf")
    assert np.allclose(robot.latest(), MAP_FROM_ODOM, atol=1e-6), robot.latest()


def test_a_fix_above_tf_max_sigma_m_leaves_map_to_odom_as_it_was(running, scene):
    node, client, robot = running
    before = robot.latest()
    assert before is not None
    start = len(node.log())
    published = _play(client, robot, scene, range(3, 12, 2))
    assert published, "no pose published"
    diag = client.wait_for_diagnostics(lambda d: "last fix not used" in d["tf"])
    assert "position σ is above tf_max_sigma_m" in diag["tf"], diag["tf"]
    assert "from the initialpose" in diag["tf"]
    assert np.array_equal(robot.latest(), before)
    node.wait_for_log("not updated: the fix's position σ is above tf_max_sigma_m", start=start)


def _open_the_gate(client: Client) -> None:
    req = SetParameters.Request(
        parameters=[Parameter("tf_max_sigma_m", value=0.0).to_parameter_msg()]
    )
    res, _ = client.call("set_parameters", req)
    assert res.results[0].successful, res.results[0].reason


def test_with_the_gate_off_fixes_move_map_to_odom_and_tf_two_d_keeps_it_planar(running, scene):
    _, client, robot = running
    _open_the_gate(client)
    published = _play(client, robot, scene, range(13, FRAMES, 2))
    assert published, "no pose published"
    last = published[-1]
    diag = client.wait_for_diagnostics(lambda d: f"from the fix at {last}" in d["tf"])
    assert "last fix not used" not in diag["tf"], diag["tf"]
    time.sleep(0.2)  # a republish after the fix
    got = robot.latest()
    assert np.allclose(got[2], [0.0, 0.0, 1.0, 0.0], atol=1e-12), got  # no z, roll or pitch
    assert np.allclose(got[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    assert np.linalg.norm(got[:2, 3] - MAP_FROM_ODOM[:2, 3]) < 0.3
    assert rotation_error_deg(got[:3, :3], MAP_FROM_ODOM[:3, :3]) < 5.0
    # tf_two_d applies to the correction in force at once, both ways, with no new fix (it was
    # applied once per fix: a 3-D correction stayed on TF while lost, until the next fix)
    for two_d in (False, True):
        req = SetParameters.Request(
            parameters=[Parameter("tf_two_d", value=two_d).to_parameter_msg()]
        )
        res, _ = client.call("set_parameters", req)
        assert res.results[0].successful, res.results[0].reason

        def applied(two_d=two_d) -> bool:
            m = robot.latest()
            return np.allclose(m[2], [0.0, 0.0, 1.0, 0.0], atol=1e-12) == two_d

        client.wait_until(applied, 5.0, f"tf_two_d {two_d} on /tf")
    assert np.allclose(planar(robot.latest()), got, atol=1e-9)


def test_a_fix_whose_odometry_comes_after_the_wait_still_moves_map_to_odom(running, scene):
    """A 10 Hz odometry is up to 100 ms behind the image, past the 50 ms a fix waits: the fix is
    tried again at the next broadcasts (``RETRY_S``)."""
    _, client, robot = running
    images, poses, intr = scene
    _open_the_gate(client)
    published = []
    for k in (15, 21, 27, 17, 23):
        stamp = time.time_ns()
        client.publish_frame(images[k], stamp, intr)
        deadline = time.monotonic() + 3.0
        while stamp not in client.pose_stamps() and time.monotonic() < deadline:
            time.sleep(0.005)
        if stamp not in client.pose_stamps():
            continue  # not localized: no fix to follow
        # the pose is published before its TF update waits 50 ms for the odometry: this one
        # comes later, within the RETRY_S the fix is tried again for
        time.sleep(0.15)
        robot.odometry(poses[k], stamp)
        published.append(stamp)
        time.sleep(0.3)
    assert published, "no pose published"
    last = published[-1]
    diag = client.wait_for_diagnostics(lambda d: f"from the fix at {last}" in d["tf"])
    assert "last fix not used" not in diag["tf"], diag["tf"]
    got = robot.latest()
    assert np.linalg.norm(got[:2, 3] - MAP_FROM_ODOM[:2, 3]) < 0.3
    assert rotation_error_deg(got[:3, :3], MAP_FROM_ODOM[:3, :3]) < 5.0


@pytest.mark.parametrize(
    ("where", "value", "problem"),
    [
        ((5, 5), float("nan"), "the covariance is not finite"),  # the yaw variance only
        ((0, 1), 0.1, "the covariance is not symmetric"),
        # a negative yaw variance: the position block is fine (only it was checked)
        ((5, 5), -1.0, "the covariance is not positive semi-definite (eigenvalue -1)"),
    ],
)
def test_an_initialpose_with_a_bad_covariance_is_refused_whole(
    running, scene, where, value, problem
):
    _, client, robot = running
    _, poses, _ = scene
    cov = np.diag([0.25, 0.25, 0.0, 0.0, 0.0, 0.07])
    before = client.wait_for_diagnostics(lambda d: True)["tf"]
    msg = conversions.matrix_to_pose_with_covariance(poses[1], cov, "map", time.time_ns())
    cov[where] = value  # past the conversion's own checks, as another node may send it
    msg.pose.covariance = cov.ravel().tolist()
    robot.initial_pub.publish(msg)
    diag = client.wait_for_diagnostics(lambda d: problem in d["last_input_error"])
    assert diag["last_input_error"] == f"initialpose: {problem}"
    assert diag["tf"].split(",")[0] == before.split(",")[0]  # the correction is the same


def test_an_initialpose_in_another_frame_is_refused_by_its_own_type(running, scene):
    """As AMCL: only map_frame's. The refusal names the message's type (it said PoseStamped)."""
    _, client, robot = running
    _, poses, _ = scene
    before = client.wait_for_diagnostics(lambda d: True)["tf"]
    cov = np.diag([0.25, 0.25, 0.0, 0.0, 0.0, 0.07])
    msg = conversions.matrix_to_pose_with_covariance(poses[1], cov, "odom", time.time_ns())
    robot.initial_pub.publish(msg)
    said = "PoseWithCovarianceStamped is in frame 'odom', expected 'map'"
    diag = client.wait_for_diagnostics(lambda d: said in d["last_input_error"])
    assert diag["last_input_error"] == f"initialpose: {said}"
    assert diag["tf"].split(",")[0] == before.split(",")[0]


@pytest.mark.parametrize(
    "ahead_s", [-60.0, 2.0], ids=["older than the odometry kept", "from a clock 2 s ahead"]
)
def test_an_initialpose_the_odometry_does_not_cover_is_set_with_the_latest_odometry(
    running, scene, ahead_s
):
    """As AMCL's: the robot taken not to have moved since the latest odometry (the node kept
    the initialpose as retrieval's prior but left map -> odom where it was)."""
    _, client, robot = running
    _, poses, _ = scene
    robot.odometry(poses[5], time.time_ns())
    time.sleep(0.5)
    shift = _yaw_shift(-10.0 if ahead_s < 0 else 15.0, 0.5, 0.3)
    map_from_base = shift @ poses[5] @ np.linalg.inv(BASE_FROM_CAM)
    stamp = time.time_ns() + int(ahead_s * 1e9)
    cov = np.diag([0.25, 0.25, 0.0, 0.0, 0.0, 0.07])
    robot.initial_pub.publish(
        conversions.matrix_to_pose_with_covariance(map_from_base, cov, "map", stamp)
    )
    diag = client.wait_for_diagnostics(lambda d: f"from the initialpose at {stamp}" in d["tf"])
    assert "last fix not used" not in diag["tf"], diag["tf"]
    expected = shift @ MAP_FROM_ODOM
    client.wait_until(
        lambda: np.allclose(robot.latest(), expected, atol=1e-6), 5.0, "the new map -> odom"
    )


def test_another_publisher_of_map_to_odom_is_reported(running):
    """Two localizers (or this one beside AMCL) make TF flip between their corrections; the
    node heard only its own and said nothing. Its own broadcasts never count; another's count
    even stamped exactly as its own (two nodes on one /clock)."""
    node, client, robot = running
    start = len(node.log())
    heard: list = []
    client.node.create_subscription(
        TFMessage,
        "/tf",
        lambda m: heard.extend(t for t in m.transforms if t.child_frame_id == "odom"),
        qos.TF_QOS,
    )
    for _ in range(3):  # three reports of its own broadcasts alone
        at = time.monotonic()
        own = client.wait_for_diagnostics(
            lambda d: "map -> odom from the" in d["tf"], newer_than=at
        )
        assert "another node" not in own["tf"], own["tf"]
    assert "another node publishes" not in node.log()[start:]
    client.wait_until(lambda: heard, 5.0, "the node's own map -> odom")
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        other = heard[-1]  # the node's latest stamp, another correction
        other.transform = conversions.matrix_to_transform_stamped(
            np.eye(4), "map", "odom", 0
        ).transform
        robot.tf_pub.publish(TFMessage(transforms=[other]))
        time.sleep(0.1)
    odd = conversions.matrix_to_transform_stamped(np.eye(4), "map", "odom", 0)
    odd.header.stamp.nanosec = 2_000_000_000  # representable, not a valid time
    robot.tf_pub.publish(TFMessage(transforms=[odd]))
    diag = client.wait_for_diagnostics(lambda d: "another node publishes" in d["tf"])
    assert "another node publishes map -> odom on /tf" in client.diagnostic_message
    assert "messages not this node's" in diag["tf"]
    node.wait_for_log("another node publishes map -> odom on /tf (AMCL", start=start)
    time.sleep(0.5)
    assert "a callback raised" not in node.log()[start:]
