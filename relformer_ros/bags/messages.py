"""The bag edge: rosbags (CDR) messages <-> numpy images, intrinsics and ``world_from_cam`` poses.

This is the ROS-free twin of ``relformer_ros.ros.conversions`` (rosbags' own message classes,
no rclpy). geometry_msgs quaternions are (x, y, z, w); inside the package they are (w, x, y, z):
the reordering happens in ``pose_from_xyzw`` / ``pose_to_xyzw`` here and nowhere else on the bag
side. A quaternion whose norm is within ``QUAT_NORM_TOL`` of 1 is normalised (float32 and printed
values are never exactly unit); anything further off is rejected, never silently repaired.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from relformer_ros.bags.camera import intrinsics_from_k, intrinsics_to_k
from relformer_ros.data.intrinsics import Intrinsics

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_TYPES = (POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED)
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

QUAT_NORM_TOL = 1e-3
"""Largest accepted | ||q|| - 1 | of an incoming quaternion."""

ROTATION_TOL = 1e-4
"""Largest accepted entry of |R^T R - I| of an outgoing pose (float32 model outputs pass)."""

NS_PER_S = 1_000_000_000


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """The rosbags ROS 2 Jazzy typestore (built once; it takes a moment)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def serialize(msg: Any) -> bytes:
    """CDR (little endian, as ROS 2 writes it) bytes of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(raw: bytes | memoryview, msgtype: str) -> Any:
    """A rosbags message of type ``msgtype`` (e.g. ``sensor_msgs/msg/Image``) from CDR bytes."""
    return typestore().deserialize_cdr(raw, msgtype)


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of an int nanosecond stamp, as ``builtin_interfaces/Time`` stores it."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f"stamp must be non-negative, got {stamp_ns} ns")
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    if sec >= 2**31:
        raise ValueError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)")
    return sec, nanosec


def join_ns(sec: int, nanosec: int) -> int:
    """Int nanoseconds of a ``builtin_interfaces/Time`` (sec, nanosec)."""
    if not 0 <= nanosec < NS_PER_S:
        raise ValueError(f"nanosec must be in [0, 1e9), got {nanosec}")
    return int(sec) * NS_PER_S + int(nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/Header``."""
    types = typestore().types
    sec, nanosec = split_ns(stamp_ns)
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def stamp_ns_of(msg: Any) -> int:
    """The header stamp of any stamped message, in int nanoseconds."""
    return join_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def image_message(rgb: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    """An ``rgb8`` ``sensor_msgs/Image`` of an (H, W, 3) uint8 array (no row padding)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or 0 in rgb.shape:
        raise ValueError(f"image must be non-empty (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    return typestore().types[IMAGE](
        header=header(stamp_ns, frame_id),
        height=h,
        width=w,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * w,
        data=np.ascontiguousarray(rgb).reshape(-1),
    )


def rgb_from_image_message(msg: Any) -> np.ndarray:
    """The (H, W, 3) uint8 pixels of an ``rgb8`` or ``bgr8`` image (row padding honoured)."""
    if msg.encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"bag images must be rgb8 or bgr8, got encoding {msg.encoding!r}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0 or step < 3 * w or len(msg.data) != step * h:
        raise ValueError(
            f"image {w}x{h} {msg.encoding}: step {step} (need >= {3 * w}) and "
            f"{len(msg.data)} data bytes (need step*height = {step * h}) do not fit"
        )
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(h, step)[:, : 3 * w]
    rgb = rows.reshape(h, w, 3)
    return (rgb[..., ::-1] if msg.encoding == "bgr8" else rgb).copy()


def camera_info_message(intrinsics: Intrinsics, stamp_ns: int, frame_id: str) -> Any:
    """A ``sensor_msgs/CameraInfo`` of a distortion-free pinhole camera (``plumb_bob``, D = 0)."""
    types = typestore().types
    k = intrinsics_to_k(intrinsics)
    p = np.zeros((3, 4))
    p[:, :3] = k
    return types[CAMERA_INFO](
        header=header(stamp_ns, frame_id),
        height=intrinsics.height,
        width=intrinsics.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=p.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def intrinsics_from_camera_info_message(msg: Any) -> Intrinsics:
    """The ``Intrinsics`` of a rosbags ``CameraInfo`` (distortion is not checked here)."""
    return intrinsics_from_k(int(msg.width), int(msg.height), np.asarray(msg.k))


def pose_from_xyzw(position: Any, quat_xyzw: Any) -> np.ndarray:
    """(4, 4) ``world_from_cam`` from a position and a geometry_msgs (x, y, z, w) quaternion.

    Raises:
        ValueError: non-finite values or a quaternion norm further than ``QUAT_NORM_TOL`` from 1.
    """
    from relformer_ros.geometry import poses

    t = np.asarray(position, dtype=np.float64).reshape(3)
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"position is not finite: {t.tolist()}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"orientation is not finite: (x, y, z, w) = {q.tolist()}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ValueError(
            f"orientation is not a unit quaternion: (x, y, z, w) = {q.tolist()} has norm "
            f"{norm:.6g} (tolerance {QUAT_NORM_TOL})"
        )
    q_wxyz = np.array([q[3], q[0], q[1], q[2]]) / norm
    return np.asarray(poses.pose_from_quat_translation(q_wxyz, t), dtype=np.float64)


def pose_to_xyzw(world_from_cam: Any) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), geometry_msgs quaternion (x, y, z, w) with w >= 0) of a (4, 4) pose.

    Raises:
        ValueError: not (4, 4), not finite, or a rotation block that is not a rotation.
    """
    from relformer_ros.geometry import poses

    pose = poses.check_rigid(world_from_cam, "world_from_cam", atol=ROTATION_TOL)
    q_wxyz, t = poses.pose_to_quat_translation(pose)
    q_wxyz = np.asarray(q_wxyz, dtype=np.float64)
    return np.asarray(t, dtype=np.float64), np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def pose_message(world_from_cam: Any, stamp_ns: int, frame_id: str) -> Any:
    """A ``geometry_msgs/PoseStamped`` of a (4, 4) ``world_from_cam`` in ``frame_id``."""
    types = typestore().types
    t, q = pose_to_xyzw(world_from_cam)
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
        orientation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return types[POSE_STAMPED](header=header(stamp_ns, frame_id), pose=pose)


def tf_message(parent: str, child: str, stamp_ns: int, parent_from_child: Any) -> Any:
    """A ``tf2_msgs/TFMessage`` with one transform (a (4, 4) pose of ``child`` in ``parent``)."""
    types = typestore().types
    t, q = pose_to_xyzw(parent_from_child)
    transform = types["geometry_msgs/msg/Transform"](
        translation=types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
        rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    stamped = types["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_ns, parent), child_frame_id=child, transform=transform
    )
    return types[TF_MESSAGE](transforms=[stamped])


def transform_from_message(stamped: Any) -> np.ndarray:
    """(4, 4) parent_from_child of a ``geometry_msgs/TransformStamped`` (validated)."""
    t, q = stamped.transform.translation, stamped.transform.rotation
    return pose_from_xyzw((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


def pose_from_message(msg: Any) -> tuple[np.ndarray, str, int]:
    """(world_from_cam (4, 4), frame_id, stamp_ns) of a PoseStamped or PoseWithCovarianceStamped."""
    pose = msg.pose.pose if msg.__msgtype__ == POSE_WITH_COVARIANCE_STAMPED else msg.pose
    p, o = pose.position, pose.orientation
    world_from_cam = pose_from_xyzw((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
    return world_from_cam, msg.header.frame_id, stamp_ns_of(msg)
