"""The bag layout shared by writer, reader, player and eval: topic names, frames, 30 Hz stamps."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

import numpy as np

IMAGE_TOPIC = "/camera/image_raw"
CAMERA_INFO_TOPIC = "/camera/camera_info"
GROUND_TRUTH_TOPIC = "/ground_truth/pose"
ESTIMATE_TOPIC = "/pose"
MAP_FRAME = "map"
CAMERA_FRAME = "camera_optical_frame"
RATE_HZ = 30.0
DEFAULT_START_NS = 1_767_225_600 * 1_000_000_000
"""2026-01-01T00:00:00Z: a plausible wall-clock epoch, so stamps look like a real recording."""

SEGMENTS_KEY = "relformer.segments"
"""``custom_data`` key of the bag metadata holding the JSON list of ``Segment``s."""

ROLES = ("mapping", "query")

LIVE_RECORD_KEY = "relformer.live_record"
"""``custom_data`` key of an estimate bag ``relformer-bag eval --live`` recorded: JSON
``{"replayed": bag, "complete": bool}`` (false: the replay was stopped before its end)."""


@dataclasses.dataclass(frozen=True)
class Segment:
    """A contiguous time range of one source sequence inside a bag.

    Attributes:
        name: the source sequence (e.g. ``seq-01``).
        role: ``mapping`` (anchor keyframes) or ``query`` (frames to relocalize).
        start_ns: header stamp of its first frame.
        end_ns: header stamp of its last frame (inclusive).
        count: number of frames.
    """

    name: str
    role: str
    start_ns: int
    end_ns: int
    count: int

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"segment role must be one of {ROLES}, got {self.role!r}")

    def contains(self, stamp_ns: int) -> bool:
        """Whether ``stamp_ns`` lies in [start_ns, end_ns]."""
        return self.start_ns <= stamp_ns <= self.end_ns


def frame_stamps(count: int, start_ns: int, rate_hz: float = RATE_HZ) -> np.ndarray:
    """(count,) int64 stamps ``start_ns + round(i * 1e9 / rate_hz)`` (no accumulated drift)."""
    if rate_hz <= 0:
        raise ValueError(f"rate must be positive, got {rate_hz} Hz")
    offsets = np.rint(np.arange(count, dtype=np.float64) * (1e9 / rate_hz)).astype(np.int64)
    return np.int64(start_ns) + offsets


def segments_to_json(segments: Sequence[Segment]) -> str:
    """The ``custom_data`` value of ``segments``."""
    return json.dumps([dataclasses.asdict(s) for s in segments])


def segments_from_json(text: str | None) -> list[Segment]:
    """The segments stored by ``segments_to_json`` (empty for bags written by other tools).
    ValueError naming what is wrong for anything else."""
    if not text:
        return []
    try:
        items = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{SEGMENTS_KEY} is not JSON: {exc}") from None
    if not isinstance(items, list):
        raise ValueError(f"{SEGMENTS_KEY} must be a JSON list of segments, got {text[:80]!r}")
    return [_segment(item) for item in items]


def _segment(item) -> Segment:
    fields = {"name": str, "role": str, "start_ns": int, "end_ns": int, "count": int}
    if not isinstance(item, dict) or set(item) != set(fields):
        raise ValueError(f"{SEGMENTS_KEY}: a segment has the keys {sorted(fields)}, got {item!r}")
    for key, kind in fields.items():
        if not isinstance(item[key], kind) or isinstance(item[key], bool):
            raise ValueError(f"{SEGMENTS_KEY}: {key} must be {kind.__name__}, got {item[key]!r}")
    if item["role"] not in ROLES or item["end_ns"] < item["start_ns"] or item["count"] < 1:
        raise ValueError(f"{SEGMENTS_KEY}: not a valid segment: {item!r}")
    return Segment(**item)
