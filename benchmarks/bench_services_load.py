"""The node's services under load: a 30 Hz 640x480 stream with and without an anchor-service loop.

Run: ``.venv/bin/python benchmarks/bench_services_load.py [--anchors 1000] [--seconds 60]
[--runs 1] [--param NAME=VALUE ...]``
(about 5 minutes with the defaults, 2.5 more for each further run; the render cached under
``data_cache/services_load/``).

The demo's room (seed 9001) is rendered at 640x480. ``--distinct`` mapping frames are encoded in
this process by a ``Localizer`` of the shipped model (their anchor map built as the node builds it)
and repeated with poses moved by ~2 cm up to ``--anchors`` anchors (a repeat takes the map points of
the frame it repeats, no edges); they are saved as an anchor file, which the node (its own process,
default parameters plus ``anchor_file``, ``anchor_directory`` and ``--param``) loads at start:
filling 1,000 anchors through ``add_anchor`` would take longer than the measurement; the run's
directory (the file and the node's saves, ~0.5 GB) is removed at the end, kept with the node's log
when the run fails. A publisher in this process (the project's Fast DDS large-image profile,
``relformer_ros.fastdds_profile``) then streams the query frames as rgb8 at ``--rate`` Hz, best
effort, with camera_info, for ``--seconds`` (stream only), then as long again while a loop calls
``add_anchor`` (a 640x480 mapping frame), ``save_anchors`` and ``remove_anchor`` (the anchor just
added, so the count stays at ``--anchors``) one after the other, then ``remove_anchor`` of that id
again (refused at once: the round trip of a service call under the same load, the floor under the
others' latencies). Per phase: frames published and received by the node (``/diagnostics``
``frames_received``), the processing rate (``frames_localized`` + ``frames_not_localized`` per
second); per service: latency median / p95 / max; the node's RSS. ``--runs N`` measures N times,
each with a fresh node on the same anchor file, after a reading of this machine's speed (a
one-thread fp32 matmul: a VM's speed can move within minutes), and ends with a row per run and,
for each of the robustness issue's targets, in how many runs it held. A plot of the last run's
input and processing rates over time goes to ``--plot`` (default docs/img/services_load.png).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import pathlib
import random
import shutil
import tempfile
import threading
import time

import numpy as np
from bench_localizer import ROOT, cpu_model, load_average
from bench_node_soak import add_param_argument, parse_param, rss_mib
from timing import peak_gflops
from tqdm import tqdm

from relformer_ros.bags import layout
from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.fastdds_profile import large_images_env
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.persistence import AnchorSnapshot, save_anchors
from relformer_ros.ros.demo import DEMO_SEED, DemoClient, ros_graph
from relformer_ros.ros.localizer_process import LocalizerProcess, private_ros_env
from relformer_ros.weights import default_model_path

# the last: the same removal of the id just removed, refused at once: the round trip's floor
SERVICES = ("add_anchor", "save_anchors", "remove_anchor", "remove_anchor (unknown id)")
DOMAINS = (101, 232)
CACHE = ROOT / "data_cache" / "services_load"


@dataclasses.dataclass
class Phase:
    """What one phase measured: frames published and received, frames processed, seconds."""

    name: str
    seconds: float = 0.0
    published: int = 0
    received: int = 0
    processed: int = 0
    rss_mib: float = float("nan")


def render_frames(width: int, height: int) -> tuple[list, list]:
    """(mapping frames, query frames) of the demo room at ``width`` x ``height`` (cached)."""
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    data.update(width=width, height=height, test_sequences=1, write_depth=False)
    scene = CACHE / f"scene-{DEMO_SEED}-{width}x{height}"
    if not (scene / "done").exists():
        render_scene(from_dict(RenderConfig, data), scene, DEMO_SEED)
        (scene / "done").write_text("")
    frames = read_seven_scenes(scene, "all")
    return [f for f in frames if f.sequence != "seq-04"], [
        f for f in frames if f.sequence == "seq-04"
    ]


def build_anchor_file(mapping: list, count: int, distinct: int, path: pathlib.Path) -> None:
    """Encode ``distinct`` mapping frames through ``add_anchor`` (their anchor map built as the
    node builds it), repeat them with poses moved by ~2 cm up to ``count`` anchors (a repeat
    takes the map points of the frame it repeats, and no edges) and save them to ``path``."""
    loc = Localizer.from_checkpoint(default_model_path(), LocalizerConfig(threads=2))
    step = max(1, len(mapping) // distinct)
    for f in tqdm(mapping[::step][:distinct], desc="encode anchors", unit="anchor"):
        loc.add_anchor(read_rgb(f.image_path), f.world_from_cam, intrinsics=f.intrinsics)
    base, m = list(loc.buffer), loc.anchor_map
    rng = np.random.default_rng(0)
    anchors, points, sigmas = [], {}, {}
    for i in range(count):
        a = b = base[i % len(base)]
        if i >= len(base):
            pose = b.world_from_cam.copy()
            pose[:3, 3] += rng.normal(0.0, 0.02, 3)
            a = dataclasses.replace(b, id=len(base) + i + 1, world_from_cam=pose)
        anchors.append(a)
        if b.id in m:
            points[a.id], sigmas[a.id] = m.points(b.id), m.sigmas(b.id)
    snapshot = AnchorSnapshot(
        layout.MAP_FRAME, max(a.id for a in anchors) + 1, tuple(anchors), (m.edges, points, sigmas)
    )
    save_anchors(path, snapshot, loc.model_fingerprint, loc.preprocess.canonical)


class Stream:
    """Publishes the query frames (rgb8) and camera_info at a fixed rate, best effort, stamped
    now; counts what it published."""

    def __init__(self, client: DemoClient, queries: list, rate_hz: float) -> None:
        from sensor_msgs.msg import Image

        from relformer_ros.ros import conversions, qos

        self._conversions, self.rate_hz = conversions, rate_hz
        self._pub = client.node.create_publisher(Image, layout.IMAGE_TOPIC, qos.SENSOR_QOS)
        self._info = client.camera_info
        self._frames = [read_rgb(f.image_path) for f in queries]
        self._intr = queries[0].intrinsics
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stream", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        c, frame_id = self._conversions, layout.CAMERA_FRAME
        start, i = time.monotonic(), 0
        while not self._stop.is_set():
            delay = start + i / self.rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stamp = time.time_ns()
            self._info.publish(c.intrinsics_to_camera_info(self._intr, stamp, frame_id))
            self._pub.publish(c.rgb_to_image(self._frames[i % len(self._frames)], stamp, frame_id))
            self.published += 1
            i += 1


def service_loop(client: DemoClient, mapping: list, stop: threading.Event) -> dict[str, list]:
    """add_anchor, save_anchors, remove_anchor (the anchor just added) until ``stop``; the
    latencies in ms of each."""
    from relformer_interfaces.srv import AddAnchor, RemoveAnchor, SaveAnchors

    from relformer_ros.ros import conversions

    remove = client.node.create_client(RemoveAnchor, "remove_anchor")
    times: dict[str, list] = {s: [] for s in SERVICES}
    k = 0
    while not stop.is_set():
        f = mapping[(k * 7) % len(mapping)]
        req = AddAnchor.Request()
        req.image = conversions.rgb_to_image(read_rgb(f.image_path), 0, layout.CAMERA_FRAME)
        req.pose = conversions.matrix_to_pose_stamped(f.world_from_cam, layout.MAP_FRAME, 0)
        added = _timed(client, client.add_anchor, req, times["add_anchor"])
        _timed(
            client, client.save_anchors, SaveAnchors.Request(path="load.pt"), times["save_anchors"]
        )
        if added.success:
            gone = RemoveAnchor.Request(anchor_id=added.anchor_id)
            _timed(client, remove, gone, times["remove_anchor"])
            _timed(client, remove, gone, times["remove_anchor (unknown id)"], succeeds=False)
        k += 1
    return times


def _timed(client: DemoClient, service, request, into: list, succeeds: bool = True):
    start = time.perf_counter()
    response = client.call(service, request, timeout_s=60.0)
    into.append((time.perf_counter() - start) * 1e3)
    if response.success != succeeds:
        raise RuntimeError(
            f"{service.srv_name} {'failed' if succeeds else 'succeeded'}: {response.message}"
        )
    return response


def _counters(client: DemoClient, after: float) -> tuple[float, int, int]:
    """(arrival time, frames received, frames processed) of the first diagnostics after
    ``after`` (bounded wait)."""
    deadline = time.monotonic() + 10.0
    while (d := client.diagnostics(newer_than=after)) is None:
        if time.monotonic() > deadline:
            raise RuntimeError("no /diagnostics from the node within 10 s")
        time.sleep(0.05)
    processed = int(d["frames_localized"]) + int(d["frames_not_localized"])
    return time.monotonic(), int(d["frames_received"]), processed


def measure(
    name: str,
    client: DemoClient,
    node: LocalizerProcess,
    stream: Stream,
    seconds: float,
    samples: list,
    work=None,
) -> Phase:
    """One phase of ``seconds``: counters before and after, a sample of the rates each second."""
    t0, received0, processed0 = _counters(client, time.monotonic())
    published0, end = stream.published, t0 + seconds
    for _ in tqdm(range(int(seconds)), desc=name, unit="s"):
        time.sleep(max(0.0, min(1.0, end - time.monotonic())))
        node.check_alive(f"the {name} phase ran")
        d = client.diagnostics() or {}
        samples.append((time.monotonic(), name, d.get("input_rate_hz"), d.get("processed_rate_hz")))
    t1, received1, processed1 = _counters(client, time.monotonic())
    if received1 < received0 or processed1 < processed0:
        raise RuntimeError("the node's counters went back: another node answers on this domain")
    return Phase(
        name,
        t1 - t0,
        stream.published - published0,
        received1 - received0,
        processed1 - processed0,
        rss_mib(node.pid),
    )


@dataclasses.dataclass
class Run:
    """One measurement: its start, the machine's speed just before, phases, latencies, samples."""

    started: datetime.datetime
    matmul_gflops: float
    phases: list[Phase]
    times: dict[str, list]
    samples: list
    setup: dict[str, float]
    load: tuple[str, str]  # load average before, after

    @property
    def share(self) -> float:
        """Processing rate with the services over the stream-only rate."""
        rate0, rate1 = (ph.processed / ph.seconds for ph in self.phases)
        return rate1 / rate0

    def received(self, phase: int) -> float:
        ph = self.phases[phase]
        return ph.received / ph.published if ph.published else float("nan")


