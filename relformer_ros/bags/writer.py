"""Write a posed image sequence into a standard rosbag2 bag (mcap or sqlite3) with rosbags."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from relformer_ros.atomic import check_writable, staged_directory
from relformer_ros.bags import layout, messages
from relformer_ros.bags.odometry import TF_STATIC_TOPIC, TF_TOPIC, OdometryDrift
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.lens import Lens, distorted, raw_camera

logger = logging.getLogger(__name__)

STORAGES = ("mcap", "sqlite3")
BAG_VERSION = 9
"""rosbag2 metadata version written: 9 is what ROS 2 Jazzy's rosbag2 writes and reads."""
_INFINITE = (9223372036, 854775807)  # rosbag2's spelling of an infinite QoS duration


@dataclasses.dataclass(frozen=True)
class SequenceSource:
    """One sequence to write: ``frames`` yields ((H, W, 3) uint8 RGB, (4, 4) world_from_cam)."""

    name: str
    role: str
    frames: Iterable[tuple[np.ndarray, np.ndarray]]
    count: int | None = None


@dataclasses.dataclass(frozen=True)
class BagTopics:
    """Topic names and frame ids of a written bag (defaults: the documented layout)."""

    image: str = layout.IMAGE_TOPIC
    camera_info: str = layout.CAMERA_INFO_TOPIC
    ground_truth: str = layout.GROUND_TRUTH_TOPIC
    map_frame: str = layout.MAP_FRAME
    camera_frame: str = layout.CAMERA_FRAME


def offered_qos(depth: int = 10, latched: bool = False) -> list:
    """Reliable, keep-last, volatile (or transient local when ``latched``, as /tf_static): what a
    replay should offer (best-effort readers accept it)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    forever = QosTime(*_INFINITE)
    return [
        Qos(
            QosHistory.KEEP_LAST,
            depth,
            QosReliability.RELIABLE,
            QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
            forever,
            forever,
            QosLiveliness.AUTOMATIC,
            forever,
            False,
        )
    ]


def write_posed_bag(
    path: str | pathlib.Path,
    sequences: Sequence[SequenceSource],
    intrinsics: Intrinsics,
    *,
    storage: str = "mcap",
    start_ns: int = layout.DEFAULT_START_NS,
    rate_hz: float = layout.RATE_HZ,
    gap_s: float = 1.0,
    topics: BagTopics = BagTopics(),
    progress: bool = False,
    odometry: OdometryDrift | None = None,
    lens: Lens | None = None,
) -> list[layout.Segment]:
    """Write ``sequences`` one after another into a new bag at ``path``.

    ``lens``: the frames are renders of ``intrinsics``; write instead the raw images a camera
    with this lens takes of the same views (``data.synthetic.lens``: the raw camera whose view
    the renders cover) and its calibration (K, model, D) in camera_info.

    ``odometry``: also write ``odom -> base_link`` on /tf at each frame's stamp (before its
    image; the true pose seen through ``odometry``'s drift, from the first frame) and the
    camera extrinsic ``base_link -> camera`` once on /tf_static (transient local).

    Each frame becomes an image, a camera info and a ground-truth pose with the same header stamp
    (also used as the bag's receive time); frames are ``1 / rate_hz`` apart, sequences ``gap_s``
    apart. The bag metadata's ``custom_data`` records each sequence's time range and role.

    Returns:
        The written segments, in order.

    Raises:
        ValueError: unknown storage or role, an image of the wrong size or dtype, a bad pose.
        FileExistsError: ``path`` exists already.

    The bag is written into a hidden sibling folder and renamed to ``path`` when complete: an
    error or a kill mid-way never leaves a partial bag that reads as a whole one.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    for source in sequences:
        layout.Segment(source.name, source.role, 0, 0, 0)  # validates the role up front
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with staged_directory(path) as stage:
        writer = Writer(stage, version=BAG_VERSION, storage_plugin=plugin)
        segments = _write_frames(
            writer,
            sequences,
            intrinsics,
            topics,
            rate_hz,
            start_ns,
            gap_s,
            progress,
            odometry,
            lens,
        )
    logger.info("wrote %s (%s, %d frames)", path, storage, sum(s.count for s in segments))
    return segments


def _write_frames(
    writer: Any,
    sequences: Sequence[SequenceSource],
    intrinsics: Intrinsics,
    topics: BagTopics,
    rate_hz: float,
    start_ns: int,
    gap_s: float,
    progress: bool,
    odometry: OdometryDrift | None = None,
    lens: Lens | None = None,
) -> list[layout.Segment]:
    """The frames of ``sequences`` into an open-able rosbags ``writer``; returns the segments."""
    from tqdm import tqdm

    camera = intrinsics if lens is None else raw_camera(intrinsics, lens)

    segments: list[layout.Segment] = []
    writer.open()
    try:
        ts = messages.typestore()
        qos = offered_qos()
        conn_image = writer.add_connection(
            topics.image, messages.IMAGE, typestore=ts, offered_qos_profiles=qos
        )
        conn_info = writer.add_connection(
            topics.camera_info, messages.CAMERA_INFO, typestore=ts, offered_qos_profiles=qos
        )
        conn_pose = writer.add_connection(
            topics.ground_truth, messages.POSE_STAMPED, typestore=ts, offered_qos_profiles=qos
        )
        odom = None if odometry is None else _OdometryWriter(writer, odometry, topics, start_ns)
        period_ns = 1e9 / rate_hz
        next_start = int(start_ns)
        for source in sequences:
            first = last = None
            count = 0
            frames = tqdm(
                source.frames,
                total=source.count,
                desc=f"bag {source.name}",
                unit="frame",
                disable=not progress,
            )
            for count, (rgb, world_from_cam) in enumerate(frames, start=1):
                stamp = int(next_start + round((count - 1) * period_ns))
                _check_size(rgb, intrinsics, source.name, count - 1)
                if lens is not None:
                    rgb = distorted(rgb, intrinsics, camera, lens)
                image = messages.image_message(rgb, stamp, topics.camera_frame)
                info = messages.camera_info_message(camera, stamp, topics.camera_frame, lens)
                pose = messages.pose_message(world_from_cam, stamp, topics.map_frame)
                if odom is not None:
                    odom.write(stamp, world_from_cam)
                writer.write(conn_image, stamp, messages.serialize(image))
                writer.write(conn_info, stamp, messages.serialize(info))
                writer.write(conn_pose, stamp, messages.serialize(pose))
                first = stamp if first is None else first
                last = stamp
            if first is None:
                raise ValueError(f"sequence {source.name!r} has no frames")
            segments.append(layout.Segment(source.name, source.role, first, last, count))
            next_start = last + round(period_ns) + round(gap_s * 1e9)
        writer.set_custom_data(layout.SEGMENTS_KEY, layout.segments_to_json(segments))
    finally:
        writer.close()  # on an error the staged folder is removed after this
    return segments


class _OdometryWriter:
    """/tf and /tf_static connections of a bag being written, and their messages."""

    def __init__(
        self, writer: Any, odometry: OdometryDrift, topics: BagTopics, start_ns: int
    ) -> None:
        ts = messages.typestore()
        self._writer, self._odometry, self._start_ns = writer, odometry, int(start_ns)
        self._tf = writer.add_connection(
            TF_TOPIC, messages.TF_MESSAGE, typestore=ts, offered_qos_profiles=offered_qos(100)
        )
        static = writer.add_connection(
            TF_STATIC_TOPIC,
            messages.TF_MESSAGE,
            typestore=ts,
            offered_qos_profiles=offered_qos(1, latched=True),
        )
        extrinsic = messages.tf_message(
            odometry.base_frame, topics.camera_frame, start_ns, odometry.base_from_cam
        )
        writer.write(static, int(start_ns), messages.serialize(extrinsic))

    def write(self, stamp_ns: int, map_from_cam: np.ndarray) -> None:
        o = self._odometry
        odom_from_base = o.odom_from_base(map_from_cam, (stamp_ns - self._start_ns) / 1e9)
        msg = messages.tf_message(o.odom_frame, o.base_frame, stamp_ns, odom_from_base)
        self._writer.write(self._tf, stamp_ns, messages.serialize(msg))


def _check_size(rgb: np.ndarray, intrinsics: Intrinsics, name: str, index: int) -> None:
    shape = np.shape(rgb)
    if len(shape) != 3 or shape[:2] != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"{name} frame {index}: image shape {shape} does not match the camera "
            f"{intrinsics.width}x{intrinsics.height}"
        )


