"""ROS message <-> numpy conversions at the node's edge: images, camera info, poses, stamps.

No node logic and no rclpy here, only message types. Conventions:

* Images come out as (H, W, 3) uint8 RGB. ``mono16`` (and ``16UC1``) is scaled to 8 bit over the
  full 16-bit range, ``round(v / 257)``: 65535 -> 255, and a mono8 image stored as ``v * 257``
  comes back exactly. Per-image min/max stretching is deliberately not used (it would change
  brightness from frame to frame). Grey images are replicated to three channels.
* OpenCV-style aliases: ``8UC1`` = mono8, ``8UC3`` = bgr8 (OpenCV's channel order), ``8UC4`` =
  bgra8, ``16UC1`` = mono16.
* Poses are ``world_from_cam`` (camera-to-world, REP 103 optical camera frame). geometry_msgs
  quaternions are (x, y, z, w); the package's are (w, x, y, z). The reorder happens in
  ``relformer_ros.data.message_edge.pose_from_xyzw`` / ``pose_to_xyzw``, shared with the bag tools.
  A quaternion within ``QUAT_NORM_TOL`` (1e-3) of unit norm is normalised; beyond, rejected.
* Depth images (REP 118) come out as (H, W) float32 metres, 0 where there is no reading:
  ``16UC1`` in millimetres (0 = no reading), ``32FC1`` in metres (0, NaN, inf, negative = no
  reading).
* ``CameraInfo`` K has pixel centres on integers; ``Intrinsics`` measures from the pixel corner:
  the half-pixel shift is in ``relformer_ros.data.message_edge``. A camera_info is refused unless
  its principal point lies in the image and both fields of view are within ``FOV_RANGE_DEG``.
* A pixel budget (``max_pixels``, the node's ``max_image_pixels``) is checked before any copy:
  from ``width`` x ``height`` of an ``Image``, from the PNG/JPEG header of a
  ``CompressedImage`` (``relformer_ros.data.compressed_header``) before it is decoded.

Every failure raises ``ConversionError`` (a ``ValueError``) naming the problem.
"""

from __future__ import annotations

import math
import re
from typing import Any

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovariance,
    PoseWithCovarianceStamped,
    Quaternion,
    TransformStamped,
    Vector3,
)
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Header

from relformer_ros.data.compressed_header import ImageHeaderError, read_compressed_header
from relformer_ros.data.image_encodings import (
    ALIASES,
    FORMATS,
    gray_to_rgb,
    mono16_to_mono8,
    pixel_format,
)
from relformer_ros.data.image_io import depth_to_uint16_mm
from relformer_ros.data.intrinsics import MIN_SIDE, Intrinsics, same_view
from relformer_ros.data.message_edge import (
    intrinsics_from_k,
    intrinsics_to_k,
    join_ns,
    pose_from_xyzw,
    pose_to_xyzw,
    split_ns,
)
from relformer_ros.data.sensor_window import SensorWindow
from relformer_ros.data.undistortion import (
    MAX_COEFFICIENTS,
    DistortionError,
    Undistortion,
    needs_undistortion,
    undistortion_of,
)
from relformer_ros.localizer.preprocess import MAX_SIDE

ENCODINGS = tuple(FORMATS) + tuple(ALIASES)
"""Every encoding ``image_to_rgb`` reads (``relformer_ros.data.image_encodings``)."""

DEPTH_ENCODINGS = {"16UC1": ("u2", 1000.0), "32FC1": ("f4", 1.0)}
"""Depth encodings ``depth_to_metres`` reads: (numpy type, units per metre)."""

COV_SYMMETRY_TOL = 1e-9
FOV_RANGE_DEG = (1.0, 179.0)
"""Plausible horizontal and vertical field of view of a camera_info, degrees (inclusive): a
focal length far outside it (fx = 1e9 or 1e-6 px) is a unit or calibration mistake."""


class ConversionError(ValueError):
    """A message could not be converted; the message names what is wrong with it."""