def run(args: argparse.Namespace) -> list[Run]:
    """The anchor file built once, then ``args.runs`` measurements of a fresh node on it."""
    mapping, queries = render_frames(args.width, args.height)
    run_dir = pathlib.Path(tempfile.mkdtemp(prefix="relformer_services_load_"))
    store = run_dir / "store"
    store.mkdir()
    built = time.monotonic()
    build_anchor_file(mapping, args.anchors, args.distinct, store / "anchors.pt")
    anchor_file_s = time.monotonic() - built
    runs = []
    try:
        for _ in range(args.runs):
            started, before = datetime.datetime.now().astimezone(), load_average()
            matmul = peak_gflops(1, repeats=5)["matmul"]  # nothing else running yet
            setup = {"anchor_file_s": anchor_file_s}
            result = _measure_node(args, mapping, queries, run_dir, setup)
            runs.append(Run(started, matmul, *result, (before, load_average())))
    except BaseException:
        shutil.rmtree(store, ignore_errors=True)
        print(f"the node's log: {run_dir / 'node.log'}")
        raise
    shutil.rmtree(run_dir, ignore_errors=True)
    return runs


def _measure_node(args, mapping, queries, run_dir, setup):
    """``run``'s node on ``run_dir``'s anchor file and its phases: (phases, service latencies,
    rate samples, ``setup`` with the node's start)."""
    store = run_dir / "store"
    # the publisher (this process) carries full-size frames only with the large-image profile
    # a domain above the tests' 1-100: a test's node on the same domain would answer too
    domain = random.SystemRandom().randint(DOMAINS[0], DOMAINS[1])
    env = large_images_env(private_ros_env(domain, log_dir=run_dir / "ros_log"))
    params = {
        "anchor_file": str(store / "anchors.pt"),
        "anchor_directory": str(store),
        **dict(parse_param(kv) for kv in args.param),
    }
    remaps = {"image": layout.IMAGE_TOPIC, "camera_info": layout.CAMERA_INFO_TOPIC}
    samples: list = []
    with ros_graph(env):
        started = time.monotonic()
        node = LocalizerProcess(params, remaps, env, run_dir / "node.log")
        client = DemoClient(layout.CAMERA_INFO_TOPIC)
        stream = Stream(client, queries, args.rate)
        try:
            node.wait_for(client.services_ready, 300.0, "waiting for the node's services")
            setup["node_start_s"] = time.monotonic() - started
            setup["rss_loaded_mib"] = rss_mib(node.pid)
            stream.start()
            time.sleep(3.0)  # subscriptions matched, the first frames through
            phases = [measure("stream only", client, node, stream, args.seconds, samples)]
            stop = threading.Event()
            times: dict[str, list] = {}
            loop = threading.Thread(
                target=lambda: times.update(service_loop(client, mapping, stop)), daemon=True
            )
            loop.start()
            phases.append(measure("with services", client, node, stream, args.seconds, samples))
            stop.set()
            loop.join(timeout=120.0)
            stream.stop()
        finally:
            client.close()
            with contextlib.suppress(Exception):
                node.stop()
    return phases, times, samples, setup


