"""Test side of the relformer_localizer tests: start the node as a process, talk to it over ROS.

``NodeProcess`` is the demo's ``LocalizerProcess`` (``python -m relformer_ros.tools.localizer_node
--ros-args -p ...``, the way users run it, with its log in a file) plus waits for the tests;
``Client`` is an rclpy node of this process on its own context, spun on a background thread,
with the node's topics and services.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import random
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from relformer_interfaces.msg import LocalizationInfo
from relformer_interfaces.srv import AddAnchor, LoadAnchors, Localize, RemoveAnchor, SaveAnchors
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.data.synthetic.scene import SceneConfig
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.executor import QueueAwareExecutor
from relformer_ros.ros.localizer_process import ROS_GRAPH_KEYS, LocalizerProcess, private_ros_env
from relformer_ros.ros.markers import ARROW_NS, arrow_to_world_from_cam

SERVICES = {
    "add_anchor": AddAnchor,
    "remove_anchor": RemoveAnchor,
    "clear_anchors": Trigger,
    "save_anchors": SaveAnchors,
    "load_anchors": LoadAnchors,
    "localize": Localize,
}


def render_room(
    out: pathlib.Path, frames: int
) -> tuple[list[np.ndarray], list[np.ndarray], Intrinsics]:
    """(images, map_from_cam poses, intrinsics) of one hand-held 160x120 sequence of ``frames``
    at 10 Hz in the rendered room of seed 2101 (never seen in training)."""
    cfg = RenderConfig(
        width=160,
        height=120,
        num_sequences=1,
        frames_per_sequence=frames,
        test_sequences=0,
        write_depth=False,
        scene=SceneConfig(texture_size=128),
        trajectory=TrajectoryConfig(fps=10.0),
    )
    read = read_seven_scenes(render_scene(cfg, out / "synth", seed=2101), "all")
    return (
        [read_rgb(f.image_path) for f in read],
        [f.world_from_cam for f in read],
        read[0].intrinsics,
    )


@contextlib.contextmanager
def module_ros_env(log_dir: pathlib.Path) -> Iterator[dict[str, str]]:
    """Like the ``ros_env`` fixture (private domain, localhost discovery), for a whole module."""
    # the domain of the ros_env fixture (seeded by the pid), so both can serve one test process
    env = private_ros_env(random.Random(os.getpid()).randint(1, 100), log_dir)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    with pytest.MonkeyPatch.context() as mp:
        for key in ROS_GRAPH_KEYS:
            mp.setenv(key, env[key])
        yield env


class NodeProcess(LocalizerProcess):
    """``LocalizerProcess`` with the waits the tests need; no remappings unless given."""

    def __init__(
        self,
        params: dict[str, Any],
        env: dict[str, str],
        log_path: pathlib.Path,
        remaps: dict[str, str] | None = None,
        params_file: pathlib.Path | None = None,
        managed: bool = False,
    ):
        super().__init__(params, remaps or {}, env, log_path, params_file, managed)

    def wait_for_log(self, text: str, timeout: float = 5.0, start: int = 0) -> str:
        """The log from ``start`` once ``text`` appears in it (AssertionError on timeout)."""
        deadline = time.monotonic() + timeout
        while True:
            log = self.log()[start:]
            if text in log:
                return log
            assert time.monotonic() < deadline, f"{text!r} never logged; log:\n{log}"
            time.sleep(0.05)

    def wait(self, timeout: float = 30.0) -> int:
        """Wait for the process to exit by itself; its exit code. One still running after
        ``timeout`` is killed (the test fails; no node is left behind on the machine)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        finally:
            self._log.close()


