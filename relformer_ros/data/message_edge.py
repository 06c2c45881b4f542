"""The message edge without ROS: the conventions of ROS messages as numpy, shared by the bag
tools (``relformer_ros.bags``, rosbags messages) and the node (``relformer_ros.ros``, rclpy
messages), so that each is defined once and neither imports the other.

* Stamps: ``builtin_interfaces/Time`` (sec, nanosec) <-> int nanoseconds (``split_ns``,
  ``join_ns``).
* Poses: geometry_msgs quaternions are (x, y, z, w); inside the package they are (w, x, y, z).
  The reorder happens in ``pose_from_xyzw`` / ``pose_to_xyzw`` / ``poses_to_xyzw`` and nowhere
  else. A quaternion
  whose norm is within ``QUAT_NORM_TOL`` of 1 is normalised (float32 and printed values are never
  exactly unit); anything further off is rejected, never silently repaired.
* Intrinsics: ``relformer_ros.data.intrinsics.Intrinsics`` measures the principal point from the
  top-left corner of the top-left pixel (pixel (u, v) is centred at (u + 0.5, v + 0.5)); ROS
  ``CameraInfo`` and OpenCV put the centre of pixel (0, 0) at (0, 0). The two differ by half a
  pixel, applied here (``intrinsics_to_k``, ``intrinsics_from_k``) and nowhere else, so that a
  bag written from a dataset and read back gives the same camera.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry import poses

QUAT_NORM_TOL = 1e-3
"""Largest accepted | ||q|| - 1 | of an incoming quaternion."""

ROTATION_TOL = 1e-4
"""Largest accepted entry of |R^T R - I| of an outgoing pose (float32 model outputs pass)."""

NS_PER_S = 1_000_000_000


# -- stamps -----------------------------------------------------------------------------------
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


# -- poses ------------------------------------------------------------------------------------
def pose_from_xyzw(position: Any, quat_xyzw: Any) -> np.ndarray:
    """(4, 4) ``world_from_cam`` from a position and a geometry_msgs (x, y, z, w) quaternion.

    Raises:
        ValueError: non-finite values or a quaternion norm further than ``QUAT_NORM_TOL`` from 1.
    """
    t, q = checked_xyzw(position, quat_xyzw)
    return pose_from_checked_xyzw(t, q)


def checked_xyzw(position: Any, quat_xyzw: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(position, quaternion) as floats, checked as ``pose_from_xyzw`` checks them (plain
    Python: cheap for every transform on /tf, converted only when looked up)."""
    t = tuple(float(v) for v in position)
    q = tuple(float(v) for v in quat_xyzw)
    if len(t) != 3 or len(q) != 4:
        raise ValueError(f"a position needs 3 values and a quaternion 4, got {len(t)} and {len(q)}")
    if not all(math.isfinite(v) for v in t):
        raise ValueError(f"position is not finite: {list(t)}")
    if not all(math.isfinite(v) for v in q):
        raise ValueError(f"orientation is not finite: (x, y, z, w) = {list(q)}")
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ValueError(
            f"orientation is not a unit quaternion: (x, y, z, w) = {list(q)} has norm "
            f"{norm:.6g} (tolerance {QUAT_NORM_TOL})"
        )
    return t, q


def pose_from_checked_xyzw(position: Any, quat_xyzw: Any) -> np.ndarray:
    """``pose_from_xyzw`` of values ``checked_xyzw`` passed (the quaternion normalised)."""
    t = np.asarray(position, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q_wxyz = np.array([q[3], q[0], q[1], q[2]]) / np.linalg.norm(q)
    return np.asarray(poses.pose_from_quat_translation(q_wxyz, t), dtype=np.float64)


def pose_to_xyzw(world_from_cam: Any) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), geometry_msgs quaternion (x, y, z, w) with w >= 0) of a (4, 4) pose.

    Raises:
        ValueError: not (4, 4), not finite, or a rotation block that is not a rotation.
    """
    pose = poses.check_rigid(world_from_cam, "world_from_cam", atol=ROTATION_TOL)
    return poses_to_xyzw(pose)


def poses_to_xyzw(world_from_cam: Any) -> tuple[np.ndarray, np.ndarray]:
    """(positions (..., 3), geometry_msgs quaternions (..., 4) (x, y, z, w) with w >= 0) of
    (..., 4, 4) rigid poses the package made (not checked: ``pose_to_xyzw`` checks one)."""
    q_wxyz, t = poses.pose_to_quat_translation(np.asarray(world_from_cam, dtype=np.float64))
    q_wxyz = np.asarray(q_wxyz, dtype=np.float64)
    return np.asarray(t, dtype=np.float64), q_wxyz[..., [1, 2, 3, 0]]


# -- intrinsics -------------------------------------------------------------------------------
PIXEL_CENTRE_SHIFT = 0.5
"""``cx_ros = cx_corner - 0.5`` (and the same for cy)."""


def intrinsics_to_k(intrinsics: Intrinsics) -> np.ndarray:
    """The (3, 3) ROS/OpenCV calibration matrix of ``intrinsics`` (pixel centres on integers)."""
    k = intrinsics.K.copy()
    k[0, 2] -= PIXEL_CENTRE_SHIFT
    k[1, 2] -= PIXEL_CENTRE_SHIFT
    return k


def intrinsics_from_k(width: int, height: int, k: np.ndarray) -> Intrinsics:
    """The ``Intrinsics`` of a (3, 3) or (9,) ROS/OpenCV K for a ``width`` x ``height`` image.

    Raises:
        ValueError: the size is not positive, K is not finite, has skew, non-positive focal
            lengths or a last row other than (0, 0, 1).
    """
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.shape != (9,):
        raise ValueError(f"K must have 9 values, got {k.size}")
    k = k.reshape(3, 3)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not np.all(np.isfinite(k)):
        raise ValueError(f"K has non-finite values: {k.reshape(-1).tolist()}")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"K focal lengths must be positive, got fx={k[0, 0]} fy={k[1, 1]}")
    if k[0, 1] != 0 or not np.allclose(k[2], (0.0, 0.0, 1.0)) or k[1, 0] != 0:
        raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
    cx, cy = k[0, 2] + PIXEL_CENTRE_SHIFT, k[1, 2] + PIXEL_CENTRE_SHIFT
    values = (float(k[0, 0]), float(k[1, 1]), float(cx), float(cy))
    if not all(math.isfinite(v) for v in values):  # pragma: no cover (guarded above)
        raise ValueError("K is not finite")
    return Intrinsics(int(width), int(height), *values)