def plot(samples: list, times: dict[str, list], path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = samples[0][0]
    t = np.array([s[0] - t0 for s in samples])
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6.5))
    for k, label in ((2, "input (received)"), (3, "processed")):
        a.plot(t, [float(s[k] or "nan") for s in samples], label=label)
    switch = next((s[0] - t0 for s in samples if s[1] == "with services"), None)
    if switch is not None:
        a.axvline(switch, color="grey", linestyle="--", label="service loop starts")
    a.set_xlabel("s")
    a.set_ylabel("node rate [Hz]")
    a.legend()
    a.set_title(title)
    data = [times.get(s) or [np.nan] for s in SERVICES]
    b.boxplot(data)
    b.set_xticks(range(1, len(SERVICES) + 1), list(SERVICES))
    b.set_yscale("log")
    b.set_ylabel("latency [ms]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _stats(ms: list) -> str:
    if not ms:
        return "no calls"
    v = np.asarray(ms)
    return f"{np.median(v):.0f} / {np.percentile(v, 95):.0f} / {v.max():.0f} ms (n={len(v)})"


def print_run(r: Run, args: argparse.Namespace) -> None:
    """One run's header and tables."""
    print(
        f"{r.started:%Y-%m-%d %H:%M %Z}; {cpu_model()}; 1-thread fp32 2048² matmul just before: "
        f"{r.matmul_gflops:.0f} GFLOP/s; {args.anchors} anchors (anchor file of "
        f"{args.distinct} encoded frames, built in {r.setup['anchor_file_s']:.0f} s); "
        f"{args.width}x{args.height} rgb8 at {args.rate:g} Hz, best effort, large-image profile; "
        f"{args.seconds:g} s per phase{''.join(f'; {kv}' for kv in args.param)}; load average "
        f"before {r.load[0]}, after {r.load[1]}"
    )
    print(
        f"node: start with the anchor file {r.setup['node_start_s']:.0f} s, RSS "
        f"{r.setup['rss_loaded_mib']:.0f} MiB after loading\n"
    )
    print("| phase | published | received by the node | processed [Hz] | node RSS [MiB] |")
    print("|---|---|---|---|---|")
    for i, ph in enumerate(r.phases):
        print(
            f"| {ph.name} | {ph.published} | {ph.received} ({r.received(i):.0%}) | "
            f"{ph.processed / ph.seconds:.2f} | {ph.rss_mib:.0f} |"
        )
    print(f"\nprocessing rate with services / stream only: {r.share:.0%}")
    print(f"\n| service (at ~{args.anchors} anchors) | median / p95 / max |\n|---|---|")
    for s in SERVICES:
        print(f"| {s} | {_stats(r.times.get(s, []))} |")
    print()


def _median(r: Run, service: str) -> float:
    return float(np.median(r.times[service])) if r.times.get(service) else float("nan")


def _p95(r: Run, service: str) -> float:
    return float(np.percentile(r.times[service], 95)) if r.times.get(service) else float("nan")


def print_summary(runs: list[Run]) -> None:
    """A row per run (the layout of docs/performance.md), then each target: met in how many."""
    print(
        "| UTC | matmul [GFLOP/s] | stream only: received, processed [Hz] | with services: "
        "received, processed [Hz] (share) | `add_anchor` median / p95 [ms] | `remove_anchor` "
        "median / p95 [ms] | refused removal median / p95 [ms] | `save_anchors` median [ms] | n |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        cells = [
            f"{p.received}/{p.published} ({r.received(i):.0%}), {p.processed / p.seconds:.2f}"
            for i, p in enumerate(r.phases)
        ]
        ms = [f"{_median(r, s):.0f} / {_p95(r, s):.0f}" for s in SERVICES if s != "save_anchors"]
        print(
            f"| {r.started.astimezone(datetime.UTC):%H:%M} | {r.matmul_gflops:.0f} | "
            f"{cells[0]} | {cells[1]} ({r.share:.0%}) | {' | '.join(ms)} | "
            f"{_median(r, 'save_anchors'):.0f} | {len(r.times.get('add_anchor', []))} |"
        )
    print()
    for name, value, ok in TARGETS:
        met = sum(bool(ok(value(r))) for r in runs)
        shown = ", ".join(f"{value(r):.3g}" for r in runs)
        print(f"target {name}: met in {met} of {len(runs)} runs ({shown})")


# the robustness issue's targets for this benchmark: (name, value of a run, holds), set at
# (anchors, stream rate, width, height)
TARGETS_AT = (1000, 30.0, 640, 480)
TARGETS = (
    ("frames received with services >= 90 %", lambda r: 100 * r.received(1), lambda v: v >= 90),
    ("processing rate >= 80 % of stream only", lambda r: 100 * r.share, lambda v: v >= 80),
    ("add_anchor median <= 150 ms", lambda r: _median(r, "add_anchor"), lambda v: v <= 150),
    ("remove_anchor median <= 20 ms", lambda r: _median(r, "remove_anchor"), lambda v: v <= 20),
)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--anchors", type=int, default=1000, help="anchors in the node's file")
    p.add_argument("--distinct", type=int, default=60, help="mapping frames encoded for them")
    p.add_argument("--seconds", type=float, default=60.0, help="length of each phase")
    p.add_argument("--rate", type=float, default=30.0, help="stream rate [Hz]")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--runs", type=int, default=1, help="measurements, each with a fresh node")
    add_param_argument(p, "inference_precision=fp32")
    p.add_argument("--plot", type=pathlib.Path, default=ROOT / "docs" / "img" / "services_load.png")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be at least 1")
    runs = run(args)
    for r in runs:
        print_run(r, args)
    print_summary(runs)
    title = (
        f"relformer_localizer, {args.anchors} anchors, {args.rate:g} Hz {args.width}x{args.height}"
    )
    if (args.anchors, args.rate, args.width, args.height) != TARGETS_AT:
        print("(the targets are set for 1000 anchors and a 30 Hz 640x480 stream; this run differs)")
    plot(runs[-1].samples, runs[-1].times, args.plot, title)
    print(f"\nplot (the last run): {args.plot}")


if __name__ == "__main__":
    main()
