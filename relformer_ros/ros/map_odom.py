"""``map -> odom`` on /tf, the way AMCL publishes it (REP 105).

Each fix (the camera's pose in the map at an image's stamp) is composed with the odometry at
that stamp: ``map_from_odom = map_from_cam @ inv(odom_from_cam)``, where ``odom_from_cam``
comes from /tf and /tf_static (``odom -> base_link`` from odometry, ``base_link -> camera``
from the robot's description) through the node's ``TfListener``. The latest correction is
republished at a fixed rate, stamped ``transform_tolerance_s`` ahead of the clock, so that a
listener can always look up ``map -> base_link`` at the present; between fixes the robot moves
on odometry. A rejected frame never changes it, and it is kept when the robot is lost (as AMCL
keeps it): ``describe()`` says how old it is.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from geometry_msgs.msg import Transform, TransformStamped
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from relformer_ros.ros import conversions, qos
from relformer_ros.ros.tf_listener import TF_WAIT_S, tf_frame
from relformer_ros.ros.transform_buffer import TransformBuffer, TransformLookupError


class MapOdomBroadcaster:
    """Publishes ``map_frame -> odom_frame`` on /tf from fixes and the ``TransformBuffer``."""

    def __init__(
        self,
        node: Node,
        buffer: TransformBuffer,
        map_frame: str,
        odom_frame: str,
        rate_hz: float,
        tolerance_s: Callable[[], float],
        callback_group: Any,
        warn: Callable[[str], None],
    ) -> None:
        self._node, self._map, self._odom = node, map_frame, odom_frame
        self._tolerance_s, self._warn = tolerance_s, warn
        self.buffer = buffer
        self._lock = threading.Lock()
        self._map_from_odom: np.ndarray | None = None
        self._transform: Transform | None = None
        self._fix: tuple[int, float] | None = None  # (image stamp, monotonic time)
        self._problem = "no fix yet"
        self._logged: set[str] = set()
        self._pub = node.create_publisher(TFMessage, "/tf", qos.TF_QOS)
        self.entities: list[Any] = [self._pub]  # what it created on the node
        if rate_hz > 0:
            self.entities.append(
                node.create_timer(1.0 / rate_hz, self.broadcast, callback_group=callback_group)
            )

    def on_fix(self, map_from_cam: np.ndarray, camera_frame: str, stamp_ns: int) -> None:
        """A published pose of the camera (optical frame ``camera_frame``) at ``stamp_ns``."""
        if not camera_frame:
            self._set_problem("the image has no frame_id, so the camera is not in the TF tree")
            return
        try:
            odom_from_cam = self.buffer.lookup(
                self._odom, tf_frame(camera_frame), stamp_ns, wait_s=TF_WAIT_S
            )
        except TransformLookupError as e:
            self._set_problem(f"no {self._odom} -> {camera_frame} transform at the fix's stamp", e)
            return
        map_from_odom = np.asarray(map_from_cam) @ np.linalg.inv(odom_from_cam)
        # converted once per fix; each broadcast only stamps a copy
        transform = conversions.matrix_to_transform_stamped(
            map_from_odom, self._map, self._odom, 0
        ).transform
        with self._lock:
            self._map_from_odom, self._transform = map_from_odom, transform
            self._fix = (stamp_ns, time.monotonic())
            self._problem = ""
        self.broadcast()

    def _set_problem(self, problem: str, detail: Exception | None = None) -> None:
        """Record why a fix was not used (in full for /diagnostics); log each kind once."""
        with self._lock:
            self._problem = problem + (f" ({detail})" if detail else "")
            first = problem not in self._logged
            self._logged.add(problem)
        if first:
            self._warn(
                f"{self._map} -> {self._odom} not updated: {problem} (said once; /diagnostics "
                "key tf has the latest)"
            )

    def broadcast(self) -> None:
        """Publish the latest correction (if any), stamped now + transform_tolerance_s."""
        with self._lock:
            transform = self._transform
        if transform is None:
            return
        stamp = self._node.get_clock().now() + Duration(
            nanoseconds=round(self._tolerance_s() * 1e9)
        )
        header = Header(stamp=stamp.to_msg(), frame_id=self._map)
        t = TransformStamped(header=header, child_frame_id=self._odom, transform=transform)
        self._pub.publish(TFMessage(transforms=[t]))

    def describe(self) -> str:
        """For /diagnostics: where the correction is from and how old it is, or why none."""
        with self._lock:
            fix, problem = self._fix, self._problem
        if fix is None:
            return f"{self._map} -> {self._odom} not published: {problem}"
        text = (
            f"{self._map} -> {self._odom} from the fix at {fix[0]}, "
            f"{time.monotonic() - fix[1]:.1f} s ago"
        )
        return text + (f"; last fix not used: {problem}" if problem else "")
