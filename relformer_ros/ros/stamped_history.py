"""Recent stamped items of one stream (poses, depth images), matched to an image stamp."""

from __future__ import annotations

import bisect
import threading
import time
from typing import Generic, TypeVar

T = TypeVar("T")


class StampedHistory(Generic[T]):
    """The last ``maxlen`` (stamp_ns, item) pairs, kept in stamp order (thread-safe).

    ``match`` returns the item whose stamp is nearest to a query stamp, if it is within the
    tolerance: the image and another source (SLAM, odometry, motion capture, a depth camera)
    are separate streams whose stamps rarely coincide exactly.
    """

    def __init__(self, maxlen: int = 512) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self._stamps: list[int] = []
        self._items: list[T] = []
        self._lock = threading.Lock()
        self._added = threading.Condition(self._lock)

    def __len__(self) -> int:
        with self._lock:
            return len(self._stamps)

    def add(self, stamp_ns: int, item: T) -> None:
        """Insert an item (a repeated stamp replaces the earlier item)."""
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                self._items[i] = item
                return
            self._stamps.insert(i, stamp_ns)
            self._items.insert(i, item)
            if len(self._stamps) > self.maxlen:  # forget the oldest stamp
                del self._stamps[0], self._items[0]
            self._added.notify_all()

    def newest_stamp(self) -> int | None:
        """The latest stamp held, or None when empty."""
        with self._lock:
            return self._stamps[-1] if self._stamps else None

    def match(self, stamp_ns: int, tolerance_ns: int, wait_s: float = 0.0) -> tuple[T, int] | None:
        """(item, its stamp) nearest to ``stamp_ns`` within ``tolerance_ns``, or None.

        ``wait_s``: without a match yet, wait up to this long for one to be added (two streams
        of one moment, colour and depth, arrive in either order).
        """
        deadline = time.monotonic() + wait_s
        with self._lock:
            while True:
                found = self._nearest(stamp_ns, tolerance_ns)
                left = deadline - time.monotonic()
                if found is not None or left <= 0:
                    return found
                self._added.wait(left)

    def _nearest(self, stamp_ns: int, tolerance_ns: int) -> tuple[T, int] | None:
        i = bisect.bisect_left(self._stamps, stamp_ns)
        near = [j for j in (i - 1, i) if 0 <= j < len(self._stamps)]
        if not near:
            return None
        j = min(near, key=lambda k: abs(self._stamps[k] - stamp_ns))
        if abs(self._stamps[j] - stamp_ns) > tolerance_ns:
            return None
        return self._items[j], self._stamps[j]
