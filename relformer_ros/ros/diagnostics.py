"""What the node reports on /diagnostics: frame counters, rates, latency, localized or why not,
which method made the poses (absolute, relative, relformer), and frames lost on the way.

``FrameStats`` is updated from the image callback and the worker thread (thread-safe);
``diagnostic_status`` turns one ``snapshot()`` into a ``diagnostic_msgs/DiagnosticStatus``.
Rates are events per second over a sliding window of monotonic time.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from relformer_ros.fastdds_profile import PROFILE_FILE, profile_path
from relformer_ros.ros.frame_gaps import FrameGaps, GapReport

RATE_WINDOW_S = 5.0
LATENCY_WINDOW = 50
"""Frames over which the latency median and maximum are taken."""
NO_INPUT_S = 2.0
"""No image for this long: the status says so (WARN)."""
LOST_TIMEOUT_S = 5.0
LOST_ERROR_S = 30.0
"""Defaults of the node's lost_timeout_s / lost_error_s (WARN / ERROR without a fix)."""
REJECTING_S = 1.0
REJECTING_FRAMES = 2
"""Frames rejected for this long, and at least this many, since the last frame taken: the
status says so (WARN) at once, not only once lost_timeout_s has passed without a fix (a frame
rejected now and then, a twin of one stream on image and image/compressed, is not this)."""
METHODS = ("absolute", "relative", "relformer")
"""What can make a pose (``Localized.method``)."""


class RateMeter:
    """Events per second over the last ``window_s`` seconds."""

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = window_s
        self._times: collections.deque[float] = collections.deque()

    def tick(self, now: float) -> None:
        self._times.append(now)
        self._trim(now)

    def rate(self, now: float) -> float:
        self._trim(now)
        if len(self._times) < 2:
            return 0.0
        # events per second over the span they cover, or over the window once it is full
        span = max(now - self._times[0], self._times[-1] - self._times[0])
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def _trim(self, now: float) -> None:
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The node's state at one moment (see ``FrameStats``)."""

    received: int
    dropped: int
    rejected: int
    refused: int  # other input refused: camera_info, anchor_pose, depth images
    processed: int
    localized: int
    not_localized: int
    input_rate_hz: float
    processed_rate_hz: float
    output_rate_hz: float
    latency_ms_median: float | None
    latency_ms_max: float | None
    inference_ms_median: float | None
    last_localized: bool | None
    last_reason: str
    last_error: str
    seconds_since_input: float | None
    methods: dict[str, int]  # frames localized by each of METHODS
    last_method: str  # of the last processed frame ("" when it was not localized)
    last_inliers: int
    last_matches: int
    last_geometric_reason: str  # why its geometry did not verify when relformer made the pose
    gaps: GapReport = GapReport(0, 0, 0, None, 0)  # frames missing by their stamps
    # since the last localized frame (or the first processed one, before any); None before any
    seconds_since_fix: float | None = None
    # frames rejected since the last frame taken for localizing, the time since that one (None
    # before any) and the latest rejection
    rejected_since_taken: int = 0
    seconds_since_taken: float | None = None
    last_rejection: str = ""
    last_failure: str = ""  # localizing the last frame taken raised ("" once one is processed)

    @property
    def rejecting(self) -> bool:
        """Every frame rejected for a while (REJECTING_S, REJECTING_FRAMES) since one was taken."""
        return (
            self.seconds_since_taken is not None
            and self.rejected_since_taken >= REJECTING_FRAMES
            and self.seconds_since_taken > REJECTING_S
        )


