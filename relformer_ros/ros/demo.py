"""The demo behind ``make demo``: the node in an unseen synthetic room, driven over ROS, scored.

``run_demo`` goes through these steps, logging each as it starts:

1. render the room into a mapping bag and a query bag, or reuse them while their render
   settings are unchanged (``relformer_ros.bags.synthetic``);
2. start ``relformer_localizer`` as a child process (``python -m
   relformer_ros.tools.localizer_node --ros-args ...``) on a private, loopback-only ROS graph,
   the bag's camera topics remapped onto its ``image`` and ``camera_info``; it runs its default
   ``geometry.mode`` (hybrid);
3. publish the camera's ``camera_info``, then send every n-th mapping image with its
   ground-truth pose through the ``add_anchor`` service, and save the anchors
   (``save_anchors``) for the baseline;
4. replay the query bag at its recorded rate (``bag_player``) while recording ``/pose`` and the
   node's ``localization_info`` (which method made each pose, keyed by the image stamp); the
   demo's process publishes with the Fast DDS large-images profile (``fastdds_profile``) unless
   the user named a profiles file;
5. the depth pass (``DemoConfig.depth_pass``): ``clear_anchors``, the same anchors again with
   their depth images (16UC1), the query bag replayed again. The mapping bag holds no depth
   (the bags are written from colour renders, and the render folder is not kept), so each
   anchor's depth is rendered again here from the same room at its ground-truth pose: what an
   RGB-D camera registered to the colour camera would give;
6. stop the node with SIGINT; any exit code but 0 fails the demo;
7. score the recorded poses against the query's ground truth (``relformer_ros.bags.evaluation``:
   TUM files, metrics.json, a PNG), next to the nearest-anchor baseline on the same frames as the
   first pass: the pose of the anchor that retrieval ranks first, recomputed here with the same
   model and the node's saved anchors. Each pass also counts the query frames by the method the
   node reported for them (absolute, relative, relformer, not localized, or no report: dropped
   while the node was busy).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import pathlib
import shutil
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
from tqdm import tqdm

from relformer_ros.bags import layout
from relformer_ros.bags.evaluation import EvalReport, evaluate_bag, only_segments
from relformer_ros.bags.from_seven_scenes import ConvertOptions
from relformer_ros.bags.synthetic import SyntheticBags, cached_synthetic_bags
from relformer_ros.bags.trajectory import Trajectory, read_segments, read_trajectory
from relformer_ros.bags.trajectory_metrics import TrajectoryMetrics, evaluate_trajectories
from relformer_ros.bags.uncertainty import UncertaintyMetrics
from relformer_ros.data.synthetic.generate import RenderConfig
from relformer_ros.fastdds_profile import PROFILE_VARS, large_images_env
from relformer_ros.ros.localizer_process import (
    ROS_GRAPH_KEYS,
    LocalizerProcess,
    NodeProcessError,
    private_ros_env,
)
from relformer_ros.weights import default_model_path

logger = logging.getLogger(__name__)

DEMO_SEED = 9001
"""A room no model saw: training uses seeds 1000-1039, validation 3000-3003, tests 2000-2007."""
SEEN_SEEDS = (range(1000, 1040), range(3000, 3004))
"""Seeds of the shipped model's training and validation scenes."""
POSE_TOPIC = "/pose"
COVARIANCE_TOPIC = "/pose_with_covariance"
INFO_TOPIC = "/localization_info"
METHOD_ROWS = ("absolute", "relative", "relformer", "not localized", "not processed")
"""How a query frame ended, as counted from localization_info (not processed: no report, the
frame was dropped while the node was busy or never arrived)."""
DEPTH_ENCODING = "16UC1"
"""The depth pass sends millimetres, as RGB-D camera drivers do."""
SERVICE_TIMEOUT_S = 30.0
INTRINSICS_TIMEOUT_S = 10.0
DIAGNOSTICS_WAIT_S = 2.5
"""After the replay, how long to wait for the node's next /diagnostics (it sends them at 1 Hz)."""
NODE_ROW = "relformer_localizer (/pose)"
DEPTH_ROW = "relformer_localizer, depth anchors (/pose)"


