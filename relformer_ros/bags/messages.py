"""The bag edge: rosbags (CDR) messages <-> numpy images, intrinsics and ``world_from_cam`` poses.

This is the ROS-free twin of ``relformer_ros.ros.conversions`` (rosbags' own message classes,
no rclpy). The conventions both share (stamps, (x, y, z, w) quaternions, the CameraInfo K) are
in ``relformer_ros.data.message_edge``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from relformer_ros.data.image_encodings import ALIASES, FORMATS, pixel_format
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.message_edge import (
    NS_PER_S,
    intrinsics_from_k,
    intrinsics_to_k,
    join_ns,
    pose_from_xyzw,
    pose_to_xyzw,
    split_ns,
)
from relformer_ros.data.sensor_window import SensorWindow
from relformer_ros.data.synthetic.lens import Lens
from relformer_ros.data.undistortion import Undistortion, needs_undistortion, undistortion_of

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_TYPES = (POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED)
TF_MESSAGE = "tf2_msgs/msg/TFMessage"


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """The rosbags ROS 2 Jazzy typestore (built once; it takes a moment)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def serialize(msg: Any) -> bytes:
    """CDR (little endian, as ROS 2 writes it) bytes of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(raw: bytes | memoryview, msgtype: str) -> Any:
    """A rosbags message of type ``msgtype`` (e.g. ``sensor_msgs/msg/Image``) from CDR bytes
    (ValueError for a type this package does not know)."""
    store = typestore()
    if msgtype not in store.types:
        raise ValueError(
            f"unknown message type {msgtype!r}: not a ROS 2 Jazzy type this tool reads"
        )
    return store.deserialize_cdr(raw, msgtype)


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
    """The (H, W, 3) uint8 RGB pixels of an image in any encoding the node reads
    (``relformer_ros.data.image_encodings``; row padding honoured)."""
    fmt = pixel_format(msg.encoding)
    if fmt is None:
        supported = ", ".join([*FORMATS, *ALIASES])
        raise ValueError(f"bag image encoding {msg.encoding!r} is not supported ({supported})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = fmt.bytes_per_pixel * w
    if h == 0 or w == 0 or step < row or len(msg.data) != step * h:
        raise ValueError(
            f"image {w}x{h} {msg.encoding}: step {step} (need >= {row}) and "
            f"{len(msg.data)} data bytes (need step*height = {step * h}) do not fit"
        )
    if fmt.even_width and w % 2:
        raise ValueError(f"image {w}x{h} {msg.encoding}: YUV 4:2:2 needs an even width")
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(h, step)[:, :row]
    return fmt.to_rgb(rows, w, bool(msg.is_bigendian))


def camera_info_message(
    intrinsics: Intrinsics, stamp_ns: int, frame_id: str, lens: Lens | None = None
) -> Any:
    """A ``sensor_msgs/CameraInfo`` of a pinhole camera (``plumb_bob``, D = 0), or with ``lens``
    of a raw camera: K, its ``distortion_model`` and D (P = [K | 0])."""
    types = typestore().types
    k = intrinsics_to_k(intrinsics)
    p = np.zeros((3, 4))
    p[:, :3] = k
    return types[CAMERA_INFO](
        header=header(stamp_ns, frame_id),
        height=intrinsics.height,
        width=intrinsics.width,
        distortion_model="plumb_bob" if lens is None else lens.model,
        d=np.zeros(5) if lens is None else np.asarray(lens.coefficients, np.float64),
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
    """The ``Intrinsics`` of the images a rosbags ``CameraInfo`` describes: K's camera cut to
    the ROI and binned (``data.sensor_window``; distortion is not checked here)."""
    return _windowed(msg, intrinsics_from_k(int(msg.width), int(msg.height), np.asarray(msg.k)))


def camera_from_camera_info_message(
    msg: Any, images: str
) -> tuple[Intrinsics, Undistortion | None]:
    """The pinhole camera of a bag's frames and the undistortion they need first, as the node
    takes them (``images``: ``undistort`` or ``rectified``, ``data.undistortion``'s
    ``distortion_mode``; ROI and binning applied). ValueError for a calibration the node
    would refuse."""
    k = intrinsics_from_camera_info_message(msg)
    if images == "rectified":
        p = np.asarray(msg.p, np.float64).reshape(3, 4)
        if not np.any(p):
            return k, None
        return _windowed(msg, intrinsics_from_k(int(msg.width), int(msg.height), p[:, :3])), None
    d = np.asarray(msg.d, np.float64)
    if not needs_undistortion(msg.distortion_model, d):
        return k, None
    undistortion = undistortion_of(k, msg.distortion_model, tuple(d.tolist()))
    return undistortion.target, undistortion


def _windowed(msg: Any, full: Intrinsics) -> Intrinsics:
    window = SensorWindow.of(msg)
    return full if window is None else window.apply(full)


def starts_with_header(msgtype: str) -> bool:
    """Whether messages of ``msgtype`` begin with a ``std_msgs/Header`` (images, camera_info,
    stamped poses), so that ``header_stamp_ns_of_cdr`` reads their stamp."""
    fields = typestore().fielddefs.get(msgtype)
    return bool(fields and fields[1] and fields[1][0][1][1] == "std_msgs/msg/Header")


def header_stamp_ns_of_cdr(raw: bytes | memoryview) -> int | None:
    """The header stamp (ns) of a CDR message that begins with a ``std_msgs/Header``, read
    from its bytes without deserialising it (None for a buffer too short or of another
    encapsulation than plain CDR)."""
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    order = "little" if raw[1] == 1 else "big"
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nanosec = int.from_bytes(raw[8:12], order)
    if sec < 0 or nanosec >= NS_PER_S:
        return None
    return sec * NS_PER_S + nanosec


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
