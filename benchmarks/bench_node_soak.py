"""The node under a 30 Hz image stream for minutes on end: pose rate, latency and memory.

Run: ``.venv/bin/python benchmarks/bench_node_soak.py [--minutes 10] [--rate 3]``

The demo's room (seed 9001, ``config/render/benchmark.yaml`` camera, bags cached under
``data_cache/demo`` as ``make demo`` leaves them, rendered here otherwise): the node starts as
its own process with its default parameters (plus the demo's frames and replay settings), gets
1 in 5 mapping frames as anchors through ``add_anchor``, then the query bag (10 Hz) is replayed
in a loop at ``--rate`` × (3: 30 Hz) for ``--minutes``. Every ``--sample-s`` seconds the script
records the node's resident memory (``/proc/<pid>/status`` VmRSS) and its ``/diagnostics``
(input / processed / output rates over the node's window, latency and inference medians,
frames dropped by the newest-frame policy) beside the median image stamp → ``localization_info``
received over the window, measured in this process on the player's clock
(``stamp_to_info_ms``: the whole path, DDS both ways included; the node's own ``latency_ms``
starts at its image callback). It prints the samples and a summary, and writes a plot
(``--plot``, default docs/img/node_soak.png).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import pathlib
import tempfile
import threading
import time

import numpy as np
import yaml
from bench_localizer import ROOT, cpu_model, load_average

from relformer_ros.bags import layout
from relformer_ros.bags.from_seven_scenes import ConvertOptions
from relformer_ros.bags.synthetic import cached_synthetic_bags
from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.synthetic.generate import RenderConfig
from relformer_ros.ros import qos
from relformer_ros.ros.bag_player import Player, PlayOptions
from relformer_ros.ros.demo import (
    DEMO_SEED,
    DemoClient,
    add_anchors,
    read_mapping_pass,
    ros_graph,
    send_camera_info,
)
from relformer_ros.ros.demo.config import INFO_TOPIC
from relformer_ros.ros.localizer_process import LocalizerProcess, private_ros_env
from relformer_ros.ros.parameters import NODE_PARALLEL_GEOMETRY, NODE_THREADS
from relformer_ros.weights import default_model_path

FIELDS = (
    "stamp_to_info_ms",
    "input_rate_hz",
    "processed_rate_hz",
    "output_rate_hz",
    "latency_ms_median",
    "latency_ms_max",
    "inference_ms_median",
    "frames_received",
    "frames_dropped",
    "frames_localized",
)


def parse_param(assignment: str) -> tuple[str, object]:
    """``NAME=VALUE`` as (name, the YAML value)."""
    name, sep, value = assignment.partition("=")
    if not sep or not name:
        raise SystemExit(f"--param {assignment!r}: expected NAME=VALUE")
    return name, yaml.safe_load(value)


def add_param_argument(p: argparse.ArgumentParser, example: str) -> None:
    """``--param NAME=VALUE ...``: further node parameters (read with ``parse_param``)."""
    p.add_argument(
        "--param",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help=f"further node parameters, YAML values (e.g. {example})",
    )


def rss_mib(pid: int) -> float:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _number(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else float("nan")
    except ValueError:
        return float("nan")


class StampLatency:
    """Image stamp → ``localization_info`` received, ms of wall time: the replayed stamps are
    bag times, and the player's clock says which bag time is being played now (it runs at
    ``rate`` × the wall clock)."""

    def __init__(self, player: Player, rate: float) -> None:
        self.player, self.rate = player, rate
        self._lock = threading.Lock()
        self._ms: list[float] = []
        self.all_ms: list[float] = []

    def on_info(self, msg) -> None:
        from relformer_ros.ros.conversions import time_to_ns

        ms = (self.player.bag_now_ns() - time_to_ns(msg.header.stamp)) / self.rate / 1e6
        if 0.0 <= ms < 5000.0:  # a frame of the pass before a loop is not timed
            with self._lock:
                self._ms.append(ms)
                self.all_ms.append(ms)

    def take_median(self) -> float:
        """The median since the last call (NaN when none)."""
        with self._lock:
            ms, self._ms = self._ms, []
        return float(np.median(ms)) if ms else float("nan")


def soak(args: argparse.Namespace) -> tuple[list[dict[str, float]], dict[str, str]]:
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    data.update(test_sequences=1, write_depth=False)
    render = from_dict(RenderConfig, data)
    scene_dir = ROOT / "data_cache" / "demo" / f"scene-{DEMO_SEED}"
    bags = cached_synthetic_bags(
        render, DEMO_SEED, scene_dir, ConvertOptions(rate_hz=render.trajectory.fps, progress=True)
    )
    run_dir = pathlib.Path(tempfile.mkdtemp(prefix="relformer_soak_"))
    env = private_ros_env(None, log_dir=run_dir / "ros_log")
    params = {
        "model_path": str(default_model_path()),
        "threads": args.threads,
        "inference_precision": args.inference_precision,
        "parallel_geometry": args.parallel_geometry,
        "map_frame": layout.MAP_FRAME,
        "camera_frame": layout.CAMERA_FRAME,
        "max_image_age_s": 0.0,  # replayed frames carry their recording's stamps
        "max_future_s": 0.0,
        **dict(parse_param(kv) for kv in args.param),
    }
    remaps = {"image": layout.IMAGE_TOPIC, "camera_info": layout.CAMERA_INFO_TOPIC}
    samples: list[dict[str, float]] = []
    with ros_graph(env):
        node = LocalizerProcess(params, remaps, env, run_dir / "node.log")
        client = DemoClient(layout.CAMERA_INFO_TOPIC)
        try:
            node.wait_for(client.services_ready, 120.0, "waiting for the node's services")
            mapping = read_mapping_pass(bags.mapping, 5)
            send_camera_info(client, node, mapping)
            add_anchors(client, node, mapping)
            options = PlayOptions(
                rate=args.rate,
                loop=True,
                topics=(layout.IMAGE_TOPIC, layout.CAMERA_INFO_TOPIC),
                wait_for_subscribers_s=10.0,
                delay_s=0.5,
            )
            player = Player(client.node, bags.query, options)
            done = threading.Event()
            from relformer_interfaces.msg import LocalizationInfo

            waits = StampLatency(player, args.rate)
            client.node.create_subscription(
                LocalizationInfo, INFO_TOPIC, waits.on_info, qos.POSE_QOS
            )

            def sample() -> None:
                start = time.monotonic()
                while not done.wait(args.sample_s):
                    node.check_alive("the stream was being replayed")
                    d = client.diagnostics() or {}
                    row = {"t_s": time.monotonic() - start, "rss_mib": rss_mib(node.pid)}
                    row.update({f: _number(d.get(f)) for f in FIELDS})
                    row["stamp_to_info_ms"] = waits.take_median()
                    samples.append(row)
                    if row["t_s"] >= args.minutes * 60:
                        player.stop()
                        return

            sampler = threading.Thread(target=sample, name="soak-sampler", daemon=True)
            sampler.start()
            report = player.run()
            done.set()
            sampler.join(timeout=5)
            node.check_alive("the stream was replayed")
            final = client.diagnostics() or {}
            final["published_images"] = str(report.counts.get(layout.IMAGE_TOPIC, 0))
            final["loops"] = str(report.loops)
            final["late_published"] = str(report.late)
            final["max_late_s"] = f"{report.max_late_s:.3f}"
            timed = np.asarray(waits.all_ms)
            if len(timed):
                p50, p95, top = np.percentile(timed, [50, 95, 100])
                final["stamp_to_info_ms"] = f"median {p50:.1f}, p95 {p95:.1f}, max {top:.1f}"
                final["stamp_to_info_n"] = str(len(timed))
        finally:
            client.close()
            with contextlib.suppress(Exception):
                node.stop()
    return samples, final


def plot(samples: list[dict[str, float]], path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["t_s"] for s in samples]) / 60
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    a.plot(t, [s["rss_mib"] for s in samples])
    a.set_ylabel("node RSS [MiB]")
    for f in ("input_rate_hz", "processed_rate_hz", "output_rate_hz"):
        b.plot(t, [s[f] for s in samples], label=f.replace("_rate_hz", ""))
    b.set_ylabel("rate [Hz]")
    b.legend()
    for f in ("stamp_to_info_ms", "latency_ms_median", "inference_ms_median"):
        label = "image stamp -> info received" if f == "stamp_to_info_ms" else f
        c.plot(t, [s[f] for s in samples], label=label.replace("_ms_median", " median"))
    c.set_ylabel("ms")
    c.set_xlabel("minutes")
    c.legend()
    a.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=3.0, help="x the 10 Hz bag (3: 30 Hz)")
    p.add_argument("--threads", type=int, default=NODE_THREADS, help="the node's default: 1")
    p.add_argument("--inference-precision", default="auto")
    p.add_argument(
        "--parallel-geometry",
        type=lambda v: v.lower() in ("1", "true", "yes"),
        default=NODE_PARALLEL_GEOMETRY,
        help="the node's parallel_geometry (true / false; default: the node's, false)",
    )
    p.add_argument("--sample-s", type=float, default=10.0)
    add_param_argument(p, "tracking.max_age_s=0.0")
    p.add_argument("--plot", type=pathlib.Path, default=ROOT / "docs" / "img" / "node_soak.png")
    args = p.parse_args(argv)
    started = datetime.datetime.now().astimezone()
    before = load_average()
    samples, final = soak(args)
    print(
        f"{started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; node threads {args.threads}, inference "
        f"{args.inference_precision}, parallel_geometry {args.parallel_geometry}; query bag "
        f"looped at {args.rate:g} x 10 Hz for "
        f"{args.minutes:g} min{''.join(f'; {kv}' for kv in args.param)}; load average before "
        f"{before}, after {load_average()}\n"
    )
    print("| t [s] | RSS [MiB] | " + " | ".join(FIELDS) + " |")
    print("|" + "---|" * (len(FIELDS) + 2))
    for s in samples:
        cells = " | ".join(f"{s[f]:.1f}" if "rate" in f else f"{s[f]:.0f}" for f in FIELDS)
        print(f"| {s['t_s']:.0f} | {s['rss_mib']:.0f} | {cells} |")
    rss = np.array([s["rss_mib"] for s in samples])
    half = len(rss) // 2
    print(
        f"\nRSS: first sample {rss[0]:.0f} MiB, max {rss.max():.0f} MiB, last {rss[-1]:.0f} MiB; "
        f"mean of the second half minus the first: {rss[half:].mean() - rss[:half].mean():+.1f} MiB"
    )
    shown = (
        *FIELDS,
        "stamp_to_info_n",
        "published_images",
        "loops",
        "late_published",
        "max_late_s",
    )
    print("final diagnostics:", {k: final.get(k) for k in shown})
    title = f"relformer_localizer, {args.rate * 10:g} Hz stream, {args.minutes:g} min"
    plot(samples, args.plot, title)
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
