"""The node's view of the TF tree: /tf and /tf_static into a ``TransformBuffer``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.clock import JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.node import Node
from tf2_msgs.msg import TFMessage

from relformer_ros.ros import conversions, qos
from relformer_ros.ros.conversions import ConversionError
from relformer_ros.ros.transform_buffer import TransformBuffer

TF_WAIT_S = 0.05
"""How long a fix waits for the transforms of its stamp (odometry often arrives just after the
image); frames that are not connected at all fail at once."""


def tf_frame(frame_id: str) -> str:
    """A frame id as tf2 compares them (a leading slash ignored)."""
    return frame_id.lstrip("/")


class TfListener:
    """Subscribes /tf and /tf_static (QoS as tf2); ``buffer`` answers lookups.

    ``ignore``: (parent, child) edges never taken in, e.g. the node's own ``map -> odom``, which
    must not feed back into the transforms it is computed from; ``on_ignored`` hears their
    stamps (who else publishes it).
    """

    def __init__(
        self,
        node: Node,
        callback_group: Any,
        warn: Callable[[str], None],
        ignore: tuple[tuple[str, str], ...] = (),
    ) -> None:
        self.buffer = TransformBuffer()
        self._warn, self._ignore = warn, set(ignore)
        # an ignored edge as (stamp ns, translation, rotation xyzw): who else publishes it
        self.on_ignored: Callable[[tuple], None] | None = None
        self.entities: list[Any] = []  # what it created on the node (the node destroys them)
        for topic, profile, static in (
            ("/tf", qos.TF_QOS, False),
            ("/tf_static", qos.TF_STATIC_QOS, True),
        ):
            subscription = node.create_subscription(
                TFMessage,
                topic,
                lambda msg, static=static: self._on_tf(msg, static),
                profile,
                callback_group=callback_group,
            )
            self.entities.append(subscription)
        # a backward jump of the ROS clock (use_sim_time: a bag replayed in a loop, a reset)
        threshold = JumpThreshold(
            min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=False
        )
        clock = node.get_clock()
        self.entities.append(clock.create_jump_callback(threshold, post_callback=self._on_jump))

    def _on_jump(self, jump: TimeJump) -> None:
        self.buffer.clear_dynamic()
        self._warn("the clock jumped back: the TF buffer's odometry was cleared")

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        for t in msg.transforms:
            parent, child = tf_frame(t.header.frame_id), tf_frame(t.child_frame_id)
            tr, rot = t.transform.translation, t.transform.rotation
            if (parent, child) in self._ignore:
                if self.on_ignored is not None and not static:
                    stamp = (t.header.stamp.sec, t.header.stamp.nanosec)  # as sent, unchecked
                    self.on_ignored((stamp, (tr.x, tr.y, tr.z), (rot.x, rot.y, rot.z, rot.w)))
                continue
            try:  # checked now, a matrix only if looked up (most /tf samples never are)
                stamp_ns = conversions.time_to_ns(t.header.stamp)
                self.buffer.set_xyzw(
                    parent,
                    child,
                    stamp_ns,
                    (tr.x, tr.y, tr.z),
                    (rot.x, rot.y, rot.z, rot.w),
                    static,
                )
            except (ConversionError, ValueError) as e:
                self._warn(f"{'/tf_static' if static else '/tf'} transform ignored: {e}")