class DemoError(RuntimeError):
    """The demo cannot go on; the message says what failed and where to look."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """What the demo renders and how it runs the node.

    Attributes:
        out: cache and output folder: ``scene-<seed>/`` (bags, reused) and ``run/`` (this run's
            outputs, replaced each run).
        render: the synthetic room; the last ``test_sequences`` sequences are the query pass.
        seed: scene seed (keep it outside the training, validation and test seeds).
        anchor_every: every n-th mapping frame becomes an anchor.
        model_path: checkpoint for the node (None: the shipped model).
        threads: the node's torch threads (the baseline here uses one).
        top_k: anchors the node fuses per frame.
        rate: replay speed factor (1: the recorded rate, like a live camera).
        depth_pass: also run the query pass against the same anchors with depth images.
        domain_id: ROS_DOMAIN_ID of the private graph (None: a random one).
        start_timeout_s: how long the node may take to offer its services.
    """

    out: pathlib.Path
    render: RenderConfig
    seed: int = DEMO_SEED
    anchor_every: int = 5
    model_path: pathlib.Path | None = None
    threads: int = 1
    top_k: int = 3
    rate: float = 1.0
    depth_pass: bool = True
    domain_id: int | None = None
    start_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if self.anchor_every < 1:
            raise ValueError(f"anchor_every must be >= 1, got {self.anchor_every}")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")


@dataclasses.dataclass(frozen=True)
class Scored:
    """One row of the demo's table: poses of one method scored against ground truth.

    methods: for a node pass, the query frames per ``METHOD_ROWS`` entry; counters: the node's
    frame counters (``frames_*`` of /diagnostics) during the pass; uncertainty: its
    pose_with_covariance covariances scored against the errors (``bags.uncertainty``), all
    poses and per method.
    """

    name: str
    metrics: TrajectoryMetrics
    tum: pathlib.Path | None = None
    methods: dict[str, int] | None = None
    counters: dict[str, int] | None = None
    uncertainty: dict[str, UncertaintyMetrics] | None = None


@dataclasses.dataclass(frozen=True)
class DemoReport:
    """What ``run_demo`` did and measured (``rows[0]`` is the node; then the node with depth
    anchors, when the depth pass ran; the last is the nearest-anchor baseline)."""

    config: DemoConfig
    model_path: pathlib.Path
    mapping_bag: pathlib.Path
    query_bag: pathlib.Path
    reused_bags: bool
    num_anchors: int
    num_query_frames: int
    evaluation: EvalReport
    rows: tuple[Scored, ...]
    diagnostics: dict[str, str]
    node_exit_code: int
    node_log: pathlib.Path
    anchor_file: pathlib.Path
    seconds: dict[str, float]


@contextlib.contextmanager
def ros_graph(env: dict[str, str]) -> Iterator[None]:
    """This process joins the same private graph as its children while the block runs (and
    uses the same Fast DDS profile file, when ``env`` names one)."""
    keys = (*ROS_GRAPH_KEYS, "ROS_LOG_DIR", *PROFILE_VARS)
    saved = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: env[k] for k in keys if k in env})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class DemoClient:
    """The demo's rclpy node on a private context: the node's services, camera_info, diagnostics."""

    def __init__(self, camera_info_topic: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.executors import SingleThreadedExecutor
        from relformer_interfaces.msg import LocalizationInfo
        from relformer_interfaces.srv import AddAnchor, SaveAnchors
        from sensor_msgs.msg import CameraInfo
        from std_srvs.srv import Trigger

        from relformer_ros.ros import qos

        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node("relformer_demo", context=self.context)
        self.add_anchor = self.node.create_client(AddAnchor, "add_anchor")
        self.save_anchors = self.node.create_client(SaveAnchors, "save_anchors")
        self.clear_anchors = self.node.create_client(Trigger, "clear_anchors")
        self.camera_info = self.node.create_publisher(CameraInfo, camera_info_topic, qos.SENSOR_QOS)
        self._lock = threading.Lock()
        self._diagnostics: tuple[float, dict[str, str]] = (-1.0, {})
        self._infos: dict[int, str] = {}
        self._covariances: dict[int, np.ndarray] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.node.create_subscription(LocalizationInfo, INFO_TOPIC, self._on_info, qos.POSE_QOS)
        self.node.create_subscription(
            PoseWithCovarianceStamped, COVARIANCE_TOPIC, self._on_covariance, qos.POSE_QOS
        )
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._spinner = threading.Thread(target=self._executor.spin, name="demo-spin", daemon=True)
        self._spinner.start()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if "relformer_localizer" in status.name:
                values = {kv.key: kv.value for kv in status.values}
                with self._lock:
                    self._diagnostics = (time.monotonic(), values)

    def _on_info(self, msg: Any) -> None:
        from relformer_ros.ros.conversions import time_to_ns

        with self._lock:
            self._infos[time_to_ns(msg.header.stamp)] = msg.method if msg.localized else ""

    def _on_covariance(self, msg: Any) -> None:
        from relformer_ros.ros.conversions import time_to_ns

        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        with self._lock:
            self._covariances.setdefault(time_to_ns(msg.header.stamp), cov)

    def take_covariances(self) -> dict[int, np.ndarray]:
        """Image stamp -> (6, 6) covariance of the node's pose_with_covariance since the last
        call."""
        with self._lock:
            covariances, self._covariances = self._covariances, {}
        return covariances

    def take_infos(self) -> dict[int, str]:
        """Image stamp -> method ("" when not localized) of the frames reported since the last
        call (the node's localization_info)."""
        with self._lock:
            infos, self._infos = self._infos, {}
        return infos

    def diagnostics(self, newer_than: float = -1.0) -> dict[str, str] | None:
        """The node's latest diagnostics received after monotonic time ``newer_than``."""
        with self._lock:
            received, values = self._diagnostics
        return dict(values) if received > newer_than and values else None

    def services_ready(self) -> bool:
        clients = (self.add_anchor, self.save_anchors, self.clear_anchors)
        return all(c.service_is_ready() for c in clients)

    def call(self, client: Any, request: Any, timeout_s: float = SERVICE_TIMEOUT_S) -> Any:
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            client.remove_pending_request(future)
            raise DemoError(f"{client.srv_name} did not answer within {timeout_s:.0f} s")
        return future.result()

    def close(self) -> None:
        import rclpy

        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._spinner.join(timeout=2.0)


@dataclasses.dataclass(frozen=True)
class MappingPass:
    camera_info: Any  # the first sensor_msgs/CameraInfo of the bag (rclpy message)
    camera_info_raw: bytes
    frames: list[tuple[Any, Any]]  # (sensor_msgs/Image, geometry_msgs/PoseStamped), rclpy


def read_mapping_pass(bag: pathlib.Path, every: int) -> MappingPass:
    """Every ``every``-th image of the mapping bag with its ground-truth pose, as rclpy messages.

    The bag's CDR bytes become the service request's messages unchanged (no pixel conversion).
    """
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from sensor_msgs.msg import CameraInfo, Image

    from relformer_ros.ros.conversions import time_to_ns

    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        missing = {layout.IMAGE_TOPIC, layout.CAMERA_INFO_TOPIC, layout.GROUND_TRUTH_TOPIC} - set(
            conns
        )
        if missing:
            raise DemoError(f"{bag}: no topic {sorted(missing)}")
        poses: dict[int, Any] = {}
        for _, _, raw in reader.messages(connections=[conns[layout.GROUND_TRUTH_TOPIC]]):
            msg = deserialize_message(bytes(raw), PoseStamped)
            poses[time_to_ns(msg.header.stamp)] = msg
        info_raw = next(
            bytes(raw) for _, _, raw in reader.messages([conns[layout.CAMERA_INFO_TOPIC]])
        )
        frames = []
        images = reader.messages(connections=[conns[layout.IMAGE_TOPIC]])
        for i, (_, _, raw) in enumerate(images):
            if i % every:
                continue
            image = deserialize_message(bytes(raw), Image)
            pose = poses.get(time_to_ns(image.header.stamp))
            if pose is not None:
                frames.append((image, pose))
    return MappingPass(deserialize_message(info_raw, CameraInfo), info_raw, frames)


def send_camera_info(client: DemoClient, node: LocalizerProcess, mapping: MappingPass) -> None:
    """Publish camera_info until the node's diagnostics show it (anchors then use it)."""
    info = mapping.camera_info
    size = f"{info.width}x{info.height}"
    deadline = time.monotonic() + INTRINSICS_TIMEOUT_S
    while time.monotonic() < deadline:
        client.camera_info.publish(mapping.camera_info_raw)
        diag = client.diagnostics()
        if diag and diag.get("intrinsics", "").startswith(size):
            logger.info("the node has the camera intrinsics: %s", diag["intrinsics"])
            return
        node.check_alive("waiting for it to take camera_info")
        time.sleep(0.1)
    logger.warning(
        "the node did not report the %s camera intrinsics within %.0f s; anchors are added "
        "without them (resize + centre crop)",
        size,
        INTRINSICS_TIMEOUT_S,
    )


def render_depth(render: RenderConfig, seed: int, mapping: MappingPass) -> list[Any]:
    """16UC1 depth images (rclpy) of the mapping frames: room ``seed`` rendered again at each
    frame's ground-truth pose with the bag's camera, stamped and framed like the image."""
    from relformer_ros.data.synthetic.raycast import Renderer
    from relformer_ros.data.synthetic.scene import generate_scene
    from relformer_ros.ros import conversions

    renderer = Renderer(generate_scene(seed, render.scene), render.intrinsics(), noise_std=0.0)
    out = []
    for image, pose in tqdm(mapping.frames, desc="render depth", unit="anchor"):
        world_from_cam, _, _ = conversions.pose_stamped_to_matrix(pose)
        _, depth = renderer.render(world_from_cam)
        if depth.shape != (image.height, image.width):
            raise DemoError(
                f"rendered depth is {depth.shape[1]}x{depth.shape[0]}, the mapping image "
                f"{image.width}x{image.height}: the bags were made with other render settings"
            )
        out.append(
            conversions.metres_to_depth(
                depth, image.header.stamp, image.header.frame_id, DEPTH_ENCODING
            )
        )
    return out


def add_anchors(
    client: DemoClient,
    node: LocalizerProcess,
    mapping: MappingPass,
    depths: list[Any] | None = None,
) -> list[int]:
    """Send the mapping frames (with their ``depths``, if given) through add_anchor; the ids of
    the anchors added."""
    from relformer_interfaces.srv import AddAnchor

    ids = []
    desc = "add_anchor" if depths is None else "add_anchor with depth"
    for k, (image, pose) in enumerate(tqdm(mapping.frames, desc=desc, unit="anchor")):
        node.check_alive("anchors were being added")
        request = AddAnchor.Request(image=image, pose=pose)
        if depths is not None:
            request.depth = depths[k]
        response = client.call(client.add_anchor, request)
        if not response.success:
            raise DemoError(f"add_anchor refused a mapping frame: {response.message}")
        ids.append(response.anchor_id)
    return ids


def _clear_anchors(client: DemoClient) -> None:
    from std_srvs.srv import Trigger

    response = client.call(client.clear_anchors, Trigger.Request())
    if not response.success:
        raise DemoError(f"clear_anchors failed: {response.message}")


def _save_anchors(client: DemoClient, path: pathlib.Path) -> None:
    from relformer_interfaces.srv import SaveAnchors

    response = client.call(client.save_anchors, SaveAnchors.Request(path=str(path)))
    if not response.success:
        raise DemoError(f"save_anchors failed: {response.message}")


def _replay_query(
    cfg: DemoConfig, query_bag: pathlib.Path, estimate_bag: pathlib.Path, frames: int, desc: str
):

    from relformer_ros.ros.bag_player import PlayOptions, play_and_record

    options = PlayOptions(
        rate=cfg.rate,
        topics=(layout.IMAGE_TOPIC, layout.CAMERA_INFO_TOPIC),
        wait_for_subscribers_s=10.0,
        delay_s=0.5,  # the node's pose publisher and our recorder finish matching
        record_topic=POSE_TOPIC,
    )
    with tqdm(total=frames, desc=desc, unit="frame") as bar:

        def published(topic: str) -> None:
            if topic == layout.IMAGE_TOPIC:
                bar.update(1)

        return play_and_record(query_bag, options, estimate_bag, on_publish=published)


@dataclasses.dataclass(frozen=True)
class _Pass:
    """What one replay of the query bag through the node left: its poses, reports, counters."""

    name: str
    estimate_bag: pathlib.Path
    num_poses: int
    infos: dict[int, str]
    diagnostics: dict[str, str]
    counters: dict[str, int]
    covariances: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)


