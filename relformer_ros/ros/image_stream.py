"""A synthetic image stream and a counting subscriber, one per process: the transport check
behind ``benchmarks/bench_transport.py`` and the transport tests. Both are best effort (what
camera drivers offer), or with ``reliable_qos=True`` reliable (the node's
``image_reliability: reliable``).

``publish_images`` sends ``count`` rgb8 frames of one size at a fixed rate, stamped like a
camera from time zero (frame i at i / rate s); ``count_images`` counts the distinct stamps that
arrive. Whether frames of a given size arrive depends on the publisher's Fast DDS
transports (``relformer_ros.fastdds_profile``), so each role runs in its own process with its
own environment.
"""

from __future__ import annotations

import dataclasses
import time

from relformer_ros.ros.qos import LATCHED_QOS, best_effort, reliable

TOPIC = "/transport_check/image"
DONE_TOPIC = "/transport_check/done"

# What camera drivers offer: best effort, volatile. The publisher's depth does not matter for
# best effort; the counter keeps 50 so that a slow executor never hides transport losses.
STREAM_QOS = best_effort(5)
COUNT_QOS = best_effort(50)
# the publisher's final count: latched, so a subscriber that is late still gets it
DONE_QOS = LATCHED_QOS


@dataclasses.dataclass(frozen=True)
class Published:
    """What ``publish_images`` sent: frames, their size, and whether a subscriber matched."""

    frames: int
    nbytes: int
    matched: bool
    seconds: float


def publish_images(
    width: int,
    height: int,
    count: int,
    rate_hz: float,
    *,
    subscribers: int = 1,
    match_timeout_s: float = 10.0,
    linger_s: float = 0.5,
    reliable_qos: bool = False,
    settle_s: float = 0.3,
) -> Published:
    """Wait (bounded) for ``subscribers`` subscriptions, publish ``count`` frames at
    ``rate_hz``, then announce the total on ``DONE_TOPIC`` (reliable, latched) and linger."""
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image
    from std_msgs.msg import UInt32

    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("transport_check_publisher", context=context)
    try:
        pub = node.create_publisher(
            Image, TOPIC, reliable(STREAM_QOS) if reliable_qos else STREAM_QOS
        )
        done = node.create_publisher(UInt32, DONE_TOPIC, DONE_QOS)
        deadline = time.monotonic() + match_timeout_s
        while pub.get_subscription_count() < subscribers and time.monotonic() < deadline:
            time.sleep(0.02)
        matched = pub.get_subscription_count() >= subscribers
        time.sleep(settle_s)  # let the subscriber's side of the match settle too
        msg = Image(width=width, height=height, encoding="rgb8", step=width * 3)
        msg.header.frame_id = "camera"
        pixels = np.random.default_rng(0).integers(0, 256, width * height * 3, dtype=np.uint8)
        msg.data = pixels.tobytes()
        period_ns = 1e9 / rate_hz
        start = time.monotonic()
        for i in range(count):
            delay = start + i / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                round((i + 1) * period_ns), 10**9
            )
            pub.publish(msg)
        seconds = time.monotonic() - start
        time.sleep(linger_s)  # best effort: the last frames are still on their way
        done.publish(UInt32(data=count))
        time.sleep(linger_s)
        return Published(count, len(msg.data), matched, seconds)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@dataclasses.dataclass(frozen=True)
class Counted:
    """What ``count_images`` saw: distinct frames received, and the publisher's total (-1 if
    its announcement never came)."""

    received: int
    published: int


def count_images(timeout_s: float, reliable_qos: bool = False) -> Counted:
    """Count distinct frames on ``TOPIC`` until the publisher announces its total (then a short
    grace period) or ``timeout_s`` passes."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from std_msgs.msg import UInt32

    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("transport_check_counter", context=context)
    seen: set[tuple[int, int]] = set()
    announced: list[int] = []
    try:
        node.create_subscription(
            Image,
            TOPIC,
            lambda m: seen.add((m.header.stamp.sec, m.header.stamp.nanosec)),
            reliable(COUNT_QOS) if reliable_qos else COUNT_QOS,
        )
        node.create_subscription(UInt32, DONE_TOPIC, lambda m: announced.append(m.data), DONE_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout_s
        while not announced and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        grace = time.monotonic() + 0.2
        while time.monotonic() < min(grace, deadline):
            executor.spin_once(timeout_sec=0.02)
        executor.shutdown(timeout_sec=1.0)
        return Counted(len(seen), announced[0] if announced else -1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
