"""The node's side of a bond (ros/bond_core's protocol), as nav2's lifecycle manager expects.

nav2_lifecycle_manager activates each node it manages, then waits (half its ``bond_timeout``,
2 s by default) for a bond with it, and while the system runs takes a heartbeat silent for
``bond_timeout`` for a crashed node: it then resets the whole stack. A bond is two processes
publishing ``bond/Status`` on the ``bond`` topic with the same ``id`` (the node's name) and
each its own ``instance_id``: the manager's side is formed once it hears an active status from
another instance. So, while active, this side publishes an active status every
``HEARTBEAT_PERIOD_S`` (what nav2's own servers use; on the steady clock, as bondcpp), and at
deactivation an inactive one (the bond broken on purpose, as nav2's servers break theirs: a
manager that did not ask for the deactivation resets its stack, as it would for theirs). A
status from the manager's side is noted for ``/diagnostics``.
"""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any

from bond.msg import Status
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Header

TOPIC = "bond"
HEARTBEAT_PERIOD_S = 0.1
"""How often the active status goes out (nav2's servers: 0.1 s)."""
HEARTBEAT_TIMEOUT_S = 4.0
"""The timeout this side states in its status (bondcpp's default; nav2's manager uses its own
``bond_timeout``)."""
PUBLISH_QOS = QoSProfile(depth=5)  # bondcpp's: reliable, volatile, keep last 5
LISTEN_QOS = QoSProfile(depth=100)


class BondHeartbeat:
    """Heartbeats of ``node`` on ``bond`` while it is active (``entities`` to destroy)."""

    def __init__(self, node: Node, callback_group: Any) -> None:
        self._node = node
        self.id = node.get_name()
        self.instance_id = str(uuid.uuid4())
        self._lock = threading.Lock()
        self._sister: str | None = None
        self._pub = node.create_publisher(Status, TOPIC, PUBLISH_QOS)
        sub = node.create_subscription(
            Status, TOPIC, self._on_status, LISTEN_QOS, callback_group=callback_group
        )
        # on the steady clock, as bondcpp's: with use_sim_time a paused or not yet started
        # /clock must not silence the heartbeats (the manager counts wall seconds)
        self._timer = node.create_timer(
            HEARTBEAT_PERIOD_S,
            lambda: self._publish(True),
            callback_group=callback_group,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self.entities: list[Any] = [self._pub, sub, self._timer]
        self._publish(True)

    def _publish(self, active: bool) -> None:
        now_ns = time.monotonic_ns()  # bondcpp stamps with the steady clock
        stamp = Time(sec=now_ns // 10**9, nanosec=now_ns % 10**9)
        self._pub.publish(
            Status(
                header=Header(stamp=stamp),
                id=self.id,
                instance_id=self.instance_id,
                active=active,
                heartbeat_timeout=HEARTBEAT_TIMEOUT_S,
                heartbeat_period=HEARTBEAT_PERIOD_S,
            )
        )

    def _on_status(self, msg: Status) -> None:
        if msg.id != self.id or msg.instance_id == self.instance_id:
            return  # another bond, or this side's own status
        with self._lock:
            first = self._sister is None and msg.active
            if msg.active:
                self._sister = msg.instance_id
            elif msg.instance_id == self._sister:
                self._sister = None
        if first:
            self._node.get_logger().info(
                f"bond formed with {msg.instance_id} (a lifecycle manager) on "
                f"{self._pub.topic_name}"
            )

    def break_bond(self) -> None:
        """Say this side leaves (at deactivation, before ``entities`` are destroyed): no active
        status after this one."""
        self._timer.cancel()
        self._publish(False)

    def describe(self) -> str:
        """For /diagnostics: whether a manager's side is heard."""
        with self._lock:
            sister = self._sister
        topic = self._pub.topic_name
        return f"formed on {topic} with {sister}" if sister else f"heartbeats on {topic}, no peer"