COUNTERS = ("received", "dropped", "rejected", "localized", "not_localized")


def _counters(diagnostics: dict[str, str]) -> dict[str, int]:
    return {k: int(diagnostics.get(f"frames_{k}") or 0) for k in COUNTERS}


def _query_pass(
    cfg: DemoConfig,
    client: DemoClient,
    node: LocalizerProcess,
    name: str,
    query_bag: pathlib.Path,
    estimate_bag: pathlib.Path,
    num_query: int,
    before: dict[str, int],
) -> _Pass:
    """Replay the query bag through the node, recording /pose and localization_info, then wait
    for the node's next diagnostics; ``before``: its frame counters before the replay."""
    logger.info(
        "replaying the query pass (%s): %d frames at %.0f Hz x %.2g, recording %s and %s",
        name,
        num_query,
        cfg.render.trajectory.fps,
        cfg.rate,
        POSE_TOPIC,
        INFO_TOPIC,
    )
    client.take_infos()  # a late report of an earlier pass is not this one's
    client.take_covariances()
    replay, num_poses = _replay_query(cfg, query_bag, estimate_bag, num_query, f"replay ({name})")
    replay_end = time.monotonic()
    diagnostics = None
    while diagnostics is None and time.monotonic() < replay_end + DIAGNOSTICS_WAIT_S:
        time.sleep(0.05)
        diagnostics = client.diagnostics(newer_than=replay_end)
    diagnostics = diagnostics or client.diagnostics() or {}
    logger.info(
        "replayed %d messages in %.1f s; %d poses recorded", replay.total, replay.wall_s, num_poses
    )
    node.check_alive(f"the query pass ({name}) was replayed")
    counters = {k: v - before.get(k, 0) for k, v in _counters(diagnostics).items()}
    infos, covariances = client.take_infos(), client.take_covariances()
    return _Pass(name, estimate_bag, num_poses, infos, diagnostics, counters, covariances)