def write_raw_messages(
    path: str | pathlib.Path,
    topic: str,
    msgtype: str,
    records: Iterable[tuple[int, bytes]],
    storage: str = "mcap",
    custom_data: dict[str, str] | None = None,
) -> int:
    """Write (receive_ns, CDR bytes) records of one topic into a new bag (its metadata's
    ``custom_data`` too); returns the count."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    count = 0
    with (
        staged_directory(path) as stage,
        Writer(stage, version=BAG_VERSION, storage_plugin=plugin) as bag,
    ):
        conn = bag.add_connection(
            topic, msgtype, typestore=messages.typestore(), offered_qos_profiles=offered_qos()
        )
        for receive_ns, raw in sorted(records, key=lambda r: r[0]):
            bag.write(conn, int(receive_ns), raw)
            count += 1
        for key, value in (custom_data or {}).items():
            bag.set_custom_data(key, value)
    return count


def check_can_create(bag: pathlib.Path) -> None:
    """FileExistsError when ``bag`` exists; OSError unless its nearest existing folder takes a
    new entry (the bag's own folders are made when it is written)."""
    if bag.exists():
        raise FileExistsError(f"{bag} exists already")
    if (bag.parent / "metadata.yaml").exists():
        raise FileExistsError(f"{bag.parent} is a bag: its folder holds no other bags")
    folder = bag.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        check_writable(folder / bag.name)
    except OSError as exc:  # named by the bag, not by the probe's temporary file
        raise OSError(f"{bag} cannot be written ({exc.strerror or exc} in {folder})") from None
