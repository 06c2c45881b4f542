"""``map -> odom`` on /tf, the way AMCL publishes it (REP 105).

Each fix (the camera's pose in the map at an image's stamp) is composed with the odometry at
that stamp: ``map_from_odom = map_from_cam @ inv(odom_from_cam)``, where ``odom_from_cam``
comes from /tf and /tf_static (``odom -> base_link`` from odometry, ``base_link -> camera``
from the robot's description) through the node's ``TfListener``. The latest correction is
republished at a fixed rate, stamped ``transform_tolerance_s`` ahead of the clock, so that a
listener can always look up ``map -> base_link`` at the present; between fixes the robot moves
on odometry. A rejected frame never changes it, and it is kept when the robot is lost (as AMCL
keeps it): ``describe()`` says how old it is.

Only a fix whose stated position σ (the RMS per-axis σ of its covariance) is at most
``tf_max_sigma_m()`` moves it: a navigation stack takes ``map -> odom`` as it is, so a Relformer fix
σ ≈ 1 m off would make the robot jump. ``tf_two_d()`` keeps x, y and yaw only (z, roll and pitch 0),
the ``map -> odom`` of a robot on the floor, as AMCL and robot_localization's two_d_mode give; it is
asked at each broadcast, so a change applies to the correction in force at once. An ``initialpose``
of the base sets it as AMCL's does, so navigation can start before a fix (with the latest odometry
where none covers its stamp, as AMCL's too); a deactivation and activation keeps it
(``correction()`` / ``resume()``). A fix whose odometry sample has not arrived within ``TF_WAIT_S``
is tried again at each broadcast for ``RETRY_S``, so a slow odometry does not lose it and the
frames' thread waits no longer.
"""

from __future__ import annotations

import collections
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
from relformer_ros.ros.transform_buffer import NotYetError, TransformBuffer, TransformLookupError

SENT_KEPT = 256
"""How many of its own broadcasts' stamps the broadcaster remembers (12 s at 20 Hz) to tell
them from another node's ``map -> odom`` heard on /tf."""
CONFLICT_RECENT_S = 5.0
"""Another publisher of ``map -> odom`` heard within this long is reported (/diagnostics WARN)."""

RETRY_S = 0.5
"""How long a fix whose odometry sample has not arrived yet (beyond ``TF_WAIT_S``; a 10 Hz
odometry is up to 100 ms behind the image) is tried again at each broadcast."""