def method_counts(infos: dict[int, str], stamps_ns: np.ndarray) -> dict[str, int]:
    """Query frames per ``METHOD_ROWS`` entry, from the node's reports keyed by image stamp."""
    counts = Counter(
        "not processed" if int(s) not in infos else (infos[int(s)] or "not localized")
        for s in stamps_ns
    )
    return {m: counts.get(m, 0) for m in METHOD_ROWS}


def _score_pass(
    p: _Pass, out_dir: pathlib.Path, query_bag: pathlib.Path, query_stamps: np.ndarray
) -> tuple[EvalReport, Scored]:
    evaluation = evaluate_bag(
        p.estimate_bag,
        out_dir,
        ground_truth_bag=query_bag,
        estimate_topic=POSE_TOPIC,
        covariances=p.covariances,
        methods=p.infos,
    )
    methods = method_counts(p.infos, query_stamps)
    scored = Scored(
        p.name,
        evaluation.metrics,
        evaluation.estimate_tum,
        methods,
        p.counters,
        evaluation.uncertainty,
    )
    return evaluation, scored


def _score_baseline(
    cfg: DemoConfig,
    model_path: pathlib.Path,
    anchor_file: pathlib.Path,
    query_bag: pathlib.Path,
    estimate: Trajectory,
    ground_truth: Trajectory,
    run_dir: pathlib.Path,
) -> Scored:
    """The nearest-anchor baseline on the frames the node localized, with the node's anchors."""
    from relformer_ros.bags.baseline import retrieval_baseline
    from relformer_ros.bags.tum import write_tum
    from relformer_ros.localizer.localizer import Localizer, LocalizerConfig

    # one thread: on a CPU shared with other work, two torch threads are several times slower
    localizer = Localizer.from_checkpoint(model_path, LocalizerConfig(top_k=cfg.top_k, threads=1))
    localizer.load(anchor_file)
    retrieved = retrieval_baseline(localizer, query_bag, estimate.stamps_ns, progress=True)
    _, metrics = evaluate_trajectories(retrieved, ground_truth)
    tum = write_tum(retrieved, run_dir / "nearest_anchor.tum")
    return Scored("nearest anchor (pose of the top retrieved anchor)", metrics, tum)