def time_to_ns(stamp: Time) -> int:
    """Int nanoseconds of a ``builtin_interfaces/Time`` (before the epoch is refused)."""
    try:
        ns = join_ns(stamp.sec, stamp.nanosec)
    except ValueError as exc:
        raise ConversionError(f"bad stamp: {exc}") from exc
    if ns < 0:
        raise ConversionError(f"bad stamp: {stamp.sec} s {stamp.nanosec} ns is before the epoch")
    return ns


def ns_to_time(stamp_ns: int) -> Time:
    """A ``builtin_interfaces/Time`` of int nanoseconds."""
    try:
        sec, nanosec = split_ns(stamp_ns)
    except ValueError as exc:
        raise ConversionError(f"bad stamp: {exc}") from exc
    return Time(sec=sec, nanosec=nanosec)


def _as_time(stamp: Time | int) -> Time:
    return stamp if isinstance(stamp, Time) else ns_to_time(int(stamp))


def _header(stamp: Time | int, frame_id: str) -> Header:
    return Header(stamp=_as_time(stamp), frame_id=frame_id)


def check_pixels(width: int, height: int, max_pixels: int | None, what: str) -> None:
    """ConversionError when ``width`` x ``height`` is above ``max_pixels`` (None: no budget)."""
    if max_pixels is not None and width * height > max_pixels:
        raise ConversionError(
            f"{what} {width}x{height} = {width * height} px is above the pixel budget of "
            f"{max_pixels} px (max_image_pixels)"
        )


def _check_size(msg: Image, what: str, max_pixels: int | None) -> None:
    """Zero width or height (naming the field), or above the budget: ConversionError."""
    height, width = int(msg.height), int(msg.width)
    if height == 0 or width == 0:
        zero = {1: "width is", 2: "height is", 3: "width and height are"}[
            (width == 0) + 2 * (height == 0)
        ]
        size = len(msg.data)
        raise ConversionError(
            f"zero-size {what}: {width}x{height} ({msg.encoding}): {zero} 0"
            + (f" but data has {size} bytes" if size else "")
        )
    check_pixels(width, height, max_pixels, what)


def _rows(
    msg: Image, what: str, itemsize: int, channels: int = 1, max_pixels: int | None = None
) -> np.ndarray:
    """The (height, width * channels * itemsize) uint8 rows of ``msg`` without row padding."""
    _check_size(msg, what, max_pixels)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise ConversionError(
            f"{what} step {step} is smaller than one row: {width} px x {channels} ch x "
            f"{itemsize} B = {row_bytes} B ({msg.encoding})"
        )
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size != step * height:
        raise ConversionError(
            f"{what} data has {data.size} bytes, expected step*height = {step}*{height} = "
            f"{step * height} ({width}x{height} {msg.encoding})"
        )
    return data.reshape(height, step)[:, :row_bytes]


