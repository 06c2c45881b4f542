"""The demo's passes over the node: anchors from the mapping bag, the query bag replayed."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from relformer_ros.bags import layout
from relformer_ros.bags.trajectory import bag_reader
from relformer_ros.data.synthetic.generate import RenderConfig
from relformer_ros.ros.demo.client import DemoClient
from relformer_ros.ros.demo.config import (
    DEPTH_ENCODING,
    DIAGNOSTICS_WAIT_S,
    INFO_TOPIC,
    INTRINSICS_TIMEOUT_S,
    POSE_TOPIC,
    DemoConfig,
    DemoError,
)
from relformer_ros.ros.localizer_process import (
    LocalizerProcess,
)

logger = logging.getLogger(__name__)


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
    from sensor_msgs.msg import CameraInfo, Image

    from relformer_ros.ros.conversions import time_to_ns

    with bag_reader(bag) as reader:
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


def clear_anchors(client: DemoClient) -> None:
    from std_srvs.srv import Trigger

    response = client.call(client.clear_anchors, Trigger.Request())
    if not response.success:
        raise DemoError(f"clear_anchors failed: {response.message}")


def save_anchors(client: DemoClient, path: pathlib.Path) -> None:
    from relformer_interfaces.srv import SaveAnchors

    response = client.call(client.save_anchors, SaveAnchors.Request(path=str(path)))
    if not response.success:
        raise DemoError(f"save_anchors failed: {response.message}")


def replay_query(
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
class QueryPass:
    """What one replay of the query bag through the node left: its poses, reports, counters."""

    name: str
    estimate_bag: pathlib.Path
    num_poses: int
    infos: dict[int, str]
    diagnostics: dict[str, str]
    counters: dict[str, int]
    covariances: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)


COUNTERS = ("received", "dropped", "rejected", "localized", "not_localized")


def diagnostic_counters(diagnostics: dict[str, str]) -> dict[str, int]:
    return {k: int(diagnostics.get(f"frames_{k}") or 0) for k in COUNTERS}


def query_pass(
    cfg: DemoConfig,
    client: DemoClient,
    node: LocalizerProcess,
    name: str,
    query_bag: pathlib.Path,
    estimate_bag: pathlib.Path,
    num_query: int,
    before: dict[str, int],
) -> QueryPass:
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
    replay, num_poses = replay_query(cfg, query_bag, estimate_bag, num_query, f"replay ({name})")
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
    counters = {k: v - before.get(k, 0) for k, v in diagnostic_counters(diagnostics).items()}
    infos, covariances = client.take_infos(), client.take_covariances()
    return QueryPass(name, estimate_bag, num_poses, infos, diagnostics, counters, covariances)