def run_demo(cfg: DemoConfig) -> DemoReport:
    """Run the whole demo (module docstring); raises ``DemoError`` or ``NodeProcessError``.

    The stages: render the room as bags -> start the node -> add the mapping pass's anchors ->
    replay the query pass (and, with depth, again) -> stop the node with SIGINT -> score.
    """
    seconds: dict[str, float] = {}
    t0 = time.monotonic()
    model_path = pathlib.Path(cfg.model_path or default_model_path()).resolve()
    if not model_path.is_file():
        raise DemoError(f"no model at {model_path} (the shipped one or --model)")
    scene = render_scene_bags(cfg)
    seconds["scene"] = time.monotonic() - t0
    run = _RunFiles.fresh(pathlib.Path(cfg.out) / "run")
    # the demo's own process publishes the images: it carries the large-images profile
    env = large_images_env(private_ros_env(cfg.domain_id, log_dir=run.dir / "ros_log"))
    with ros_graph(env):
        node = _start_node(cfg, model_path, run, env)
        anchor_ids, passes, exit_code = _drive_node(cfg, scene, run, node, seconds)
    _check_node_result(node, exit_code, passes, scene.num_query, run.node_log)
    t = time.monotonic()
    evaluation, rows = _score_passes(cfg, model_path, scene, run, passes)
    seconds["scoring"] = time.monotonic() - t
    seconds["total"] = time.monotonic() - t0
    return DemoReport(
        config=cfg,
        model_path=model_path,
        mapping_bag=scene.bags.mapping,
        query_bag=scene.bags.query,
        reused_bags=scene.bags.reused,
        num_anchors=len(anchor_ids),
        num_query_frames=scene.num_query,
        evaluation=evaluation,
        rows=tuple(rows),
        diagnostics=passes[0].diagnostics,
        node_exit_code=exit_code,
        node_log=run.node_log,
        anchor_file=run.anchor_file,
        seconds=seconds,
    )


