"""Python's cyclic garbage collector in the node's process: the long-lived objects out of its
way, and its full collections counted.

CPython's collector holds the GIL while it runs, so every thread of the node waits for it. A
full (generation-2) collection visits every object that can refer to others; with the model,
the ROS types and 1,000 anchors loaded that is ~300,000 objects and 140-160 ms (measured on an
AMD EPYC of CPU family 26, model 2). Each ``save_anchors`` of 1,000 anchors makes ~50,000
short-lived containers, enough to set one off on nearly every save: long enough for the
best-effort image subscription (depth 1) to lose four to six frames of a 30 Hz stream each
time. ``settle`` collects once and then freezes what is left (``gc.freeze``): a frozen object
is never visited again. It is still freed by reference counting when nothing uses it any more
(an anchor removed, a model replaced); only a reference cycle among frozen objects would
outlive its use, which is why ``settle`` collects first and is called where the heap has just
taken its long-lived shape (the node activated, its first frame localized, anchors loaded).
"""

from __future__ import annotations

import gc
import time

FULL_GENERATION = 2
RECENT_S = 60.0
"""``FullCollections.describe`` reports the longest full collection of this many seconds."""


def settle() -> tuple[int, float]:
    """Collect every generation, then freeze every object still alive; (objects frozen in
    all, seconds the collection and freeze took: the threads wait that long)."""
    start = time.perf_counter()
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count(), time.perf_counter() - start


def release() -> None:
    """Hand every frozen object back to the collector (``gc.unfreeze``): where the long-lived
    objects are dropped wholesale (the node's cleanup releases its model and anchors), a
    reference cycle among them is then collected; the next ``settle`` freezes what lives."""
    gc.unfreeze()


class FullCollections:
    """Counts the process's full collections and keeps their pauses of the last ``RECENT_S``
    (a ``gc.callbacks`` entry from ``install`` to ``close``). Takes no lock: the callback runs
    inside a collection, in whatever thread set it off, and only replaces whole values."""

    def __init__(self) -> None:
        self.count = 0
        self._started = 0.0
        self._recent: tuple[tuple[float, float], ...] = ()  # (monotonic end, seconds)

    def install(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def close(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        if info.get("generation") != FULL_GENERATION:
            return
        now = time.monotonic()
        if phase == "start":
            self._started = now
            return
        kept = tuple(r for r in self._recent if r[0] > now - RECENT_S)
        self._recent = (*kept, (now, now - self._started))
        self.count += 1

    def longest_recent_s(self, now: float | None = None) -> float:
        """The longest full collection that ended in the last ``RECENT_S`` (0 without one)."""
        now = time.monotonic() if now is None else now
        return max((s for end, s in self._recent if end > now - RECENT_S), default=0.0)

    def describe(self) -> str:
        """For /diagnostics: objects frozen, full collections so far, the longest recent one."""
        return (
            f"{gc.get_freeze_count()} objects frozen; {self.count} full collections, longest "
            f"{self.longest_recent_s() * 1e3:.0f} ms in the last {RECENT_S:.0f} s"
        )
