"""Large images over best effort: frames published vs received, with and without the profile.

Run: ``.venv/bin/python benchmarks/bench_transport.py`` (about 90 s; ``--help`` for the knobs).

For each size (640x480, 1280x720, 1920x1080 rgb8) a publisher process sends ``--frames`` frames
at ``--rate`` Hz over best effort (``relformer_ros.ros.image_stream``) to an idle plain rclpy
subscriber process that counts the distinct frames it receives; once with Fast DDS's defaults
and once with the shipped large-images profile (``config/fastdds_large_images.xml``) in the
publisher's environment only. Both processes run on a private domain with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, as the tests and the demo do.

``--node`` also streams each case into an idle ``relformer_localizer`` process (no anchors, no
profile of its own, image remapped onto the stream's topic) and reads its ``/diagnostics``: the
frames its image subscription received, its ``frames_missing_estimate`` and its status message
(about 2 min more, most of it the node's start).

``--reliable`` runs the alternative instead: reliable publisher and reliable subscriber (the
node with ``image_reliability: reliable``), on Fast DDS's defaults only (no profile).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import random
import subprocess
import sys
import tempfile
import threading
import time

from relformer_ros import fastdds_profile
from relformer_ros.cpu import this_cpu

SIZES = ((640, 480), (1280, 720), (1920, 1080))


@dataclasses.dataclass(frozen=True)
class Row:
    width: int
    height: int
    profile: bool
    published: int
    received: int
    node_received: int | None = None
    node_missing: int | None = None
    node_level: int | None = None
    node_message: str = ""

    @property
    def share(self) -> float:
        return self.received / self.published if self.published else 0.0


def base_env(domain: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in fastdds_profile.PROFILE_VARS}
    env.pop("RMW_FASTRTPS_USE_QOS_FROM_XML", None)
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        PYTHONUNBUFFERED="1",
    )
    return env


class NodeWatch:
    """The node's latest /diagnostics values, level and message (rclpy, in this process)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node("bench_transport_watch", context=self.context)
        self.lock = threading.Lock()
        self.latest: tuple[float, dict[str, str], int, str] | None = None
        self.history: list[tuple[float, int, str]] = []  # (received, level, message)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on(self, msg) -> None:
        for status in msg.status:
            if "relformer_localizer" in status.name:
                values = {kv.key: kv.value for kv in status.values}
                with self.lock:
                    self.latest = (time.monotonic(), values, status.level[0], status.message)
                    self.history.append((self.latest[0], status.level[0], status.message))

    def after(self, t: float, timeout_s: float = 5.0) -> tuple[dict[str, str], int, str]:
        """The first diagnostics received after monotonic time ``t`` (bounded wait)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                latest = self.latest
            if latest is not None and latest[0] > t:
                return latest[1], latest[2], latest[3]
            time.sleep(0.05)
        raise RuntimeError(f"no /diagnostics from the node within {timeout_s} s")

    def during(self, start: float, end: float) -> tuple[int, str]:
        """Level and message of the last diagnostics received between ``start`` and ``end``."""
        with self.lock:
            inside = [(level, msg) for t, level, msg in self.history if start <= t <= end]
        return inside[-1] if inside else (-1, "(no diagnostics while streaming)")

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def start_node(env: dict[str, str], log: pathlib.Path, reliable: bool):
    from relformer_ros.ros.image_stream import TOPIC
    from relformer_ros.ros.localizer_process import LocalizerProcess

    # stamps start at zero like a fresh camera clock: no age check
    params = {"threads": 1, "max_image_age_s": 0.0, "max_future_s": 0.0}
    params["image_reliability"] = "reliable" if reliable else "best_effort"
    return LocalizerProcess(params, {"image": TOPIC}, env, log)


def stream(
    env: dict[str, str],
    width: int,
    height: int,
    frames: int,
    rate: float,
    profile: bool,
    watch: NodeWatch | None = None,
    reliable: bool = False,
) -> Row:
    pub_env = fastdds_profile.large_images_env(env) if profile else env
    timeout = frames / rate + 30
    sub_code = (
        "import dataclasses, json; from relformer_ros.ros.image_stream import count_images; "
        f"print(json.dumps(dataclasses.asdict(count_images({timeout}, {reliable}))))"
    )
    pub_code = (
        "import dataclasses, json; from relformer_ros.ros.image_stream import publish_images; "
        f"print(json.dumps(dataclasses.asdict(publish_images({width}, {height}, {frames}, "
        f"{rate}, subscribers={1 if watch is None else 2}, reliable_qos={reliable}))))"
    )
    before = watch.after(time.monotonic()) if watch is not None else None
    sub = subprocess.Popen([sys.executable, "-c", sub_code], env=env, stdout=subprocess.PIPE)
    started = time.monotonic()
    try:
        pub = subprocess.run(
            [sys.executable, "-c", pub_code],
            env=pub_env,
            stdout=subprocess.PIPE,
            text=True,
            timeout=timeout,
            check=True,
        )
        out, _ = sub.communicate(timeout=timeout)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    published = json.loads(pub.stdout.splitlines()[-1])
    counted = json.loads(out.decode().splitlines()[-1])
    if not published["matched"]:
        print(f"warning: {width}x{height}: the subscriber never matched", file=sys.stderr)
    row = Row(width, height, profile, published["frames"], counted["received"])
    if watch is None:
        return row
    # the status while frames were still coming (after the stream it says "no image")
    level, message = watch.during(started + 2.0, time.monotonic() - 1.2)
    values, _, _ = watch.after(time.monotonic() + 0.1)
    return dataclasses.replace(
        row,
        node_received=int(values["frames_received"]) - int(before[0]["frames_received"]),
        node_missing=int(values["frames_missing_estimate"])
        - int(before[0]["frames_missing_estimate"]),
        node_level=level,
        node_message=message,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames per stream")
    parser.add_argument("--rate", type=float, default=30.0, help="publish rate (Hz)")
    parser.add_argument("--node", action="store_true", help="also count at relformer_localizer")
    parser.add_argument(
        "--reliable", action="store_true", help="reliable publisher and subscribers, no profile"
    )
    args = parser.parse_args()
    domain = random.SystemRandom().randint(101, 200)
    env = base_env(domain)
    rows = []
    node = watch = None
    tmp = tempfile.TemporaryDirectory(prefix="bench_transport_")
    try:
        if args.node:
            os.environ.update(
                {k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
            )
            node = start_node(env, pathlib.Path(tmp.name) / "node.log", args.reliable)
            watch = NodeWatch()
            node.wait_for(lambda: watch.latest is not None, 180, "waiting for its /diagnostics")
        for width, height in SIZES:
            for profile in (False,) if args.reliable else (False, True):
                row = stream(
                    env, width, height, args.frames, args.rate, profile, watch, args.reliable
                )
                print(
                    f"  {width}x{height} {'profile' if profile else 'defaults'}: "
                    f"{row.received}/{row.published} node {row.node_received} "
                    f"missing~{row.node_missing} {row.node_message!r}",
                    file=sys.stderr,
                )
                rows.append(row)
    finally:
        if watch is not None:
            watch.close()
        if node is not None:
            node.stop()
        tmp.cleanup()
    print(f"command: {' '.join([os.path.relpath(sys.executable), *sys.argv])}")
    print(f"CPU: {this_cpu().describe()}")
    qos_name = "reliable (both sides)" if args.reliable else "best effort"
    print(f"{qos_name}, rgb8, {args.rate:g} Hz, {args.frames} frames per stream, idle subscriber")
    print()
    if args.node:
        print(
            "| size | frame MB | profile | plain subscriber | node subscription | node "
            "frames_missing_estimate | node /diagnostics |"
        )
        print("|---|---:|---|---:|---:|---:|---|")
        for r in rows:
            level = {0: "OK", 1: "WARN", 2: "ERROR"}.get(r.node_level, str(r.node_level))
            print(
                f"| {r.width}x{r.height} | {r.width * r.height * 3 / 1e6:.2f} | "
                f"{'yes' if r.profile else 'no'} | {r.received}/{r.published} | "
                f"{r.node_received}/{r.published} | {r.node_missing} | {level}: "
                f"{r.node_message[:90]} |"
            )
        return 0
    if args.reliable:
        print("| size | frame MB | reliable, Fast DDS defaults |")
        print("|---|---:|---:|")
        for r in rows:
            print(
                f"| {r.width}x{r.height} | {r.width * r.height * 3 / 1e6:.2f} | "
                f"{r.received}/{r.published} ({r.share:.0%}) |"
            )
        return 0
    print("| size | frame MB | Fast DDS defaults | large-images profile (publisher) |")
    print("|---|---:|---:|---:|")
    for width, height in SIZES:
        plain, prof = (
            next(r for r in rows if (r.width, r.height, r.profile) == (width, height, p))
            for p in (False, True)
        )
        print(
            f"| {width}x{height} | {width * height * 3 / 1e6:.2f} | "
            f"{plain.received}/{plain.published} ({plain.share:.0%}) | "
            f"{prof.received}/{prof.published} ({prof.share:.0%}) |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