@dataclasses.dataclass(frozen=True)
class _Scene:
    """The room's bags and its query pass."""

    bags: SyntheticBags
    query_segments: list
    num_query: int


def render_scene_bags(cfg: DemoConfig) -> _Scene:
    """1. The room as a mapping and a query bag (rendered once, then reused from the cache)."""
    if any(cfg.seed in seen for seen in SEEN_SEEDS):
        logger.warning("seed %d is a training/validation scene: the room is not unseen", cfg.seed)
    r = cfg.render
    total = r.num_sequences * r.frames_per_sequence
    scene_dir = pathlib.Path(cfg.out) / f"scene-{cfg.seed}"
    logger.info(
        "scene: synthetic room %d, %dx%d, %d mapping + %d query sequence(s) of %d frames, in %s",
        cfg.seed, r.width, r.height, r.num_sequences - r.test_sequences, r.test_sequences,
        r.frames_per_sequence, scene_dir,
    )  # fmt: skip
    # stamps at the rate the trajectory was sampled, so the replay moves the camera at its speed
    options = ConvertOptions(rate_hz=r.trajectory.fps, progress=True)
    bar = tqdm(total=total, desc="render", unit="frame", delay=0.5)

    def rendered() -> None:
        bar.update(1)
        if bar.n >= total:
            bar.close()  # before the bag writer's own bars

    try:
        bags = cached_synthetic_bags(r, cfg.seed, scene_dir, options, on_frame=rendered)
    finally:
        bar.close()
    segments = [s for s in read_segments(bags.query) if s.role == "query"]
    return _Scene(bags, segments, sum(s.count for s in segments))


