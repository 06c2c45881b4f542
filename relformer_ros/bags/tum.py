"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw``), readable by the evo tool.

TUM puts the quaternion in (x, y, z, w) order, like geometry_msgs; the package's (w, x, y, z) is
reordered here, at the file edge. Timestamps are written as exact decimal seconds with 9 digits
(formatted from the int nanoseconds, so no float rounding).
"""

from __future__ import annotations

import pathlib

import numpy as np

from relformer_ros.atomic import atomic_write_text
from relformer_ros.bags.trajectory import Trajectory
from relformer_ros.data import message_edge

HEADER = "# timestamp tx ty tz qx qy qz qw"


def format_stamp(stamp_ns: int) -> str:
    """``sec.nnnnnnnnn`` of an int nanosecond stamp."""
    sec, nanosec = divmod(int(stamp_ns), message_edge.NS_PER_S)
    return f"{sec}.{nanosec:09d}"


MAX_STAMP_S = 9e9
"""Largest |time stamp| read, seconds: int64 nanoseconds hold ±9.2e9 s (to the year 2262)."""


def parse_stamp(text: str) -> int:
    """Int nanoseconds of a decimal seconds string (exact for up to 9 decimals); ValueError
    for what is no number or no time within ±``MAX_STAMP_S``."""
    text = text.strip()
    negative = text.startswith("-")
    whole, _, frac = text.removeprefix("-").partition(".")
    if not whole.isdigit() or (frac and not frac.isdigit()) or len(frac) > 9:
        seconds = float(text)
        if not abs(seconds) < MAX_STAMP_S:  # also inf and NaN
            raise ValueError(f"time stamp {text!r} is out of range (±{MAX_STAMP_S:g} s)")
        return round(seconds * 1e9)
    ns = int(whole) * message_edge.NS_PER_S + int(frac.ljust(9, "0") or 0)
    if ns >= MAX_STAMP_S * message_edge.NS_PER_S:
        raise ValueError(f"time stamp {text!r} is out of range (±{MAX_STAMP_S:g} s)")
    return -ns if negative else ns


def write_tum(trajectory: Trajectory, path: str | pathlib.Path) -> pathlib.Path:
    """Write ``trajectory`` as a TUM file (one pose per line, a ``#`` header line first)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [HEADER]
    for stamp, pose in zip(trajectory.stamps_ns, trajectory.world_from_cam, strict=True):
        t, q = message_edge.pose_to_xyzw(pose)
        values = " ".join(f"{v:.9f}" for v in (*t, *q))
        lines.append(f"{format_stamp(int(stamp))} {values}")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def read_tum(path: str | pathlib.Path, frame_id: str = "map") -> Trajectory:
    """Read a TUM file (``#`` comments and blank lines skipped).

    Raises:
        ValueError: a line without 8 numbers or with an invalid pose; the message names the line.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file (byte {exc.start}: {exc.reason})") from None
    stamps, poses = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        try:
            if len(fields) != 8:
                raise ValueError(f"expected 8 values, got {len(fields)}")
            stamp = parse_stamp(fields[0])
            values = np.array([float(v) for v in fields[1:]])
            poses.append(message_edge.pose_from_xyzw(values[:3], values[3:]))
        except ValueError as exc:
            raise ValueError(f"{path}:{number}: {exc}") from exc
        stamps.append(stamp)
    return Trajectory.read_from(
        str(path), np.array(stamps, dtype=np.int64), np.array(poses).reshape(-1, 4, 4), frame_id
    )
