"""The robot's pose: each camera fix carried to ``base_frame`` along the TF tree.

``map_from_base = map_from_cam @ cam_from_base`` with ``cam_from_base`` looked up at the image's
stamp (a static extrinsic, or a moving camera's joint); the covariance goes with it
(``attached_body_covariance``: same rotation, position widened by the lever arm). Published as
``base_pose`` / ``base_pose_with_covariance``, what robot_localization and nav2 take as a
localizer's pose of the robot; the camera's own pose stays on ``pose``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node

from relformer_ros.geometry.pose_covariance import attached_body_covariance
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.conversions import ConversionError
from relformer_ros.ros.tf_listener import TF_WAIT_S, tf_frame
from relformer_ros.ros.transform_buffer import TransformBuffer, TransformLookupError


def create_publishers(node: Node) -> tuple[Any, Any]:
    """``base_pose`` and ``base_pose_with_covariance`` (transient local, as ``amcl_pose``): the
    node makes them at configure and keeps them to cleanup, so a subscriber that joins while it
    is inactive still gets the latest pose."""
    return (
        node.create_publisher(PoseStamped, "base_pose", qos.BASE_POSE_QOS),
        node.create_publisher(
            PoseWithCovarianceStamped, "base_pose_with_covariance", qos.BASE_POSE_QOS
        ),
    )


class BasePosePublisher:
    """``on_fix`` per published camera pose; ``describe()`` for /diagnostics."""

    def __init__(
        self,
        publishers: tuple[Any, Any],
        buffer: TransformBuffer,
        base_frame: str,
        warn: Callable[[str], None],
        state: str = "",
    ) -> None:
        """``state``: the ``state()`` of the previous activation's publisher, whose latched
        pose the publishers still hold (a deactivation keeps them)."""
        self.buffer, self._base, self._warn = buffer, base_frame, warn
        self._pose_pub, self._cov_pub = publishers  # the node's, from create_publishers
        self._lock = threading.Lock()
        self._state = state or f"no {base_frame} pose yet"
        self._logged: set[str] = set()

    def on_fix(
        self,
        map_from_cam: np.ndarray,
        covariance: np.ndarray,
        camera_frame: str,
        stamp_ns: int,
        map_frame: str,
    ) -> None:
        if not camera_frame:
            return self._problem("the image has no frame_id, so the camera is not in the TF tree")
        try:
            cam_from_base = self.buffer.lookup(
                tf_frame(camera_frame), self._base, stamp_ns, wait_s=TF_WAIT_S
            )
            map_from_base = np.asarray(map_from_cam) @ cam_from_base
            cov = attached_body_covariance(covariance, map_from_cam, cam_from_base)
            stamp = conversions.ns_to_time(stamp_ns)
            pose = conversions.matrix_to_pose_stamped(map_from_base, map_frame, stamp)
            pose_cov = conversions.matrix_to_pose_with_covariance(
                map_from_base, cov, map_frame, stamp
            )
        except TransformLookupError as e:
            return self._problem(f"no {camera_frame} -> {self._base} transform", e)
        except ConversionError as e:
            return self._problem("the base pose is not representable", e)
        self._pose_pub.publish(pose)
        self._cov_pub.publish(pose_cov)
        with self._lock:
            self._state = f"published for the fix at {stamp_ns}"

    def _problem(self, problem: str, detail: Exception | None = None) -> None:
        with self._lock:
            self._state = "not published: " + problem + (f" ({detail})" if detail else "")
            first = problem not in self._logged
            self._logged.add(problem)
        if first:
            self._warn(f"base_pose not published: {problem} (said once; /diagnostics: base_pose)")

    def state(self) -> str:
        """What was last published or why not (``describe()`` without the frame)."""
        with self._lock:
            return self._state

    def describe(self) -> str:
        return f"{self._base}: {self.state()}"