@dataclasses.dataclass(frozen=True)
class _RunFiles:
    """What one run writes, under ``data_cache/demo/run/``."""

    dir: pathlib.Path

    @classmethod
    def fresh(cls, path: pathlib.Path) -> _RunFiles:
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return cls(path)

    @property
    def anchor_file(self) -> pathlib.Path:
        return self.dir / "anchors.pt"

    @property
    def estimate_bag(self) -> pathlib.Path:
        return self.dir / "estimate_bag"

    @property
    def node_log(self) -> pathlib.Path:
        return self.dir / "node.log"


def _start_node(cfg: DemoConfig, model_path: pathlib.Path, run: _RunFiles, env) -> LocalizerProcess:
    """2. ``relformer_localizer`` as a process of its own, with the demo's parameters."""
    params = {
        "model_path": str(model_path),
        "threads": cfg.threads,
        "top_k": cfg.top_k,
        "map_frame": layout.MAP_FRAME,
        "camera_frame": layout.CAMERA_FRAME,
        # replayed frames carry their recording's stamps, not the node clock's time
        "max_image_age_s": 0.0,
        "max_future_s": 0.0,
        # save_anchors requests may name files of this folder only
        "anchor_directory": str(run.dir),
    }
    remaps = {"image": layout.IMAGE_TOPIC, "camera_info": layout.CAMERA_INFO_TOPIC}
    logger.info(
        "starting relformer_localizer (ROS_DOMAIN_ID=%s, localhost only; log %s)",
        env["ROS_DOMAIN_ID"],
        run.node_log,
    )
    return LocalizerProcess(params, remaps, env, run.node_log)


def _drive_node(cfg: DemoConfig, scene: _Scene, run: _RunFiles, node, seconds):
    """Wait for the node, 3. add the anchors, 4. replay the query pass (5. with depth anchors
    too), 6. stop the node with SIGINT: (anchor ids, passes, its exit code). The node is stopped
    whatever fails."""
    client = None
    try:
        t = time.monotonic()
        client = DemoClient(layout.CAMERA_INFO_TOPIC)
        node.wait_for(client.services_ready, cfg.start_timeout_s, "waiting for the node's services")
        seconds["node start"] = time.monotonic() - t
        logger.info("the node is up after %.1f s (pid %d)", seconds["node start"], node.pid)
        t = time.monotonic()
        mapping, anchor_ids = _mapping_anchors(cfg, scene, client, node, run)
        seconds["anchors"] = time.monotonic() - t
        t = time.monotonic()
        first = _query_pass(
            cfg, client, node, NODE_ROW, scene.bags.query, run.estimate_bag, scene.num_query, {}
        )
        passes = [first]
        seconds["replay"] = time.monotonic() - t
        if cfg.depth_pass:
            passes.append(_depth_pass(cfg, scene, client, node, run, mapping, first, seconds))
    except BaseException:
        if client is not None:
            client.close()
        with contextlib.suppress(NodeProcessError):
            node.stop()
        raise
    client.close()
    logger.info("stopping the node with SIGINT")
    return anchor_ids, passes, node.stop()