def image_to_rgb(msg: Image, max_pixels: int | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of a ``sensor_msgs/Image`` (row padding in ``step`` honoured)
    in any encoding of ``ENCODINGS``: colour and grey in 8 and 16 bits, YUV 4:2:2, Bayer.

    Raises:
        ConversionError: unsupported encoding, zero width or height, more than ``max_pixels``
            pixels (checked before any copy), step smaller than a row, data size not
            ``step * height``, an odd width of YUV 4:2:2.
    """
    fmt = pixel_format(msg.encoding)
    if fmt is None:
        raise ConversionError(
            f"unsupported image encoding {msg.encoding!r}; supported: {', '.join(ENCODINGS)}"
        )
    if fmt.even_width and int(msg.width) % 2:
        raise ConversionError(
            f"image {msg.width}x{msg.height} {msg.encoding}: YUV 4:2:2 needs an even width"
        )
    rows = _rows(msg, "image", fmt.itemsize, fmt.channels, max_pixels)
    return fmt.to_rgb(rows, int(msg.width), bool(msg.is_bigendian))


def rgb_to_image(
    rgb: np.ndarray, stamp: Time | int, frame_id: str, encoding: str = "rgb8"
) -> Image:
    """A ``sensor_msgs/Image`` (no row padding) of an (H, W, 3) uint8 RGB array.

    ``encoding`` is one of rgb8, bgr8, rgba8, bgra8 (alpha 255), mono8 (OpenCV's BT.601 luma)
    or mono16 (the luma times 257, little endian).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ConversionError(f"expected an (H, W, 3) uint8 RGB array, got {rgb.shape} {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ConversionError(f"zero-size image: {rgb.shape[1]}x{rgb.shape[0]}")
    height, width = rgb.shape[:2]
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "bgr8":
        pixels = rgb[:, :, ::-1]
    elif encoding in ("rgba8", "bgra8"):
        alpha = np.full((height, width, 1), 255, dtype=np.uint8)
        pixels = np.concatenate([rgb if encoding == "rgba8" else rgb[:, :, ::-1], alpha], axis=2)
    elif encoding == "mono8":
        pixels = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    elif encoding == "mono16":
        gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        pixels = (gray.astype(np.uint16) * 257).astype("<u2")
    else:
        raise ConversionError(
            f"cannot write image encoding {encoding!r}; use rgb8, bgr8, rgba8, bgra8, mono8, mono16"
        )
    pixels = np.ascontiguousarray(pixels)
    msg = Image()
    msg.header = _header(stamp, frame_id)
    msg.height, msg.width, msg.encoding, msg.is_bigendian = height, width, encoding, 0
    msg.step = pixels.nbytes // height
    msg.data = pixels.tobytes()
    return msg


def is_empty(msg: Image) -> bool:
    """Whether ``msg`` is a default ``sensor_msgs/Image`` (no size, no data): "none given"."""
    return msg.width == 0 and msg.height == 0 and len(msg.data) == 0


def depth_to_metres(
    msg: Image, image_size: tuple[int, int] | None = None, max_pixels: int | None = None
) -> np.ndarray:
    """(H, W) float32 metres of a depth ``sensor_msgs/Image``, 0 where there is no reading.

    Args:
        msg: ``16UC1`` (millimetres) or ``32FC1`` (metres); row padding and byte order honoured.
        image_size: (width, height) of the colour image the depth is aligned with: the depth
            must be its view rescaled (smaller or larger; ``intrinsics.same_view``), not a crop,
            with sides of at least ``MIN_SIDE``.
        max_pixels: the pixel budget (None: none).

    Raises:
        ConversionError: another encoding, zero size, above ``max_pixels``, step smaller than
            a row, data size not ``step * height``, an aspect ratio other than the colour
            image's.
    """
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ConversionError(
            f"unsupported depth encoding {msg.encoding!r}; supported: 16UC1 (millimetres), "
            "32FC1 (metres)"
        )
    kind, per_metre = DEPTH_ENCODINGS[msg.encoding]
    height, width = int(msg.height), int(msg.width)
    rows = _rows(msg, "depth image", int(kind[1]), max_pixels=max_pixels)
    if image_size is not None:
        w, h = image_size
        if min(width, height) < MIN_SIDE:  # as the colour frames (any tiny size is "a view")
            raise ConversionError(
                f"depth image {width}x{height} is too small (sides must be >= {MIN_SIDE} px)"
            )
        if not same_view((width, height), (w, h)):
            raise ConversionError(
                f"depth image is {width}x{height} (aspect {width / height:.3f}), the colour image "
                f"{w}x{h} ({w / h:.3f}): not aligned with it"
            )
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    values = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
    with np.errstate(invalid="ignore"):  # NaN readings are no readings
        metres = values.astype(np.float32) / np.float32(per_metre)
        return np.where(np.isfinite(metres) & (metres > 0), metres, np.float32(0.0))


def metres_to_depth(
    depth_m: np.ndarray, stamp: Time | int, frame_id: str, encoding: str = "16UC1"
) -> Image:
    """A depth ``sensor_msgs/Image`` (no row padding, little endian) of (H, W) metres.

    ``16UC1``: rounded millimetres, 0 for no reading (NaN, <= 0) and beyond 65.534 m;
    ``32FC1``: metres as given.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2 or depth_m.size == 0:
        raise ConversionError(f"expected a non-empty (H, W) depth array, got {depth_m.shape}")
    if encoding == "16UC1":
        pixels = depth_to_uint16_mm(depth_m).astype("<u2")
    elif encoding == "32FC1":
        pixels = depth_m.astype("<f4")
    else:
        raise ConversionError(f"cannot write depth encoding {encoding!r}; use 16UC1 or 32FC1")
    msg = Image()
    msg.header = _header(stamp, frame_id)
    msg.height, msg.width = depth_m.shape
    msg.encoding, msg.is_bigendian = encoding, 0
    msg.step = pixels.itemsize * msg.width
    msg.data = np.ascontiguousarray(pixels).tobytes()
    return msg


_COMPRESSED_RGB_ORDER = re.compile(r"compressed\s+rgba?(8|16)\b")


def compressed_to_rgb(msg: CompressedImage, max_pixels: int | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a jpeg or png ``sensor_msgs/CompressedImage``.

    ``format`` may be plain (``jpeg``, ``jpg``, ``png``) or image_transport's
    ``"<encoding>; <jpeg|png> compressed <encoding>"``. The payload is taken to be in OpenCV's
    BGR order unless the format says it was compressed from rgb8/rgba8. 16-bit png is scaled like
    mono16. The size in the payload's PNG/JPEG header is checked against ``max_pixels`` before
    anything is decoded; the payload must be a PNG or JPEG, whatever ``format`` says.

    Raises:
        ConversionError: empty payload, a format other than jpeg/png (e.g. compressedDepth), a
            payload that is not a PNG or JPEG or whose header is malformed, more than
            ``max_pixels`` pixels, data OpenCV cannot decode.
    """
    fmt = msg.format.strip().lower()
    if "compresseddepth" in fmt.replace(" ", "") or not re.search(r"\b(jpe?g|png)\b", fmt):
        raise ConversionError(
            f"unsupported compressed image format {msg.format!r}; use jpeg or png"
        )
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size == 0:
        raise ConversionError(f"compressed image ({msg.format!r}) has no data")
    try:
        header = read_compressed_header(data)
    except ImageHeaderError as exc:
        raise ConversionError(
            f"corrupt compressed image ({msg.format!r}, {data.size} bytes): {exc}"
        ) from exc
    check_pixels(header.width, header.height, max_pixels, f"compressed {header.kind} image")
    decoded = _decode(data, msg.format)
    if decoded.shape[:2] != (header.height, header.width):
        raise ConversionError(
            f"corrupt compressed image: decoded {decoded.shape[1]}x{decoded.shape[0]}, its "
            f"header says {header.width}x{header.height}"
        )
    if decoded.dtype == np.uint16:
        decoded = mono16_to_mono8(decoded)
    elif decoded.dtype != np.uint8:
        raise ConversionError(f"compressed image decodes to unsupported dtype {decoded.dtype}")
    if decoded.ndim == 2:
        return gray_to_rgb(decoded)
    rgb_order = bool(_COMPRESSED_RGB_ORDER.search(fmt))
    pixels = decoded[:, :, :3]
    return np.ascontiguousarray(pixels if rgb_order else pixels[:, :, ::-1])


def _decode(data: np.ndarray, fmt: str) -> np.ndarray:
    """OpenCV's decoding of a PNG/JPEG payload (ConversionError when it fails)."""
    try:
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header claiming more pixels than OpenCV will allocate
        raise ConversionError(
            f"compressed image ({fmt!r}, {data.size} bytes) refused by OpenCV: "
            f"{str(exc).strip().splitlines()[-1]}"
        ) from exc
    if decoded is None or decoded.size == 0:
        raise ConversionError(
            f"corrupt compressed image: OpenCV could not decode {data.size} bytes as {fmt!r}"
        )
    return decoded


def camera_info_to_intrinsics(msg: CameraInfo, allow_distortion: bool = False) -> Intrinsics:
    """The pinhole ``Intrinsics`` of the images a ``sensor_msgs/CameraInfo`` describes: K's
    camera, cut to the ROI and binned as the camera_info says.

    Args:
        msg: the camera info; K gives fx, fy, cx, cy (pixel centres on integers).
        allow_distortion: accept non-zero distortion coefficients (they are ignored); by default
            they are an error, since the node expects rectified images.

    Raises:
        ConversionError: zero size, invalid K (non-finite, non-positive focal lengths, skew),
            a principal point outside the image, a field of view outside ``FOV_RANGE_DEG``,
            non-zero D (unless allowed), more than ``MAX_COEFFICIENTS`` in D, a ROI or binning
            that leaves no image (``sensor_window``).
    """
    if len(msg.d) > MAX_COEFFICIENTS:  # before any copy of a hostile list
        raise ConversionError(
            f"camera_info distortion D has {len(msg.d)} coefficients (at most {MAX_COEFFICIENTS})"
        )
    d = np.asarray(msg.d, dtype=np.float64)
    if d.size and not np.all(np.isfinite(d)):
        raise ConversionError(f"camera_info distortion D has non-finite values: {d.tolist()}")
    if not allow_distortion and np.any(d != 0):
        raise ConversionError(
            f"camera_info has distortion ({msg.distortion_model}, D={d.tolist()}); publish "
            "rectified images with D = 0 or allow distortion explicitly"
        )
    try:
        full = intrinsics_from_k(int(msg.width), int(msg.height), np.asarray(msg.k))
    except ValueError as exc:
        raise ConversionError(f"camera_info: {exc}") from exc
    check_plausible(full)
    window = sensor_window(msg)
    if window is None:
        return full
    intrinsics = window.apply(full)
    check_plausible(intrinsics, f"K with {window.describe()}")
    return intrinsics


def sensor_window(msg: CameraInfo) -> SensorWindow | None:
    """The images' window on the calibrated sensor (``data.sensor_window``); None for the whole
    sensor unbinned. ConversionError for a ROI outside the sensor or a binning leaving no pixel."""
    try:
        return SensorWindow.of(msg)
    except ValueError as exc:
        raise ConversionError(f"camera_info {exc}") from exc


def camera_info_to_camera(
    msg: CameraInfo, images: str, max_pixels: int | None = None
) -> tuple[Intrinsics, Undistortion | None]:
    """The pinhole camera a frame of ``msg``'s camera is localized with, and the undistortion
    its images need first (None: they are pinhole images already).

    Args:
        msg: the camera info (checked as ``camera_info_to_intrinsics`` does).
        images: ``undistort``: raw images (``image_raw``): a non-zero D is undistorted with K
            (``relformer_ros.data.undistortion``); ``rectified``: rectified images (image_proc's
            ``image_rect``): the camera is P's, and D, which describes the raw lens, is ignored.
        max_pixels: the pixel budget of the undistortion's maps (None: none), so that a
            camera_info claiming a huge camera cannot make the node allocate them.

    Raises:
        ConversionError: as ``camera_info_to_intrinsics``, or a distortion model or D that
            cannot be undistorted, or a distorted camera above ``max_pixels``.
    """
    intrinsics = camera_info_to_intrinsics(msg, allow_distortion=True)
    if images == "rectified":
        p = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)
        if not np.any(p):  # no rectified projection (an uncalibrated driver): K's camera
            return intrinsics, None
        try:
            rectified = intrinsics_from_k(int(msg.width), int(msg.height), p[:, :3])
        except ValueError as exc:
            raise ConversionError(f"camera_info P: {exc}") from exc
        window = sensor_window(msg)
        if window is not None:
            rectified = window.apply(rectified)
        check_plausible(rectified, "P")
        return rectified, None
    d = np.asarray(msg.d, dtype=np.float64)
    if not needs_undistortion(msg.distortion_model, d):
        return intrinsics, None
    check_pixels(intrinsics.width, intrinsics.height, max_pixels, "distorted camera_info")
    if max(intrinsics.width, intrinsics.height) > MAX_SIDE:  # OpenCV's remap takes < 32767
        raise ConversionError(
            f"distorted camera_info {intrinsics.width}x{intrinsics.height}: sides must be <= "
            f"{MAX_SIDE} px"
        )
    try:
        undistortion = undistortion_of(intrinsics, msg.distortion_model, tuple(d.tolist()))
    except DistortionError as exc:
        raise ConversionError(f"camera_info: {exc}") from exc
    check_plausible(undistortion.target, f"the {msg.distortion_model} lens undistorted")
    return undistortion.target, undistortion


def check_plausible(intrinsics: Intrinsics, source: str = "K") -> None:
    """ConversionError unless the principal point lies in the image and both fields of view are
    within ``FOV_RANGE_DEG``; ``source`` names the camera in the message."""
    i = intrinsics
    for name, c, size in (("cx", i.cx, i.width), ("cy", i.cy, i.height)):
        if not 0.0 <= c <= size:  # Intrinsics measure from the pixel corner
            raise ConversionError(
                f"camera_info principal point {name} = {c - 0.5:g} ({source}) lies outside the "
                f"{i.width}x{i.height} image"
            )
    lo, hi = FOV_RANGE_DEG
    for name, f, size, axis in (
        ("fx", i.fx, i.width, "horizontal"),
        ("fy", i.fy, i.height, "vertical"),
    ):
        fov = math.degrees(2.0 * math.atan(size / (2.0 * f)))
        if not lo <= fov <= hi:
            raise ConversionError(
                f"camera_info {axis} field of view {fov:.4g} deg ({source}: {name} = {f:g} px "
                f"over {size} px) is outside [{lo:g}, {hi:g}] deg"
            )


def intrinsics_to_camera_info(
    intrinsics: Intrinsics, stamp: Time | int, frame_id: str
) -> CameraInfo:
    """A distortion-free (plumb_bob, D = 0) ``sensor_msgs/CameraInfo`` with R = I, P = [K | 0]."""
    k = intrinsics_to_k(intrinsics)
    msg = CameraInfo()
    msg.header = _header(stamp, frame_id)
    msg.width, msg.height = int(intrinsics.width), int(intrinsics.height)
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = k.reshape(-1)
    msg.r = np.eye(3).reshape(-1)
    p = np.zeros((3, 4))
    p[:, :3] = k
    msg.p = p.reshape(-1)
    return msg


def _check_frame(frame_id: str, expected_frame: str | None, what: str) -> str:
    """``frame_id`` without a leading slash (ROS 1's ``/map``; as the images' frame ids are
    compared), ConversionError when empty or not ``expected_frame``."""
    frame = frame_id.lstrip("/")
    if not frame:
        raise ConversionError(f"{what} has an empty frame_id")
    if expected_frame is not None and frame != expected_frame:
        raise ConversionError(f"{what} is in frame {frame_id!r}, expected {expected_frame!r}")
    return frame


def pose_to_matrix(pose: Pose, max_coordinate_m: float | None = None) -> np.ndarray:
    """(4, 4) ``world_from_cam`` of a ``geometry_msgs/Pose`` (validated, see module notes);
    a position coordinate beyond ``max_coordinate_m`` (absolute, metres) is refused."""
    p, o = pose.position, pose.orientation
    try:
        matrix = pose_from_xyzw((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
    except ValueError as exc:
        raise ConversionError(str(exc)) from exc
    if max_coordinate_m is not None:
        for axis, value in zip("xyz", (p.x, p.y, p.z), strict=True):
            if abs(value) > max_coordinate_m:
                raise ConversionError(
                    f"position {axis} = {value:g} m is beyond max_coordinate_m "
                    f"{max_coordinate_m:g} m"
                )
    return matrix


def pose_stamped_to_matrix(
    msg: PoseStamped | PoseWithCovarianceStamped,
    expected_frame: str | None = None,
    max_coordinate_m: float | None = None,
) -> tuple[np.ndarray, str, int]:
    """(world_from_cam (4, 4), frame_id, stamp_ns) of a PoseStamped (or ...WithCovariance...).

    Raises:
        ConversionError: non-finite values, a quaternion norm off by more than ``QUAT_NORM_TOL``,
            a coordinate beyond ``max_coordinate_m``, an empty frame id or one other than
            ``expected_frame`` (a leading slash is ignored, and not returned).
    """
    what = type(msg).__name__
    frame = _check_frame(msg.header.frame_id, expected_frame, what)
    pose = msg.pose.pose if isinstance(msg, PoseWithCovarianceStamped) else msg.pose
    try:
        matrix = pose_to_matrix(pose, max_coordinate_m)
    except ConversionError as exc:
        raise ConversionError(f"{what}: {exc}") from exc
    return matrix, frame, time_to_ns(msg.header.stamp)


def matrix_to_pose(world_from_cam: Any) -> Pose:
    """A ``geometry_msgs/Pose`` of a (4, 4) pose (quaternion with w >= 0)."""
    try:
        t, q = pose_to_xyzw(world_from_cam)
    except ValueError as exc:
        raise ConversionError(str(exc)) from exc
    return Pose(
        position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def matrix_to_pose_stamped(world_from_cam: Any, frame_id: str, stamp: Time | int) -> PoseStamped:
    """A ``geometry_msgs/PoseStamped`` of a (4, 4) ``world_from_cam`` in ``frame_id``."""
    return PoseStamped(header=_header(stamp, frame_id), pose=matrix_to_pose(world_from_cam))


def matrix_to_pose_with_covariance(
    world_from_cam: Any, covariance: Any, frame_id: str, stamp: Time | int
) -> PoseWithCovarianceStamped:
    """A ``PoseWithCovarianceStamped`` of a (4, 4) pose and its (6, 6) covariance.

    The covariance is in ROS order (x, y, z, rotation about X, Y, Z; metres and radians) and is
    stored row-major in the 36-element field.

    Raises:
        ConversionError: covariance not (6, 6), not finite, not symmetric, or with a negative
            diagonal.
    """
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (6, 6):
        raise ConversionError(f"covariance must be (6, 6), got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise ConversionError("covariance has non-finite values")
    asym = float(np.max(np.abs(cov - cov.T)))
    if asym > COV_SYMMETRY_TOL * max(1.0, float(np.max(np.abs(cov)))):
        raise ConversionError(f"covariance is not symmetric (max |C - C^T| = {asym:.3g})")
    if np.any(np.diag(cov) < 0):
        raise ConversionError(f"covariance has negative variances: {np.diag(cov).tolist()}")
    body = PoseWithCovariance(pose=matrix_to_pose(world_from_cam))
    body.covariance = cov.reshape(36)
    return PoseWithCovarianceStamped(header=_header(stamp, frame_id), pose=body)


def transform_to_matrix(msg: TransformStamped) -> np.ndarray:
    """(4, 4) parent_from_child of a ``geometry_msgs/TransformStamped`` (validated like a
    pose: finite, a non-zero quaternion)."""
    t, q = msg.transform.translation, msg.transform.rotation
    try:
        return pose_from_xyzw((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
    except ValueError as exc:
        raise ConversionError(
            f"transform {msg.header.frame_id!r} -> {msg.child_frame_id!r}: {exc}"
        ) from exc


def matrix_to_transform_stamped(
    parent_from_child: Any, parent: str, child: str, stamp: Time | int
) -> TransformStamped:
    """A ``geometry_msgs/TransformStamped`` of a (4, 4) pose, as TF publishes it."""
    pose = matrix_to_pose(parent_from_child)
    msg = TransformStamped(header=_header(stamp, parent), child_frame_id=child)
    p, o = pose.position, pose.orientation
    msg.transform.translation = Vector3(x=p.x, y=p.y, z=p.z)
    msg.transform.rotation = o
    return msg
