"""A stamped camera trajectory and reading one from a bag's pose topic."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import pathlib
import sqlite3
import struct
from collections.abc import Iterator
from typing import Any

import numpy as np
from rosbags.serde import SerdeError

from relformer_ros.bags import layout, messages

try:  # rosbags reads sqlite3 storage through apsw where it is installed
    from apsw import Error as _ApswError
except ImportError:  # pragma: no cover
    _ApswError = sqlite3.DatabaseError

STORAGE_ERRORS = (
    OverflowError,
    MemoryError,
    struct.error,
    UnicodeDecodeError,
    sqlite3.DatabaseError,
    _ApswError,
    SerdeError,  # a message's bytes damaged (its CDR header)
)
"""What the storage plugins raise on damaged data (beside rosbags' ReaderError)."""

logger = logging.getLogger(__name__)


@contextlib.contextmanager
def bag_reader(bag: str | pathlib.Path) -> Iterator[Any]:
    """``open_reader(bag)`` for the block, closed after it."""
    reader = open_reader(bag)
    try:
        yield reader
    finally:
        reader.close()


def open_reader(bag: str | pathlib.Path) -> Any:
    """An opened rosbag2 ``Reader`` of ``bag`` (its folder, or one storage file; the caller
    closes it). ValueError naming the bag and the problem when it cannot be opened (no
    metadata.yaml, a ROS 1 bag, damaged storage) instead of the storage plugin's own;
    FileNotFoundError when there is no such path."""
    from rosbags.rosbag2 import Reader, ReaderError  # the storage plugins: on first use

    path = pathlib.Path(bag)
    if path.is_file() and path.suffix == ".bag":
        raise ValueError(
            f"{bag}: a ROS 1 bag; convert it to rosbag2 first (rosbags-convert --src {bag} "
            "--dst FOLDER)"
        )
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise ValueError(
            f"{bag}: not a rosbag2 bag: no metadata.yaml in it (a bag is a folder with one; "
            "or give its storage file, .mcap or .db3)"
        )
    if not path.exists():
        raise FileNotFoundError(f"{bag}: no such bag")
    try:
        reader = Reader(path)
    except ReaderError as exc:
        raise ValueError(f"{bag}: not a readable rosbag2 bag ({exc})") from exc
    try:
        reader.open()
    except (ReaderError, *STORAGE_ERRORS) as exc:
        with contextlib.suppress(Exception):  # what opened before the damaged part
            reader.close()
        if isinstance(exc, ReaderError):
            raise ValueError(f"{bag}: not a readable rosbag2 bag ({exc})") from exc
        raise damaged(bag, exc) from exc
    return reader


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """Poses sorted by header stamp.

    Attributes:
        stamps_ns: (N,) int64 header stamps, strictly increasing.
        world_from_cam: (N, 4, 4) float64 camera-to-world poses.
        frame_id: the world frame the poses are expressed in.
        receive_ns: (N,) int64 times the messages were received (a bag's log time), if known;
            ``receive_ns - stamps_ns`` is the latency of a pose published for an image stamp.
    """

    stamps_ns: np.ndarray
    world_from_cam: np.ndarray
    frame_id: str = layout.MAP_FRAME
    receive_ns: np.ndarray | None = None

    def __post_init__(self) -> None:
        stamps = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        poses = np.asarray(self.world_from_cam, dtype=np.float64).reshape(-1, 4, 4)
        if poses.shape[0] != stamps.shape[0]:
            raise ValueError(f"{stamps.shape[0]} stamps but {poses.shape[0]} poses")
        if np.any(np.diff(stamps) <= 0):
            raise ValueError("trajectory stamps must be strictly increasing")
        object.__setattr__(self, "stamps_ns", stamps)
        object.__setattr__(self, "world_from_cam", poses)
        if self.receive_ns is not None:
            receive = np.asarray(self.receive_ns, dtype=np.int64).reshape(-1)
            if receive.shape != stamps.shape:
                raise ValueError(f"{stamps.shape[0]} stamps but {receive.shape[0]} receive times")
            object.__setattr__(self, "receive_ns", receive)

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame."""
        return self.world_from_cam[:, :3, 3]

    @classmethod
    def from_unsorted(
        cls,
        stamps_ns: np.ndarray,
        world_from_cam: np.ndarray,
        frame_id: str = layout.MAP_FRAME,
        receive_ns: np.ndarray | None = None,
    ) -> Trajectory:
        """Sort by stamp; of poses sharing a stamp the first received is kept."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        order = np.argsort(stamps, kind="stable")
        keep = order[np.concatenate([[True], np.diff(stamps[order]) != 0])] if len(order) else order
        poses = np.asarray(world_from_cam, dtype=np.float64).reshape(-1, 4, 4)
        receive = None if receive_ns is None else np.asarray(receive_ns, dtype=np.int64)[keep]
        return cls(stamps[keep], poses[keep], frame_id, receive)

    @classmethod
    def read_from(
        cls,
        source: str,
        stamps_ns: np.ndarray,
        world_from_cam: np.ndarray,
        frame_id: str = layout.MAP_FRAME,
        receive_ns: np.ndarray | None = None,
    ) -> Trajectory:
        """``from_unsorted``, warning (naming ``source``) when poses repeat a stamp."""
        trajectory = cls.from_unsorted(stamps_ns, world_from_cam, frame_id, receive_ns)
        repeats = len(np.asarray(stamps_ns).reshape(-1)) - len(trajectory)
        if repeats:
            logger.warning(
                "%s: %d pose(s) repeat an earlier header stamp; the first of each is kept",
                source,
                repeats,
            )
        return trajectory


def iter_messages(
    bag: str | pathlib.Path, topics: tuple[str, ...] = ()
) -> Iterator[tuple[str, str, int, object]]:
    """(topic, msgtype, receive_ns, rosbags message) of a bag's ``topics`` (all if empty).

    Raises:
        ValueError: a topic is missing; the storage cannot be read (``damaged``), or it held
            fewer messages of a topic than the bag's metadata lists (after yielding those).
    """
    with bag_reader(bag) as reader:
        conns = [c for c in reader.connections if not topics or c.topic in topics]
        missing = set(topics) - {c.topic for c in conns}
        if missing:
            known = sorted({c.topic for c in reader.connections})
            raise ValueError(f"{bag}: no topic {sorted(missing)}; the bag has {known}")
        if not conns:
            return
        unknown = sorted({c.msgtype for c in conns} - set(messages.typestore().types))
        if unknown:
            raise ValueError(f"{bag}: message types {unknown} are not ROS 2 Jazzy types it reads")
        read = dict.fromkeys((c.id for c in conns), 0)
        try:
            for conn, receive_ns, raw in reader.messages(connections=conns):
                read[conn.id] += 1
                yield conn.topic, conn.msgtype, receive_ns, messages.deserialize(raw, conn.msgtype)
        except STORAGE_ERRORS as exc:
            raise damaged(bag, exc) from exc
        for conn in conns:
            if read[conn.id] < conn.msgcount:
                raise ValueError(
                    f"{bag}: read {read[conn.id]} of the {conn.msgcount} messages its metadata "
                    f"lists on {conn.topic}: the storage file is damaged or truncated"
                )


def damaged(bag: str | pathlib.Path, exc: BaseException) -> ValueError:
    """The error to raise for a bag whose storage failed to read with ``exc``."""
    return ValueError(f"{bag}: its storage cannot be read ({type(exc).__name__}: {exc})")


def read_trajectory(
    bag: str | pathlib.Path, topic: str, expected_frame: str | None = None
) -> Trajectory:
    """The PoseStamped / PoseWithCovarianceStamped messages on ``topic`` as a ``Trajectory``.

    Raises:
        ValueError: the topic is missing or not a pose type, a pose is invalid, or frame ids
            differ (from each other or from ``expected_frame``).
    """
    stamps, poses, receive, frames = [], [], [], set()
    for _, msgtype, receive_ns, msg in iter_messages(bag, (topic,)):
        if msgtype not in messages.POSE_TYPES:
            raise ValueError(
                f"{bag}: topic {topic} has type {msgtype}, not one of {messages.POSE_TYPES}"
            )
        try:
            pose, frame_id, stamp = messages.pose_from_message(msg)
        except ValueError as exc:
            raise ValueError(f"{bag}: {topic} message at {receive_ns} ns: {exc}") from exc
        stamps.append(stamp)
        poses.append(pose)
        receive.append(receive_ns)
        frames.add(frame_id)
    if len(frames) > 1:
        raise ValueError(f"{bag}: {topic} mixes frame ids {sorted(frames)}")
    frame_id = frames.pop() if frames else (expected_frame or layout.MAP_FRAME)
    if expected_frame is not None and frame_id != expected_frame:
        raise ValueError(f"{bag}: {topic} is in frame {frame_id!r}, expected {expected_frame!r}")
    return Trajectory.read_from(
        f"{bag}: {topic}",
        np.array(stamps, dtype=np.int64),
        np.array(poses).reshape(-1, 4, 4),
        frame_id,
        np.array(receive, dtype=np.int64),
    )


def read_live_record(bag: str | pathlib.Path) -> dict | None:
    """What ``eval --live`` wrote of the replay behind an estimate bag (``LIVE_RECORD_KEY``:
    the bag replayed, whether it ran to its end), or None for any other bag."""
    with bag_reader(bag) as reader:
        custom = getattr(reader.storage.metadata, "custom", None) or {}
    try:
        record = json.loads(custom.get(layout.LIVE_RECORD_KEY) or "null")
    except json.JSONDecodeError:
        return None
    return record if isinstance(record, dict) else None


def read_segments(bag: str | pathlib.Path) -> list[layout.Segment]:
    """The mapping/query segments recorded in a bag's metadata (empty if it has none)."""
    with bag_reader(bag) as reader:
        custom = getattr(reader.storage.metadata, "custom", None) or {}
    try:
        return layout.segments_from_json(custom.get(layout.SEGMENTS_KEY))
    except ValueError as exc:
        raise ValueError(f"{bag}: its metadata.yaml: {exc}") from None
