"""Frames lost before the node, estimated from gaps in the image stamps (no rclpy).

A camera stamps its frames at a steady period; when the received stamps jump by several periods,
the frames in between were lost on the way (best-effort transport, most often large frames
fragmented over UDP) or overwritten in the subscription's queue. ``FrameGaps`` learns the period
from the recent stamp intervals and counts the frames each gap stands for.
"""

from __future__ import annotations

import collections
import dataclasses
import threading

import numpy as np

WINDOW = 150
"""Recent frames over which the period and the recent loss share are taken (5 s at 30 Hz)."""
MIN_INTERVALS = 10
"""Intervals needed before the period is trusted and gaps are counted."""
PERIOD_PERCENTILE = 10
"""The period is this percentile of the recent intervals, not their median: when half the
frames are lost, most intervals span two periods or more, and the median would call them one;
at 10 % it still finds the period while up to ~85 % of the frames are lost at random."""
GAP_FACTOR = 1.5
"""An interval longer than this many periods is a gap."""
PAUSE_S = 10.0
"""An interval longer than this is a stream stopped and started again, not lost frames. Losses
over best effort come in outages of seconds (measured: 7 s without a 1080p frame at 30 Hz)."""
WARN_SHARE = 0.2
"""The recent share of missing frames from which the node warns."""
LARGE_FRAME_BYTES = 256 * 1024
"""Frames from this size on may be lost to Fast DDS's defaults over best effort (its default
shared-memory segment is 0.5 MB; measured: 480x360 rgb8, 0.52 MB, lost 3 of 5), so the warning
names the large-images profile."""


@dataclasses.dataclass(frozen=True)
class GapReport:
    """Estimated losses: ``missing`` since the start, ``recent_missing`` of ``recent_expected``
    frames in the window (received + missing), the stream's ``period_s`` (None until known),
    and the median size of the recent frames."""

    missing: int
    recent_missing: int
    recent_expected: int
    period_s: float | None
    frame_bytes: int

    @property
    def recent_share(self) -> float:
        return self.recent_missing / self.recent_expected if self.recent_expected else 0.0

    @property
    def warn(self) -> bool:
        """Losing frames: enough of the window is missing to say so."""
        return self.recent_expected >= MIN_INTERVALS and self.recent_share >= WARN_SHARE

    @property
    def large_frames(self) -> bool:
        return self.frame_bytes >= LARGE_FRAME_BYTES


class FrameGaps:
    """Per received frame, ``add(stamp_ns, nbytes)``; ``report()`` at any time (thread-safe).

    A stamp before the previous one (a replay restarted) starts the period over without
    counting anything; a repeated stamp (one frame on two topics) is no interval. When the last
    ``MIN_INTERVALS`` intervals are all gaps of about one length (within ``GAP_FACTOR`` of each
    other), the camera's rate changed (60 Hz, then 1 Hz): the period is learnt again from them
    and they count no frame lost (random losses leave gaps of varying lengths).

    Limits: losses that keep a regular pattern (every third frame) look like a slower camera,
    and when nearly all frames are lost (above ~85 %) the period cannot be learnt from what arrives,
    so the estimate falls short; ``input_rate_hz`` of /diagnostics still shows the low rate.
    """

    def __init__(self, window: int = WINDOW) -> None:
        self._lock = threading.Lock()
        self._intervals: collections.deque[float] = collections.deque(maxlen=window)
        self._missing: collections.deque[int] = collections.deque(maxlen=window)
        self._sizes: collections.deque[int] = collections.deque(maxlen=window)
        self._last_ns: int | None = None
        self.missing = 0

    def add(self, stamp_ns: int, nbytes: int) -> None:
        with self._lock:
            self._sizes.append(int(nbytes))
            last, self._last_ns = self._last_ns, stamp_ns
            if last is None:
                return
            interval = (stamp_ns - last) / 1e9
            if interval == 0:  # the same frame again (on image and image/compressed)
                return
            if interval < 0:  # another stream, as far as we can tell: start over
                self._intervals.clear()
                self._missing.clear()
                self._sizes.clear()
                self._sizes.append(int(nbytes))
                return
            if interval > PAUSE_S:
                return
            self._intervals.append(interval)
            period = self._period()
            lost = 0
            if period is not None and interval > GAP_FACTOR * period:
                lost = max(0, round(interval / period) - 1)
            self._missing.append(lost)
            self.missing += lost
            if self._rate_changed(period):
                self._relearn()

    def _rate_changed(self, period: float | None) -> bool:
        """The last MIN_INTERVALS intervals are all gaps of about one length (a new rate)."""
        if period is None or len(self._intervals) < MIN_INTERVALS:
            return False
        last = [self._intervals[i] for i in range(-MIN_INTERVALS, 0)]
        return min(last) > GAP_FACTOR * period and max(last) <= GAP_FACTOR * min(last)

    def _relearn(self) -> None:
        """Keep only the intervals of the new rate; the frames they counted lost were none."""
        last = list(self._intervals)[-MIN_INTERVALS:]
        self.missing -= sum(list(self._missing)[-MIN_INTERVALS:])
        self._intervals.clear()
        self._intervals.extend(last)
        self._missing.clear()
        self._missing.extend([0] * len(last))

    def resume(self) -> None:
        """The subscription is back after a pause of its own (the node deactivated): the next
        stamp starts over, so the frames sent meanwhile are not counted as lost. The period
        learnt and the losses counted before stay."""
        with self._lock:
            self._last_ns = None

    def _period(self) -> float | None:
        if len(self._intervals) < MIN_INTERVALS:
            return None
        return float(np.percentile(self._intervals, PERIOD_PERCENTILE))

    def report(self) -> GapReport:
        with self._lock:
            recent = sum(self._missing)
            return GapReport(
                missing=self.missing,
                recent_missing=recent,
                recent_expected=len(self._missing) + recent,
                period_s=self._period(),
                frame_bytes=int(np.median(self._sizes)) if self._sizes else 0,
            )
