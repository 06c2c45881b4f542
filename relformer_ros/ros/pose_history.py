"""Recent stamped poses of an external source, matched to an image stamp within a tolerance."""

from __future__ import annotations

import bisect
import threading

import numpy as np


class PoseHistory:
    """The last ``maxlen`` (stamp_ns, world_from_cam) pairs, kept in stamp order (thread-safe).

    ``match`` returns the pose whose stamp is nearest to a query stamp, if it is within the
    tolerance: the image and the pose source (SLAM, odometry, motion capture) are separate
    streams whose stamps rarely coincide exactly.
    """

    def __init__(self, maxlen: int = 512) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._stamps)

    def add(self, stamp_ns: int, world_from_cam: np.ndarray) -> None:
        """Insert a pose (a repeated stamp replaces the earlier pose)."""
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                self._poses[i] = world_from_cam
                return
            self._stamps.insert(i, stamp_ns)
            self._poses.insert(i, world_from_cam)
            if len(self._stamps) > self.maxlen:  # forget the oldest stamp
                del self._stamps[0], self._poses[0]

    def match(self, stamp_ns: int, tolerance_ns: int) -> tuple[np.ndarray, int] | None:
        """(pose, its stamp) nearest to ``stamp_ns`` within ``tolerance_ns``, or None."""
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            near = [j for j in (i - 1, i) if 0 <= j < len(self._stamps)]
            if not near:
                return None
            j = min(near, key=lambda k: abs(self._stamps[k] - stamp_ns))
            if abs(self._stamps[j] - stamp_ns) > tolerance_ns:
                return None
            return self._poses[j], self._stamps[j]
