"""What /tf costs the node: its TF listener's callback per received transform, and a lookup.

A robot's /tf carries every moving link (robot_state_publisher, odometry), most of which the
node never looks up. This times ``TfListener._on_tf`` (what the node's /tf subscription runs
per message, after rclpy has deserialised it) on ``TFMessage``s of ``--links`` links at 100 Hz
stamps, and ``TransformBuffer.lookup`` of one link interpolated between two samples; it prints
microseconds, median / p90 (no ROS graph, one thread).

    .venv/bin/python benchmarks/bench_tf_input.py --links 40 --messages 500
"""

from __future__ import annotations

import argparse
import datetime
import time

import numpy as np
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from relformer_ros.cpu import this_cpu
from relformer_ros.ros.tf_listener import TfListener
from relformer_ros.ros.transform_buffer import TransformBuffer

PERIOD_NS = 10_000_000  # 100 Hz


class _Listener(TfListener):
    """The node's listener without a node: its buffer and callback only."""

    def __init__(self) -> None:
        self.buffer = TransformBuffer()
        self._warn, self._ignore = print, set()


def _message(links: int, k: int) -> TFMessage:
    transforms = []
    for i in range(links):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = "base_link", f"link_{i}"
        t.header.stamp.sec, t.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
        angle = 0.01 * k + i
        t.transform.translation.x, t.transform.translation.y = 0.1 * i, 0.01 * k
        t.transform.rotation.z, t.transform.rotation.w = np.sin(angle / 2), np.cos(angle / 2)
        transforms.append(t)
    return TFMessage(transforms=transforms)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--links", type=int, default=40, help="transforms per message")
    p.add_argument("--messages", type=int, default=500, help="messages (100 Hz stamps)")
    args = p.parse_args(argv)
    listener = _Listener()
    msgs = [_message(args.links, k) for k in range(args.messages)]
    per_transform = []
    for msg in msgs:
        t0 = time.perf_counter()
        listener._on_tf(msg, False)
        per_transform.append((time.perf_counter() - t0) * 1e6 / args.links)
    lookups = []
    for k in range(1, args.messages - 1):
        stamp = k * PERIOD_NS + PERIOD_NS // 2  # between two samples: interpolated
        t0 = time.perf_counter()
        listener.buffer.lookup("base_link", f"link_{k % args.links}", stamp)
        lookups.append((time.perf_counter() - t0) * 1e6)
    print(f"# {datetime.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}; {this_cpu().describe()}")
    print(f"# {args.messages} TFMessages of {args.links} transforms; us, median / p90")
    for name, values in (("callback per transform", per_transform), ("lookup", lookups)):
        print(f"{name:<24}{np.median(values):8.2f} / {np.percentile(values, 90):8.2f}")


if __name__ == "__main__":
    main()