class FrameStats:
    """Counters of the frame pipeline; every method is thread-safe.

    received: frames that arrived (valid or not); taken: those made the latest frame, for the
    worker; rejected: unusable (bad encoding, stale, above the pixel budget...) or localizing
    them raised (failed); refused: other input that was not used (camera_info, anchor_pose,
    depth images), which leaves the previous good one in force; ``last_error`` is the latest of
    either, prefixed with what it was;
    dropped: replaced in the mailbox by a newer frame before the worker took them;
    processed = localized + not_localized, localized = the sum of ``methods``. Latency is from
    a frame's arrival to its pose being published (waiting in the mailbox included); inference
    is the localizer's own time.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.received = self.dropped = self.rejected = self.refused = 0
        self.processed = self.localized = self.not_localized = 0
        self._input = RateMeter()
        self._processed = RateMeter()
        self._output = RateMeter()
        self._latency: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._inference: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._last_input: float | None = None
        self.last_localized: bool | None = None
        self.last_reason = ""
        self.last_error = ""
        self.methods = dict.fromkeys(METHODS, 0)
        self.last_method = ""
        self.last_inliers = self.last_matches = 0
        self.last_geometric_reason = ""
        self._gaps = FrameGaps()
        # monotonic: the last localized frame, or the activation (resume), or the first frame
        self._last_fix: float | None = None
        self._last_taken: float | None = None  # monotonic
        self._rejected_since_taken = 0
        self.last_rejection = self.last_failure = ""

    def on_stamp(self, stamp_ns: int, nbytes: int) -> None:
        """The stamp and wire size of a received frame (for the frames missing between them)."""
        self._gaps.add(stamp_ns, nbytes)

    def resume(self, now: float | None = None) -> None:
        """The node is active (again, after a deactivation): the time it was inactive is
        neither frames lost nor time without an image (that counts from the next frame); the
        time without a fix counts from now, so a camera that never sends, or whose every frame
        is rejected, turns the status WARN and then ERROR as a lost one does."""
        self._gaps.resume()
        now = time.monotonic() if now is None else now
        with self._lock:
            self._last_input = None
            self._last_fix = now
            self._last_taken = None if self._last_taken is None else now
            self._rejected_since_taken = 0
            self.last_failure = ""

    def on_received(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            self.received += 1
            self._last_input = now
            self._input.tick(now)

    def on_dropped(self) -> None:
        with self._lock:
            self.dropped += 1

    def on_taken(self, now: float | None = None) -> None:
        """A received frame was made the latest, for the worker (it passed the checks)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._last_taken = now
            self._rejected_since_taken = 0

    def on_rejected(self, error: str, twin: bool = False) -> None:
        """A received frame was not taken (``error`` says what and why); a ``twin`` of a frame
        taken (the same stamp) does not count towards "every frame rejected"."""
        with self._lock:
            self.rejected += 1
            self.last_error = error
            if not twin:
                self._rejected_since_taken += 1
                self.last_rejection = error

    def on_failed(self, error: str) -> None:
        """Localizing a taken frame raised (counted as rejected, said until one is processed)."""
        with self._lock:
            self.rejected += 1
            self.last_error = self.last_failure = error

    def on_refused(self, error: str) -> None:
        """Input other than a frame was not used (``error`` says what and why)."""
        with self._lock:
            self.refused += 1
            self.last_error = error

    def on_processed(
        self,
        localized: bool,
        reason: str,
        latency_ms: float,
        inference_ms: float | None,
        now: float | None = None,
        *,
        method: str = "",
        inliers: int = 0,
        matches: int = 0,
        geometric_reason: str = "",
    ) -> None:
        """One processed frame; ``method`` (one of METHODS) when it was localized."""
        if localized and method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        now = time.monotonic() if now is None else now
        with self._lock:
            self.processed += 1
            self._processed.tick(now)
            if localized or self._last_fix is None:
                self._last_fix = now
            if localized:
                self.localized += 1
                self.methods[method] += 1
                self._output.tick(now)
                self._latency.append(latency_ms)
            else:
                self.not_localized += 1
            if inference_ms is not None:
                self._inference.append(inference_ms)
            self.last_localized = localized
            self.last_reason = reason
            self.last_failure = ""
            self.last_method = method if localized else ""
            self.last_inliers, self.last_matches = int(inliers), int(matches)
            self.last_geometric_reason = geometric_reason

    def snapshot(self, now: float | None = None) -> Snapshot:
        now = time.monotonic() if now is None else now
        with self._lock:
            lat = np.asarray(self._latency) if self._latency else None
            inf = np.asarray(self._inference) if self._inference else None
            return Snapshot(
                received=self.received,
                dropped=self.dropped,
                rejected=self.rejected,
                refused=self.refused,
                processed=self.processed,
                localized=self.localized,
                not_localized=self.not_localized,
                input_rate_hz=self._input.rate(now),
                processed_rate_hz=self._processed.rate(now),
                output_rate_hz=self._output.rate(now),
                latency_ms_median=None if lat is None else float(np.median(lat)),
                latency_ms_max=None if lat is None else float(np.max(lat)),
                inference_ms_median=None if inf is None else float(np.median(inf)),
                last_localized=self.last_localized,
                last_reason=self.last_reason,
                last_error=self.last_error,
                seconds_since_input=None if self._last_input is None else now - self._last_input,
                methods=dict(self.methods),
                last_method=self.last_method,
                last_inliers=self.last_inliers,
                last_matches=self.last_matches,
                last_geometric_reason=self.last_geometric_reason,
                gaps=self._gaps.report(),
                seconds_since_fix=None if self._last_fix is None else now - self._last_fix,
                rejected_since_taken=self._rejected_since_taken,
                seconds_since_taken=None if self._last_taken is None else now - self._last_taken,
                last_rejection=self.last_rejection,
                last_failure=self.last_failure,
            )


def _fmt(value: float | None, digits: int = 1) -> str:
    return "" if value is None else f"{value:.{digits}f}"