def _mapping_anchors(cfg, scene: _Scene, client, node, run: _RunFiles):
    """3. Every ``anchor_every``-th mapping frame through ``add_anchor``, then saved: (the
    mapping pass, the anchor ids)."""
    mapping = read_mapping_pass(scene.bags.mapping, cfg.anchor_every)
    if not mapping.frames:
        raise DemoError(f"{scene.bags.mapping}: no mapping frame with a ground-truth pose")
    send_camera_info(client, node, mapping)
    logger.info(
        "adding %d anchors (1 in %d mapping frames) through add_anchor",
        len(mapping.frames),
        cfg.anchor_every,
    )
    anchor_ids = add_anchors(client, node, mapping)
    _save_anchors(client, run.anchor_file)
    return mapping, anchor_ids


def _depth_pass(cfg, scene: _Scene, client, node, run: _RunFiles, mapping, first, seconds):
    """5. ``clear_anchors``, the same anchors with depth images, the query pass again."""
    t = time.monotonic()
    logger.info(
        "depth pass: clear_anchors, then the %d anchors again with depth images "
        "(%s, rendered at their ground-truth poses)",
        len(mapping.frames),
        DEPTH_ENCODING,
    )
    depths = render_depth(cfg.render, cfg.seed, mapping)
    _clear_anchors(client)
    add_anchors(client, node, mapping, depths)
    seconds["depth anchors"] = time.monotonic() - t
    t = time.monotonic()
    bag = run.dir / "estimate_depth_bag"
    before = _counters(first.diagnostics)
    depth = _query_pass(cfg, client, node, DEPTH_ROW, scene.bags.query, bag, scene.num_query,
                        before)  # fmt: skip
    seconds["depth replay"] = time.monotonic() - t
    return depth


def _check_node_result(node, exit_code: int, passes, num_query: int, node_log) -> None:
    """The node must have exited 0 after SIGINT and published poses in every pass."""
    if exit_code != 0:
        raise NodeProcessError(
            f"the node exited with code {exit_code} after SIGINT (expected 0); the end of its "
            f"log ({node_log}):\n{node.log_tail()}"
        )
    for p in passes:
        if p.num_poses == 0:
            raise DemoError(
                f"the node published no pose for the {num_query} query frames ({p.name}; its "
                f"diagnostics: {p.diagnostics or 'none received'}); the end of its log "
                f"({node_log}):\n{node.log_tail()}"
            )


def _score_passes(cfg, model_path, scene: _Scene, run: _RunFiles, passes):
    """7. Each pass's poses and the nearest-anchor baseline against ground truth: (the first
    pass's evaluation, the table rows)."""
    logger.info("scoring the node's poses against ground truth")
    query = scene.bags.query
    truth = read_trajectory(query, layout.GROUND_TRUTH_TOPIC)
    ground_truth = only_segments(truth, scene.query_segments, "query")
    stamps = ground_truth.stamps_ns
    evaluation, node_row = _score_pass(passes[0], run.dir, query, stamps)
    rows = [node_row]
    if len(passes) > 1:
        rows.append(_score_pass(passes[1], run.dir / "depth", query, stamps)[1])
    estimate = read_trajectory(run.estimate_bag, POSE_TOPIC)
    estimate = only_segments(estimate, scene.query_segments, "query")
    logger.info("nearest-anchor baseline: retrieval with the same model and the node's anchors")
    rows.append(
        _score_baseline(cfg, model_path, run.anchor_file, query, estimate, ground_truth, run.dir)
    )
    return evaluation, rows