class Client:
    """A test node on a private context: publishers, subscribers and clients of the node."""

    def __init__(self, name: str = "localizer_test_client") -> None:
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        n = self.node
        self.image_pub = n.create_publisher(Image, "image", qos.SENSOR_QOS)
        self.compressed_pub = n.create_publisher(CompressedImage, "image/compressed", 1)
        self.info_pub = n.create_publisher(CameraInfo, "camera_info", qos.SENSOR_QOS)
        self.anchor_pose_pub = n.create_publisher(PoseStamped, "anchor_pose", qos.POSE_QOS)
        self._lock = threading.Lock()
        self.poses: list[tuple[float, PoseStamped]] = []
        self.poses_cov: list[PoseWithCovarianceStamped] = []
        self.markers: MarkerArray | None = None
        self.diagnostics: dict[str, str] = {}
        self.diagnostics_at = -1.0  # monotonic time the latest diagnostics arrived
        self.diagnostic_message = ""
        self.diagnostics_log: list[tuple[float, dict[str, str]]] = []  # (arrival, values), all
        self.infos: dict[int, LocalizationInfo] = {}  # image stamp -> the node's report
        self.status_log: list[tuple[float, str]] = []  # (arrival, status message), all
        n.create_subscription(PoseStamped, "pose", self._on_pose, qos.POSE_QOS)
        n.create_subscription(
            PoseWithCovarianceStamped, "pose_with_covariance", self.poses_cov.append, qos.POSE_QOS
        )
        n.create_subscription(MarkerArray, "anchors", self._on_markers, qos.LATCHED_QOS)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        n.create_subscription(LocalizationInfo, "localization_info", self._on_info, qos.POSE_QOS)
        self.clients = {name: n.create_client(t, name) for name, t in SERVICES.items()}
        # the node's executor: rclpy's loops while a callback waits for a pool thread, taking
        # the CPU the node under test needs
        self._executor = QueueAwareExecutor(2, context=self.context)
        self._executor.add_node(n)
        self._spinner = threading.Thread(target=self._executor.spin, daemon=True)
        self._spinner.start()
        self._closed = False

    def _on_pose(self, msg: PoseStamped) -> None:
        with self._lock:
            self.poses.append((time.monotonic(), msg))

    def _on_info(self, msg: LocalizationInfo) -> None:
        with self._lock:
            self.infos[conversions.time_to_ns(msg.header.stamp)] = msg

    def _on_markers(self, msg: MarkerArray) -> None:
        with self._lock:
            self.markers = msg

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if "relformer_localizer" in status.name:
                with self._lock:
                    self.diagnostics = {kv.key: kv.value for kv in status.values}
                    self.diagnostics_at = time.monotonic()
                    self.diagnostics_log.append((self.diagnostics_at, self.diagnostics))
                    self.diagnostic_message = status.message
                    self.status_log.append((self.diagnostics_at, status.message))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._spinner.join(timeout=2.0)

    # -- services ----------------------------------------------------------------------------
    def wait_for_services(self, node: NodeProcess, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        for name, client in self.clients.items():
            while not client.wait_for_service(timeout_sec=0.2):
                assert node.alive(), f"the node exited:\n{node.log()}"
                assert time.monotonic() < deadline, f"service {name} never appeared:\n{node.log()}"

    def call(self, name: str, request: Any, timeout: float = 15.0) -> tuple[Any, float]:
        """(response, round-trip seconds) of one service call."""
        done = threading.Event()
        start = time.perf_counter()
        future = self.clients[name].call_async(request)
        future.add_done_callback(lambda _: done.set())
        assert done.wait(timeout), f"{name} did not answer within {timeout} s"
        return future.result(), time.perf_counter() - start

    def ping(self) -> int:
        """The node's anchor count, from a call that changes nothing (remove of id 0)."""
        res, _ = self.call("remove_anchor", RemoveAnchor.Request(anchor_id=0))
        assert not res.success and "no anchor with id 0" in res.message, res.message
        return res.num_anchors

    def add_anchor(
        self, rgb: np.ndarray | None, pose: np.ndarray | None, frame_id: str, stamp_ns: int = 0
    ) -> Any:
        req = AddAnchor.Request()
        if rgb is not None:
            req.image = conversions.rgb_to_image(rgb, stamp_ns, "camera_optical_frame")
        if pose is not None:
            req.pose = conversions.matrix_to_pose_stamped(pose, frame_id, stamp_ns)
        return self.call("add_anchor", req)[0]

    # -- topics ------------------------------------------------------------------------------
    def publish_frame(self, rgb: np.ndarray, stamp_ns: int, intrinsics: Intrinsics) -> None:
        frame = "camera_optical_frame"
        self.info_pub.publish(conversions.intrinsics_to_camera_info(intrinsics, stamp_ns, frame))
        self.image_pub.publish(conversions.rgb_to_image(rgb, stamp_ns, frame))

    def wait_until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.01)

    def pose_stamps(self) -> list[int]:
        with self._lock:
            return [conversions.time_to_ns(m.header.stamp) for _, m in self.poses]

    def anchor_poses(self) -> dict[int, np.ndarray]:
        """Anchor id -> world_from_cam as shown by the latest ``anchors`` MarkerArray."""
        with self._lock:
            markers = self.markers
        if markers is None:
            return {}
        return {m.id: arrow_to_world_from_cam(m) for m in markers.markers if m.ns == ARROW_NS}

    def wait_for_markers(
        self, count: int, timeout: float = 5.0, including: Iterable[int] = ()
    ) -> dict[int, np.ndarray]:
        """The latched anchor markers once there are ``count`` of them, ``including`` these ids
        (a count alone can match an older set: the markers are republished at most every
        0.5 s, so a set from before an add and a remove has the same size)."""
        want = set(including)

        def ready() -> bool:
            shown = self.anchor_poses()
            return len(shown) == count and want <= shown.keys()

        self.wait_until(ready, timeout, f"{count} markers including {sorted(want)}")
        return self.anchor_poses()

    def wait_for_diagnostics(
        self,
        check: Callable[[dict[str, str]], bool],
        timeout: float = 15.0,
        newer_than: float = -1.0,
    ) -> dict[str, str]:
        """The latest diagnostics, once received after ``newer_than`` and passing ``check``."""

        def ok() -> bool:
            with self._lock:
                fresh = self.diagnostics_at > newer_than
                return fresh and bool(self.diagnostics) and check(self.diagnostics)

        self.wait_until(ok, timeout, "diagnostics")
        with self._lock:
            return dict(self.diagnostics)

    def diagnostics_between(self, start: float, end: float) -> list[dict[str, str]]:
        """Every diagnostics message that arrived within [start, end] (monotonic seconds)."""
        with self._lock:
            return [dict(d) for t, d in self.diagnostics_log if start <= t <= end]