def _share(count: int, total: int) -> str:
    return "" if total == 0 else f"{count / total:.3f}"


def _profile_hint() -> str:
    try:
        return str(profile_path())
    except FileNotFoundError:  # an install without its share folder
        return PROFILE_FILE


def _loss_message(gaps: GapReport, image_topic: str, input_qos: str) -> str:
    message = (
        f"~{gaps.recent_missing} of {gaps.recent_expected} recent frames on {image_topic} "
        "missing (gaps in their stamps)"
    )
    if input_qos == "reliable":  # nothing is lost on the way: a history dropped them
        message += (
            ": over reliable QoS these are frames a history replaced before delivery (the "
            "publisher or this node too busy for the rate)"
        )
    elif gaps.large_frames:
        message += (
            f": {gaps.frame_bytes / 1e6:.1f} MB frames over best effort; give the camera "
            f"driver's process FASTRTPS_DEFAULT_PROFILES_FILE={_profile_hint()} (docs/node.md: "
            "Large images over best effort)"
        )
    return message


def _lost(
    level: bytes, message: str, snap: Snapshot, warn_s: float, error_s: float
) -> tuple[bytes, str]:
    """WARN after ``warn_s`` without a localized frame (frames processed but not localized,
    none arriving, or all rejected or dropped since the fix), ERROR after ``error_s`` (a
    navigation stack must stop trusting the pose, as after AMCL's particle spread)."""
    since = snap.seconds_since_fix
    if since is None or since <= warn_s:
        return level, message
    no_input = snap.seconds_since_input is not None and snap.seconds_since_input > NO_INPUT_S
    stuck = snap.last_localized and not (no_input or snap.rejecting or snap.last_failure)
    if stuck:  # frames arrive, taken but none processed since the fix
        error = f": {snap.last_error}" if snap.last_error else ""
        message = f"no frame processed since the fix ({snap.last_method}){error}"
    lost = f"no fix for {since:.1f} s"
    if since > max(error_s, warn_s):
        return DiagnosticStatus.ERROR, f"lost: {lost} (lost_error_s {error_s:g}); {message}"
    return DiagnosticStatus.WARN, f"{message}; {lost}"


def diagnostic_status(
    snap: Snapshot,
    *,
    name: str,
    hardware_id: str,
    num_anchors: int,
    image_topic: str,
    intrinsics: str,
    depth: str = "off",
    inference: str = "",
    prior: str = "none",
    tf: str = "off",
    base_pose: str = "off",
    bond: str = "",
    tf_missing: str = "",
    tf_conflict: str = "",
    input_qos: str = "",
    qos_problem: str = "",
    gc: str = "",
    map_failures: int = 0,
    lost_timeout_s: float = LOST_TIMEOUT_S,
    lost_error_s: float = LOST_ERROR_S,
) -> DiagnosticStatus:
    """The node's DiagnosticStatus: level and message say whether it localizes, and why not.

    OK: the last processed frame was localized (the message names the method). WARN: it was
    not (the message gives the localizer's reason), or no image arrived for ``NO_INPUT_S``, or
    none yet. ``frames_<method>`` count the frames each method localized, ``share_<method>`` and
    ``share_not_localized`` are shares of the processed frames; ``method``, ``inliers``,
    ``matches`` and ``geometric_reason`` describe the last processed frame; ``depth`` the depth
    input (``off`` without ``depth_topic``); ``inputs_refused`` counts refused camera_info,
    anchor_pose and depth messages and keyframes not added, and ``last_input_error`` is the
    latest refusal of any input;
    ``inference`` what runs the model (backend and precision); ``prior`` the initialpose prior
    (how many anchors it admits, or what released it); ``tf`` the map -> odom
    correction (its fix and age, or why none; ``off`` without publish_tf) and ``tf_missing``
    why none is published (a localized node with publish_tf but no map -> odom is WARN: a
    navigation stack needs it), ``tf_conflict`` another node's map -> odom heard on /tf (WARN:
    the tree flips between the two), ``base_pose`` the
    robot base's (``off`` without base_frame); ``bond`` the lifecycle manager's bond (nav2's:
    heartbeats, and whether a manager's side is heard); ``input_qos`` the
    sensor inputs' reliability, and ``qos_problem`` (also in the message while no image
    arrives) a publisher whose QoS the inputs cannot match; ``gc`` Python's garbage collector in
    the node's process (objects frozen, full collections and the longest recent one: every
    thread waits while one runs, ``relformer_ros/ros/heap.py``); ``map_recompute_failures`` the
    anchor-map recomputes that raised (logged as errors; the next change redoes their points).

    ``frames_missing_estimate`` counts the frames missing between received stamps (the stream's
    period learnt from them); when ``WARN_SHARE`` of the recent ones are missing the level is
    WARN and the message says so, naming the Fast DDS large-images profile for large frames.
    """
    level, message = _level_and_message(
        snap, image_topic, input_qos, qos_problem, lost_timeout_s, lost_error_s
    )
    if tf_missing and snap.last_localized:
        level, message = max(level, DiagnosticStatus.WARN), f"{message}; {tf_missing}"
    if tf_conflict:
        level, message = max(level, DiagnosticStatus.WARN), f"{message}; {tf_conflict}"
    node = {
        "anchors": str(num_anchors),
        "inference": inference,
        "prior": prior,
        "tf": tf,
        "base_pose": base_pose,
        "bond": bond,
        "input_qos": input_qos,
        "qos_problem": qos_problem,
        "gc": gc,
        "map_recompute_failures": str(map_failures),
    }
    values = _values(snap, node, intrinsics, depth)
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )


def _level_and_message(
    snap: Snapshot,
    image_topic: str,
    input_qos: str,
    qos_problem: str,
    lost_timeout_s: float,
    lost_error_s: float,
) -> tuple[int, str]:
    """The status level and its message: input, the last frame, lost, missing frames."""
    if snap.seconds_since_input is None:
        level, message = DiagnosticStatus.WARN, f"no image received yet on {image_topic}"
        message += f"; {qos_problem}" if qos_problem else ""
    elif snap.seconds_since_input > NO_INPUT_S:
        level = DiagnosticStatus.WARN
        message = f"no image on {image_topic} for {snap.seconds_since_input:.1f} s"
        message += f"; {qos_problem}" if qos_problem else ""
    elif snap.rejecting:
        level = DiagnosticStatus.WARN
        message = (
            f"every frame rejected for {snap.seconds_since_taken:.1f} s "
            f"({snap.rejected_since_taken} frames): {snap.last_rejection}"
        )
    elif snap.last_failure:
        level, message = DiagnosticStatus.WARN, f"localizing a frame failed: {snap.last_failure}"
    elif snap.last_localized is None:
        level = DiagnosticStatus.WARN
        message = "no frame processed yet" + (f" ({snap.last_error})" if snap.last_error else "")
    elif snap.last_localized:
        level, message = DiagnosticStatus.OK, f"localized ({snap.last_method})"
    else:
        level, message = DiagnosticStatus.WARN, f"not localized: {snap.last_reason}"
    level, message = _lost(level, message, snap, lost_timeout_s, lost_error_s)
    gaps = snap.gaps
    if (
        gaps.warn
        and snap.seconds_since_input is not None
        and snap.seconds_since_input <= NO_INPUT_S
    ):
        loss = _loss_message(gaps, image_topic, input_qos)
        message = loss if level == DiagnosticStatus.OK else f"{message}; {loss}"
        level = DiagnosticStatus.WARN
    return level, message


def _values(snap: Snapshot, node: dict[str, str], intrinsics: str, depth: str) -> dict[str, str]:
    """Every key of the status: the last frame, the node's state (``node``), rates, counters."""
    gaps = snap.gaps
    values = {
        "localized": "" if snap.last_localized is None else str(snap.last_localized).lower(),
        "reason": snap.last_reason,
        **node,
        "input_rate_hz": _fmt(snap.input_rate_hz, 2),
        "processed_rate_hz": _fmt(snap.processed_rate_hz, 2),
        "output_rate_hz": _fmt(snap.output_rate_hz, 2),
        "latency_ms_median": _fmt(snap.latency_ms_median),
        "latency_ms_max": _fmt(snap.latency_ms_max),
        "inference_ms_median": _fmt(snap.inference_ms_median),
        "frames_received": str(snap.received),
        "frames_dropped": str(snap.dropped),
        "frames_rejected": str(snap.rejected),
        "inputs_refused": str(snap.refused),
        "frames_localized": str(snap.localized),
        "frames_not_localized": str(snap.not_localized),
        **{f"frames_{m}": str(n) for m, n in snap.methods.items()},
        **{f"share_{m}": _share(n, snap.processed) for m, n in snap.methods.items()},
        "share_not_localized": _share(snap.not_localized, snap.processed),
        "method": snap.last_method,
        "inliers": str(snap.last_inliers),
        "matches": str(snap.last_matches),
        "geometric_reason": snap.last_geometric_reason,
        "last_input_error": snap.last_error,
        "intrinsics": intrinsics,
        "depth": depth,
        "frames_missing_estimate": str(gaps.missing),
        "frames_missing_share_recent": _fmt(gaps.recent_share, 3),
        "frame_period_ms": _fmt(None if gaps.period_s is None else gaps.period_s * 1e3),
        "frame_bytes": str(gaps.frame_bytes),
        "seconds_since_fix": _fmt(snap.seconds_since_fix),
    }
    return values
