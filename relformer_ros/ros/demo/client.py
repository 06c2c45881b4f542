"""The demo's own ROS side: a private graph and the rclpy client that drives the node."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from relformer_ros.fastdds_profile import PROFILE_VARS
from relformer_ros.ros.demo.config import COVARIANCE_TOPIC, INFO_TOPIC, SERVICE_TIMEOUT_S, DemoError
from relformer_ros.ros.localizer_process import (
    ROS_GRAPH_KEYS,
)


@contextlib.contextmanager
def ros_graph(env: dict[str, str]) -> Iterator[None]:
    """This process joins the same private graph as its children while the block runs (and
    uses the same Fast DDS profile file, when ``env`` names one)."""
    keys = (*ROS_GRAPH_KEYS, "ROS_LOG_DIR", *PROFILE_VARS)
    saved = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: env[k] for k in keys if k in env})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class DemoClient:
    """The demo's rclpy node on a private context: the node's services, camera_info, diagnostics."""

    def __init__(self, camera_info_topic: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.executors import SingleThreadedExecutor
        from relformer_interfaces.msg import LocalizationInfo
        from relformer_interfaces.srv import AddAnchor, SaveAnchors
        from sensor_msgs.msg import CameraInfo
        from std_srvs.srv import Trigger

        from relformer_ros.ros import qos

        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node("relformer_demo", context=self.context)
        self.add_anchor = self.node.create_client(AddAnchor, "add_anchor")
        self.save_anchors = self.node.create_client(SaveAnchors, "save_anchors")
        self.clear_anchors = self.node.create_client(Trigger, "clear_anchors")
        self.camera_info = self.node.create_publisher(CameraInfo, camera_info_topic, qos.SENSOR_QOS)
        self._lock = threading.Lock()
        self._diagnostics: tuple[float, dict[str, str]] = (-1.0, {})
        self._infos: dict[int, str] = {}
        self._covariances: dict[int, np.ndarray] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.node.create_subscription(LocalizationInfo, INFO_TOPIC, self._on_info, qos.POSE_QOS)
        self.node.create_subscription(
            PoseWithCovarianceStamped, COVARIANCE_TOPIC, self._on_covariance, qos.POSE_QOS
        )
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._spinner = threading.Thread(target=self._executor.spin, name="demo-spin", daemon=True)
        self._spinner.start()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if "relformer_localizer" in status.name:
                values = {kv.key: kv.value for kv in status.values}
                with self._lock:
                    self._diagnostics = (time.monotonic(), values)

    def _on_info(self, msg: Any) -> None:
        from relformer_ros.ros.conversions import time_to_ns

        with self._lock:
            self._infos[time_to_ns(msg.header.stamp)] = msg.method if msg.localized else ""

    def _on_covariance(self, msg: Any) -> None:
        from relformer_ros.ros.conversions import time_to_ns

        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        with self._lock:
            self._covariances.setdefault(time_to_ns(msg.header.stamp), cov)

    def take_covariances(self) -> dict[int, np.ndarray]:
        """Image stamp -> (6, 6) covariance of the node's pose_with_covariance since the last
        call."""
        with self._lock:
            covariances, self._covariances = self._covariances, {}
        return covariances

    def take_infos(self) -> dict[int, str]:
        """Image stamp -> method ("" when not localized) of the frames reported since the last
        call (the node's localization_info)."""
        with self._lock:
            infos, self._infos = self._infos, {}
        return infos

    def diagnostics(self, newer_than: float = -1.0) -> dict[str, str] | None:
        """The node's latest diagnostics received after monotonic time ``newer_than``."""
        with self._lock:
            received, values = self._diagnostics
        return dict(values) if received > newer_than and values else None

    def services_ready(self) -> bool:
        clients = (self.add_anchor, self.save_anchors, self.clear_anchors)
        return all(c.service_is_ready() for c in clients)

    def call(self, client: Any, request: Any, timeout_s: float = SERVICE_TIMEOUT_S) -> Any:
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            client.remove_pending_request(future)
            raise DemoError(f"{client.srv_name} did not answer within {timeout_s:.0f} s")
        return future.result()

    def close(self) -> None:
        import rclpy

        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._spinner.join(timeout=2.0)