class MapOdomBroadcaster:
    """Publishes ``map_frame -> odom_frame`` on /tf from fixes and the ``TransformBuffer``."""

    def __init__(
        self,
        node: Node,
        buffer: TransformBuffer,
        map_frame: str,
        odom_frame: str,
        tf_broadcast_rate_hz: float,
        transform_tolerance_s: Callable[[], float],
        tf_max_sigma_m: Callable[[], float],
        tf_two_d: Callable[[], bool],
        callback_group: Any,
        warn: Callable[[str], None],
    ) -> None:
        self._node, self._map, self._odom = node, map_frame, odom_frame
        self._transform_tolerance_s = transform_tolerance_s
        self._tf_max_sigma_m, self._tf_two_d = tf_max_sigma_m, tf_two_d
        self._warn = warn
        self.buffer = buffer
        self._lock = threading.Lock()
        self._map_from_odom: np.ndarray | None = None  # as the fix made it (3-D)
        self._transforms: tuple[Transform, Transform] | None = None  # (3-D, tf_two_d's)
        self._fix: tuple[str, int, float] | None = None  # (fix/initialpose, stamp, monotonic)
        self._sent: collections.deque[tuple] = collections.deque(maxlen=SENT_KEPT)  # as heard
        self._other: tuple[int, float] | None = None  # (messages, monotonic) of another node's
        self._pending: tuple | None = None  # a fix waiting for its odometry: _follow's arguments
        self._generation = 0  # of the latest fix or initialpose: an older retry must not win
        self._retries = tf_broadcast_rate_hz > 0  # the broadcast timer retries pending fixes
        self._pending_until = 0.0
        self._problem = "no fix yet"
        self._logged: set[str] = set()
        self._pub = node.create_publisher(TFMessage, "/tf", qos.TF_QOS)
        self.entities: list[Any] = [self._pub]  # what it created on the node
        if tf_broadcast_rate_hz > 0:
            self.entities.append(
                node.create_timer(
                    1.0 / tf_broadcast_rate_hz, self.broadcast, callback_group=callback_group
                )
            )

    def on_fix(
        self, map_from_cam: np.ndarray, covariance: np.ndarray, camera_frame: str, stamp_ns: int
    ) -> None:
        """A published pose of the camera (optical frame ``camera_frame``) at ``stamp_ns``, with
        its (6, 6) covariance (position first)."""
        sigma_m = float(np.sqrt(max(np.trace(np.asarray(covariance)[:3, :3]), 0.0) / 3.0))
        limit = self._tf_max_sigma_m()
        if limit > 0 and not sigma_m <= limit:  # a NaN σ is above any limit
            self._set_problem(
                "the fix's position σ is above tf_max_sigma_m", f"{sigma_m:.3f} m > {limit:g} m"
            )
            return
        self._follow(map_from_cam, camera_frame, stamp_ns, "fix", self._next_generation())

    def on_initial_pose(self, map_from_base: np.ndarray, base_frame: str, stamp_ns: int) -> None:
        """An ``initialpose`` (the pose of ``base_frame``): the correction that puts the base
        there, until the next fix."""
        self._follow(map_from_base, base_frame, stamp_ns, "initialpose", self._next_generation())

    def _next_generation(self) -> int:
        with self._lock:
            self._generation += 1
            self._pending = None  # the newest pose wins
            return self._generation

    def _follow(
        self,
        map_from_frame: np.ndarray,
        frame: str,
        stamp_ns: int,
        source: str,
        generation: int,
        retry_until: float | None = None,
    ) -> None:
        """Set the correction from the pose of ``frame`` in the map at ``stamp_ns`` (``source``:
        a fix or an initialpose); odometry not there yet is waited for (``TF_WAIT_S``), then
        looked up again at each broadcast until ``retry_until`` (``RETRY_S`` from the first)."""
        if not frame:
            self._set_problem("the image has no frame_id, so the camera is not in the TF tree")
            return
        wait_s = TF_WAIT_S if retry_until is None else 0.0
        try:
            odom_from_frame = self.buffer.lookup(self._odom, tf_frame(frame), stamp_ns, wait_s)
        except TransformLookupError as e:
            deadline = time.monotonic() + RETRY_S if retry_until is None else retry_until
            if isinstance(e, NotYetError) and self._retries and time.monotonic() < deadline:
                with self._lock:
                    if generation == self._generation:
                        self._pending = (map_from_frame, frame, stamp_ns, source, generation)
                        self._pending_until = deadline
                return
            if source != "initialpose":
                self._set_problem(f"no {self._odom} -> {frame} transform at the fix's stamp", e)
                return
            odom_from_frame = self._latest_odometry(frame, e)
            if odom_from_frame is None:
                return
        map_from_odom = np.asarray(map_from_frame) @ np.linalg.inv(odom_from_frame)
        if self._set(map_from_odom, source, stamp_ns, generation) and retry_until is None:
            self.broadcast()  # (a retry runs in a broadcast)

    def _latest_odometry(self, frame: str, error: Exception) -> np.ndarray | None:
        """For an initialpose whose stamp the odometry does not cover (stamped before the
        buffer, or by a clock ahead of the robot's): the latest odometry, the robot taken not
        to have moved since, as AMCL does; None (and the problem recorded) without any."""
        try:
            odom_from_frame = self.buffer.lookup(self._odom, tf_frame(frame), 0)
        except TransformLookupError as e:
            self._set_problem(f"no {self._odom} -> {frame} transform for the initialpose", e)
            return None
        self._warn(
            f"initialpose: no {self._odom} -> {frame} transform at its stamp ({error}); "
            "set with the latest odometry"
        )
        return odom_from_frame

    def correction(self) -> tuple[np.ndarray, tuple[str, int, float]] | None:
        """The correction and where it is from, to carry over to the next activation."""
        with self._lock:
            if self._map_from_odom is None or self._fix is None:
                return None
            return self._map_from_odom, self._fix

    def resume(self, kept: tuple[np.ndarray, tuple[str, int, float]]) -> None:
        """Publish the correction of an earlier activation (``correction()``) until a fix,
        as AMCL keeps its correction over a pause."""
        map_from_odom, fix = kept
        with self._lock:
            generation = self._generation
        if self._set(map_from_odom, fix[0], fix[1], generation, since=fix[2]):
            self.broadcast()

    def _set(
        self,
        map_from_odom: np.ndarray,
        source: str,
        stamp_ns: int,
        generation: int,
        since: float | None = None,
    ) -> bool:
        """Make ``map_from_odom`` the correction, unless a newer pose came meanwhile."""
        # converted once per fix, in 3-D and planar (tf_two_d may change at any time); each
        # broadcast only stamps a copy of the one in force
        transforms = tuple(
            conversions.matrix_to_transform_stamped(m, self._map, self._odom, 0).transform
            for m in (map_from_odom, planar(map_from_odom))
        )
        with self._lock:
            if generation != self._generation:  # it waited for its odometry meanwhile
                return False
            self._map_from_odom, self._transforms = map_from_odom, transforms
            self._fix = (source, stamp_ns, time.monotonic() if since is None else since)
            self._problem = ""
        return True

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
        """Publish the latest correction (if any), stamped now + transform_tolerance_s; first
        try a fix that waits for its odometry again."""
        with self._lock:
            pending, self._pending = self._pending, None
            until = self._pending_until
        if pending is not None:
            self._follow(*pending, retry_until=until)
        with self._lock:
            transforms = self._transforms
        now = self._node.get_clock().now()
        if transforms is None or now.nanoseconds == 0:  # sim time before the first /clock
            return
        transform = transforms[1] if self._tf_two_d() else transforms[0]
        stamp = now + Duration(nanoseconds=round(self._transform_tolerance_s() * 1e9))
        header = Header(stamp=stamp.to_msg(), frame_id=self._map)
        t = TransformStamped(header=header, child_frame_id=self._odom, transform=transform)
        tr, rot = transform.translation, transform.rotation
        sent = (
            (header.stamp.sec, header.stamp.nanosec),
            (tr.x, tr.y, tr.z),
            (rot.x, rot.y, rot.z, rot.w),
        )
        with self._lock:
            self._sent.append(sent)  # before: the node's own listener hears it
        self._pub.publish(TFMessage(transforms=[t]))

    def heard(self, edge: tuple) -> None:
        """A ``map -> odom`` heard on /tf, (stamp (sec, nanosec), translation, rotation xyzw):
        another node's unless this one sent exactly that (two localizers, or this one beside
        AMCL, make the tree flip between their corrections; two on one /clock stamp alike, so
        the values tell them apart)."""
        with self._lock:
            if edge in self._sent:
                return
            count = 1 if self._other is None else self._other[0] + 1
            self._other = (count, time.monotonic())
        if count == 1:
            self._warn(
                f"another node publishes {self._map} -> {self._odom} on /tf (AMCL, another "
                "localizer?): TF alternates between the two; let one publish it (publish_tf "
                "false on the others; /diagnostics key tf)"
            )

    def conflict(self) -> str:
        """Another publisher of map -> odom heard recently, or ""."""
        with self._lock:
            other = self._other
        if other is None or time.monotonic() - other[1] > CONFLICT_RECENT_S:
            return ""
        return (
            f"another node publishes {self._map} -> {self._odom} on /tf "
            f"({other[0]} messages not this node's)"
        )

    def missing(self) -> str:
        """Why nothing is published ("" once a correction is)."""
        with self._lock:
            fix, problem = self._fix, self._problem
        if fix is not None and self._node.get_clock().now().nanoseconds == 0:
            problem = "no /clock yet (use_sim_time): it is stamped with the ROS time"
        elif fix is not None:
            return ""
        return f"{self._map} -> {self._odom} not published: {problem}"

    def describe(self) -> str:
        """For /diagnostics: where the correction is from and how old it is, or why none, and
        another publisher of it if one is heard."""
        text, conflict = self._describe_correction(), self.conflict()
        return text + (f"; {conflict}" if conflict else "")

    def _describe_correction(self) -> str:
        missing = self.missing()
        if missing:
            return missing
        with self._lock:  # a correction, once set, stays
            (source, stamp_ns, since), problem = self._fix, self._problem
        text = (
            f"{self._map} -> {self._odom} from the {source} at {stamp_ns}, "
            f"{time.monotonic() - since:.1f} s ago"
        )
        return text + (f"; last fix not used: {problem}" if problem else "")


def planar(map_from_odom: np.ndarray) -> np.ndarray:
    """The x, y and yaw of a (4, 4) transform (yaw of its x axis seen from above; z, roll and
    pitch 0)."""
    yaw = np.arctan2(map_from_odom[1, 0], map_from_odom[0, 0])
    out = np.eye(4)
    out[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    out[:2, 3] = map_from_odom[:2, 3]
    return out
