"""Replay a rosbag2 bag through rclpy like ``ros2 bag play``: raw CDR bytes at the recorded rate.

Messages are never deserialised on the way out: each connection's serialised bytes go straight
to ``Publisher.publish(bytes)``, so any message type whose Python package is importable replays.
Timing follows the bag's receive (log) times, scaled by ``1 / rate``. Publishers are reliable
(matching both best-effort and reliable subscribers) and transient local only for topics the bag
recorded as transient local.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import pathlib
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rosgraph_msgs.msg import Clock

from relformer_ros.bags import layout
from relformer_ros.bags.messages import POSE_TYPES, header_stamp_ns_of_cdr, starts_with_header
from relformer_ros.bags.trajectory import STORAGE_ERRORS, damaged, open_reader
from relformer_ros.fastdds_profile import large_images_profile
from relformer_ros.ros import qos
from relformer_ros.ros.conversions import ns_to_time
from relformer_ros.ros.signal_event import SignalSafeEvent

logger = logging.getLogger(__name__)

SETTLE_S = 0.5
MAX_CLOCK_HZ = 1000.0
"""Waiting for subscribers ends once no further topic has matched for this long."""
FLUSH_GRACE_S = 0.2
"""After the last publish, how long the publishers live on before they are destroyed."""
ACK_POLL_S = 0.005
"""The longest one wait for acknowledgements may hold the GIL in ``flush``."""
MIN_PASS_S = 0.1
"""With ``loop``, the shortest wall time a pass takes (a pass over one stamp would otherwise
republish it as fast as the CPU allows)."""
PUBLISHED_STAMPS = 100_000
"""How many header stamps of replayed messages the recorder remembers (their publish times)."""


def topic_is_tf_static(topic: str) -> bool:
    """``/tf_static`` (or a namespaced ``.../tf_static``): every static edge must reach a late
    listener, so it is replayed with tf2's static depth, not keep last 1."""
    return topic.rsplit("/", 1)[-1] == "tf_static"


class PlaybackError(RuntimeError):
    """The bag cannot be replayed (missing topic, unknown message type, bad option)."""


def parse_remaps(specs: Sequence[str]) -> dict[str, str]:
    """``['/a:=/b', ...]`` -> ``{'/a': '/b'}`` (a missing leading slash on the source is added);
    PlaybackError for a malformed one or a source remapped twice (which one wins is a guess:
    rcl takes the first, a dict the last)."""
    remaps: dict[str, str] = {}
    for spec in specs:
        source, sep, target = spec.partition(":=")
        if not sep or not source.strip() or not target.strip():
            raise PlaybackError(f"bad remapping {spec!r}; expected FROM:=TO, e.g. /a:=/b")
        source = source.strip()
        source = source if source.startswith("/") else "/" + source
        if source in remaps:
            raise PlaybackError(
                f"{source} is remapped twice ({remaps[source]} and {target.strip()}); give one"
            )
        remaps[source] = target.strip()
    return remaps


def message_type(msgtype: str) -> type:
    """The rclpy message class of a rosbag2 type name such as ``sensor_msgs/msg/Image``."""
    try:
        from rosidl_runtime_py.utilities import get_message  # not in the PyPI wheels

        return get_message(msgtype)
    except ImportError:
        pass
    except (AttributeError, ValueError, ModuleNotFoundError) as exc:
        raise PlaybackError(f"unknown message type {msgtype!r}: {exc}") from exc
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv", "action"):
        raise PlaybackError(f"bad message type name {msgtype!r}; expected pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise PlaybackError(f"message type {msgtype!r} is not importable: {exc}") from exc


@dataclasses.dataclass(frozen=True)
class PlayOptions:
    """How to replay.

    Attributes:
        rate: playback speed factor (2.0 = twice as fast); > 0.
        loop: start over at the end until stopped.
        start_offset_s: skip this many seconds from the bag's first message.
        duration_s: play only this many bag seconds from the start offset (None: to the end).
        remaps: bag topic -> published topic.
        topics: bag topics to play (all if empty).
        wait_for_subscribers_s: before starting, wait up to this long for subscribers: until
            every published topic has one, or some have and no more matched for ``SETTLE_S``
            (0: do not wait).
        delay_s: sleep this long after creating publishers (discovery), before the first message.
        record_topic: also subscribe to this pose topic and keep what arrives (raw CDR, for
            ``eval --live``).
        record_type: the record topic's type, ``geometry_msgs/msg/PoseStamped`` or
            ``PoseWithCovarianceStamped``; empty: the type its publisher offers, looked up on
            the graph for up to ``RECORD_DISCOVERY_S`` (PoseStamped, with a warning, when none
            shows up by then).
        clock_hz: publish the bag's time on ``/clock`` (``rosgraph_msgs/Clock``) at this rate
            while playing, as ``ros2 bag play --clock`` does, so nodes with ``use_sim_time``
            run on bag time (0: no /clock).
    """

    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    duration_s: float | None = None
    remaps: Mapping[str, str] = dataclasses.field(default_factory=dict)
    topics: tuple[str, ...] = ()
    wait_for_subscribers_s: float = 0.0
    delay_s: float = 0.0
    record_topic: str | None = None
    record_type: str = ""
    clock_hz: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise PlaybackError(f"rate must be > 0, got {self.rate}")
        if not 0 <= self.clock_hz <= MAX_CLOCK_HZ:
            raise PlaybackError(
                f"clock rate must be in [0, {MAX_CLOCK_HZ}] Hz, got {self.clock_hz}"
            )
        if self.start_offset_s < 0:
            raise PlaybackError(f"start offset must be >= 0 s, got {self.start_offset_s}")
        if self.duration_s is not None and self.duration_s < 0:
            raise PlaybackError(f"duration must be >= 0 s, got {self.duration_s}")
        if self.loop and self.duration_s == 0:
            raise PlaybackError("a loop needs a duration > 0 s (0 replays one stamp forever)")
        if self.loop and self.record_topic:
            raise PlaybackError("recording (eval --live) replays the bag once: no loop")
        if self.record_type and self.record_type not in RECORD_TYPES:
            raise PlaybackError(
                f"record type must be one of {RECORD_TYPES}, got {self.record_type!r}"
            )


RECORD_TYPES = POSE_TYPES
"""The pose types ``eval --live`` records (PoseStamped first)."""
RECORD_DISCOVERY_S = 5.0
"""How long the recorder looks for its topic's publisher to learn the topic's type."""

LATE_S = 0.05
"""A message published more than this behind its schedule counts as late (``PlayReport``)."""


@dataclasses.dataclass
class PlayReport:
    """What a replay did.

    Attributes:
        counts: messages published per published (remapped) topic.
        loops: passes through the bag started.
        wall_s: wall-clock seconds of the replay.
        stopped: True when stopped early (``stop()`` or a signal).
        recorded: (receive_ns, raw CDR) of ``record_topic``: a pose stamped like a replayed
            message is received at that stamp plus the wall time since the first message of
            that stamp was published (its latency, whatever the rate and the bag's log times);
            any other at the bag clock's time, ``first bag time + wall time since start * rate``.
        unpaired: recorded poses whose stamp no replayed message had.
        record_type: the type ``record_topic`` was recorded as (empty without one).
        late: messages published more than ``LATE_S`` after their scheduled wall time (the
            player did not get the CPU in time; it never skips, so it then publishes in bursts).
        max_late_s: the largest delay behind schedule of any message.
        missing: of a whole pass (no offset, duration or stop), the messages the bag's metadata
            lists that its storage did not hold (a damaged or truncated file).
    """

    counts: dict[str, int]
    loops: int = 0
    wall_s: float = 0.0
    stopped: bool = False
    recorded: list[tuple[int, bytes]] = dataclasses.field(default_factory=list)
    record_type: str = ""
    unpaired: int = 0
    late: int = 0
    max_late_s: float = 0.0
    missing: int = 0

    @property
    def total(self) -> int:
        """Messages published on all topics."""
        return sum(self.counts.values())


class Player:
    """Publishes a bag's raw messages from ``node`` on ``run()``; ``stop()`` from any thread.

    ``on_publish(topic)`` is called after each message is published (e.g. a progress bar).
    """

    def __init__(
        self,
        node: Any,
        bag: str | pathlib.Path,
        options: PlayOptions = PlayOptions(),
        on_publish: Callable[[str], None] | None = None,
    ):
        self.node = node
        self._on_publish = on_publish
        self.bag = pathlib.Path(bag)
        self.options = options
        self._clock_lock = threading.Lock()  # also held while a /clock is published
        # (bag ns, monotonic s) of the current pass start; (start, None): held at the start
        # while the replay waits for subscribers or its delay; (0, ...): not yet known
        self._clock: tuple[int, float | None] = (0, None)
        self._clock_pub: Any = None  # /clock's, while run() plays with clock_hz
        self._reader = open_reader(self.bag)
        self._stop = SignalSafeEvent()  # stop() runs in a signal handler; closed by close()
        self._subscription = None
        self._published: dict[int, float] = {}  # header stamp -> monotonic time first published
        self._published_lock = threading.Lock()
        try:
            self._check_offset()
            self._connections = self._select_connections()
            self._publishers = self._create_publishers()
            self.report = PlayReport(counts={topic: 0 for topic in self._publishers})
            if options.record_topic:
                offered = self._wait_for_publishers(options.record_topic)
                record_type = options.record_type or self._offered_type(
                    options.record_topic, offered
                )
                self._subscribe(options.record_topic, record_type, offered)
                self.report.record_type = record_type
        except BaseException:
            self._reader.close()
            self._stop.close()
            raise

    def _check_offset(self) -> None:
        start_ns = self._reader.start_time + round(self.options.start_offset_s * 1e9)
        if self._reader.message_count and start_ns > self._reader.end_time:
            raise PlaybackError(
                f"start offset {self.options.start_offset_s:g} s is past the end of "
                f"{self.bag} ({self._reader.duration / 1e9:.3f} s)"
            )

    def _select_connections(self) -> list:
        conns = self._reader.connections
        # a bag's topics are absolute: a missing leading slash is added (as for --remap)
        wanted = {t if t.startswith("/") else "/" + t for t in self.options.topics}
        known = {c.topic for c in conns}
        if wanted - known:
            raise PlaybackError(
                f"{self.bag}: no topic {sorted(wanted - known)}; the bag has {sorted(known)}"
            )
        unknown = set(self.options.remaps) - known
        if unknown:
            raise PlaybackError(
                f"remapping of {sorted(unknown)}: no such topic in {self.bag} ({sorted(known)})"
            )
        chosen = self._importable([c for c in conns if not wanted or c.topic in wanted], wanted)
        if not self.options.record_topic:
            return chosen
        # the bag's own poses on the recorded topic (an earlier live run's) would be scored as
        # the node's: not replayed
        recorded = self.node.resolve_topic_name(self.options.record_topic)
        ours = [
            c
            for c in chosen
            if self.node.resolve_topic_name(self.options.remaps.get(c.topic, c.topic)) == recorded
        ]
        if ours:
            logger.warning(
                "not replaying %s of %s: it is the topic recorded", ours[0].topic, self.bag
            )
        return [c for c in chosen if c not in ours]

    def _importable(self, conns: list, wanted: set[str]) -> list:
        """``conns`` without those whose message type this Python cannot import (a custom
        package), skipped with a warning as ``ros2 bag play`` does; PlaybackError for one that
        ``topics`` names, or when none is left."""
        kept = []
        for conn in conns:
            try:
                message_type(conn.msgtype)
            except PlaybackError as exc:
                if conn.topic in wanted:
                    raise
                logger.warning("not replaying %s of %s: %s", conn.topic, self.bag, exc)
                continue
            kept.append(conn)
        if conns and not kept:
            raise PlaybackError(f"{self.bag}: no topic of a message type importable here")
        return kept

    def _create_publishers(self) -> dict[str, Any]:
        publishers: dict[str, Any] = {}
        types: dict[str, str] = {}
        self._conn_publisher: dict[int, Any] = {}
        self._conn_topic: dict[int, str] = {}
        self._conn_stamped: dict[int, bool] = {}
        self._latched_connections: list = []  # on a transient-local topic
        latched_topics: set[str] = set()
        for conn in self._connections:  # every conflict before the first publisher
            topic = self.options.remaps.get(conn.topic, conn.topic)
            if types.setdefault(topic, conn.msgtype) != conn.msgtype:
                raise PlaybackError(
                    f"{conn.topic} ({conn.msgtype}) would be published on {topic}, which "
                    f"carries {types[topic]}: one topic, one type"
                )
        for conn in self._connections:
            topic = self.options.remaps.get(conn.topic, conn.topic)
            if topic not in publishers:
                latched = any(
                    getattr(p.durability, "name", "") == "TRANSIENT_LOCAL"
                    for p in getattr(conn.ext, "offered_qos_profiles", [])
                )
                profile = qos.PLAYBACK_QOS
                if latched:
                    latched_topics.add(topic)
                    static = topic_is_tf_static(topic)
                    profile = qos.TF_STATIC_QOS if static else qos.PLAYBACK_LATCHED_QOS
                publishers[topic] = self._publisher(conn.msgtype, topic, profile)
                logger.info("publishing %s (%s) on %s", conn.topic, conn.msgtype, topic)
            if topic in latched_topics:
                self._latched_connections.append(conn)
            self._conn_publisher[conn.id] = publishers[topic]
            self._conn_topic[conn.id] = topic
            self._conn_stamped[conn.id] = starts_with_header(conn.msgtype)
        return publishers

    def _wait_for_publishers(self, topic: str) -> list:
        """The publishers of ``topic`` on the graph (rclpy ``TopicEndpointInfo``), waited for
        up to RECORD_DISCOVERY_S (or the subscriber wait, if longer); [] when none shows up,
        with a warning (start the localizer first)."""
        name = self.node.resolve_topic_name(topic)
        deadline = time.monotonic() + max(RECORD_DISCOVERY_S, self.options.wait_for_subscribers_s)
        while not self._stop.is_set():
            offered = self.node.get_publishers_info_by_topic(name)
            if offered:
                return offered
            if time.monotonic() >= deadline:
                break
            self._stop.wait(0.05)
        logger.warning("no publisher of %s yet: recording it reliable", topic)
        return []

    def _offered_type(self, topic: str, offered: list) -> str:
        """The type ``offered`` publish (one of RECORD_TYPES); PlaybackError for another type;
        PoseStamped, with a warning, without a publisher."""
        types = sorted({p.topic_type for p in offered})
        if not types:
            logger.warning(
                "recording %s as %s (give its type if it is not)", topic, RECORD_TYPES[0]
            )
            return RECORD_TYPES[0]
        known = [t for t in types if t in RECORD_TYPES]
        if not known:
            raise PlaybackError(f"{topic} is published as {types}, not a pose type")
        return known[0]

    def _publisher(self, msgtype: str, topic: str, profile) -> Any:
        from rclpy.exceptions import InvalidTopicNameException

        try:
            return self.node.create_publisher(message_type(msgtype), topic, profile)
        except InvalidTopicNameException as exc:
            raise PlaybackError(f"{topic!r} is not a valid ROS topic name: {exc}") from None

    def _subscribe(self, topic: str, msgtype: str, offered: list) -> None:
        """Record ``topic`` with the reliability its publishers (``offered``) offer, as ``ros2
        bag record`` does: reliable, unless one offers best effort, which a reliable
        subscription never hears."""
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.qos import ReliabilityPolicy

        def on_pose(raw: bytes) -> None:
            self.report.recorded.append((self._receive_ns(raw), bytes(raw)))

        def on_incompatible(_event) -> None:
            logger.warning(
                "a publisher of %s offers QoS this recording cannot match (it started best "
                "effort after the recording subscribed reliable?): its poses are not recorded",
                topic,
            )

        best_effort = any(
            p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in offered
        )
        profile = qos.RECORD_BEST_EFFORT_QOS if best_effort else qos.RECORD_QOS
        self._subscription = self.node.create_subscription(
            message_type(msgtype),
            topic,
            on_pose,
            profile,
            raw=True,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=on_incompatible),
        )
        logger.info(
            "recording %s (%s, %s)", topic, msgtype, "best effort" if best_effort else "reliable"
        )

    def _receive_ns(self, raw: bytes) -> int:
        """A recorded pose's receive time (``PlayReport.recorded``)."""
        now = time.monotonic()
        stamp = header_stamp_ns_of_cdr(raw)
        with self._published_lock:
            published = self._published.get(stamp) if stamp is not None else None
        if published is None:
            self.report.unpaired += 1
            return self.bag_now_ns()
        return stamp + round((now - published) * 1e9)

    def _note_published(self, conn_id: int, raw: bytes) -> None:
        if not (self.options.record_topic and self._conn_stamped[conn_id]):
            return
        stamp = header_stamp_ns_of_cdr(raw)
        if stamp is None:
            return
        with self._published_lock:
            if stamp not in self._published:
                self._published[stamp] = time.monotonic()
                if len(self._published) > PUBLISHED_STAMPS:  # the oldest goes (insertion order)
                    del self._published[next(iter(self._published))]

    def stop(self) -> None:
        """Ask ``run()`` to return after the message it is waiting for (safe from signals)."""
        self._stop.set()

    def linger(self, seconds: float) -> None:
        """Sleep ``seconds`` (e.g. for the node's last answers to arrive) unless stopped."""
        self._stop.wait(seconds)

    def flush(self, timeout_s: float = 1.0) -> None:
        """Let the last messages leave before the publishers go away.

        Waits until reliable subscribers acknowledged everything (at most ``timeout_s``), then
        a short grace period: the middleware sends asynchronously, and a best-effort
        subscriber has nothing to acknowledge, so destroying a publisher right after its last
        ``publish`` can lose that message.
        """
        from rclpy.duration import Duration

        # in short waits: rclpy's wait holds the GIL, and one long wait on a subscriber that
        # never acknowledges (a /tf listener) held the recorder's callback up to ``timeout_s``,
        # so the last pose recorded was stamped that late (its "latency" ~1 s)
        deadline = time.monotonic() + timeout_s
        step = Duration(nanoseconds=round(ACK_POLL_S * 1e9))
        for publisher in self._publishers.values():
            while not publisher.wait_for_all_acked(step):
                if self._stop.is_set() or time.monotonic() >= deadline:
                    break
                time.sleep(ACK_POLL_S)  # the GIL free for the recorder meanwhile
        self._stop.wait(FLUSH_GRACE_S)

    def _wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + self.options.wait_for_subscribers_s
        matched, since = 0, time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            count = sum(p.get_subscription_count() > 0 for p in self._publishers.values())
            if count > matched:
                matched, since = count, now
            if matched and (now - since >= SETTLE_S or matched == len(self._publishers)):
                return
            if now >= deadline:
                if not matched:
                    logger.warning(
                        "no subscriber after %.1f s; playing anyway",
                        self.options.wait_for_subscribers_s,
                    )
                return
            self._stop.wait(0.02)

    def bag_now_ns(self) -> int:
        """The bag time being played now: the pass's first stamp plus the scaled wall time."""
        with self._clock_lock:
            return self._bag_now_ns()

    def _bag_now_ns(self) -> int:  # with _clock_lock held
        bag_ns, wall = self._clock
        if wall is None:  # not playing yet: the start, as ros2 bag play's paused clock
            return bag_ns
        return bag_ns + round((time.monotonic() - wall) * 1e9 * self.options.rate)

    def _publish_clock(self, done: threading.Event) -> None:
        """Publish ``/clock`` at ``clock_hz`` until ``done`` is set (its own thread; it wakes at
        once then, whatever the period). The ticks keep to their schedule (a late one is not
        followed by a burst); a pass's start publishes its own (``_start_pass``)."""
        period = 1.0 / self.options.clock_hz
        due = time.monotonic()
        while not done.is_set():
            with self._clock_lock:
                if self._clock[0] != 0:  # the bag time is known (held at the start until played)
                    self._clock_pub.publish(Clock(clock=ns_to_time(self._bag_now_ns())))
            due += period
            now = time.monotonic()
            if due <= now:  # late: the next tick a period on, not at once
                due = now + period
            done.wait(due - now)

    def _start_pass(self, first_ns: int, wall: float) -> None:
        """The bag time starts at ``first_ns`` now; its ``/clock`` goes out before the pass's
        first message (a loop's jump back must come before the new pass's odometry, which a
        node on sim time would otherwise clear with the old pass's)."""
        with self._clock_lock:
            self._clock = (first_ns, wall)
            if self._clock_pub is not None:
                self._clock_pub.publish(Clock(clock=ns_to_time(first_ns)))

    def run(self) -> PlayReport:
        """Replay (blocking) until the end of the bag, or forever with ``loop``, or ``stop()``."""
        done = threading.Event()  # playback over: the /clock thread ends
        clock = None
        if self.options.clock_hz > 0:
            self._clock_pub = self.node.create_publisher(Clock, "/clock", qos.CLOCK_QOS)
            clock = threading.Thread(
                target=self._publish_clock, args=(done,), name="player-clock", daemon=True
            )
            clock.start()
        try:
            return self._run()
        finally:
            done.set()
            if clock is not None:
                clock.join(timeout=2.0)
            if self._clock_pub is not None and (clock is None or not clock.is_alive()):
                with self._clock_lock:
                    self.node.destroy_publisher(self._clock_pub)
                    self._clock_pub = None

    def _run(self) -> PlayReport:
        started = time.monotonic()
        try:
            start_ns = self._reader.start_time + round(self.options.start_offset_s * 1e9)
            with self._clock_lock:  # /clock holds the start until the first message
                self._clock = (start_ns, None)
            if self.options.wait_for_subscribers_s > 0:
                self._wait_for_subscribers()
            if self.options.delay_s > 0:
                self._stop.wait(self.options.delay_s)
            stop_ns = None
            if self.options.duration_s is not None:
                stop_ns = start_ns + round(self.options.duration_s * 1e9) + 1  # inclusive end
            self._publish_latched_before(start_ns)
            while not self._stop.is_set():
                self.report.loops += 1
                began = time.monotonic()
                try:
                    published = self._play_once(start_ns, stop_ns)
                except STORAGE_ERRORS as exc:
                    raise PlaybackError(str(damaged(self.bag, exc))) from exc
                whole = start_ns == self._reader.start_time and stop_ns is None
                if self.report.loops == 1 and whole and not self._stop.is_set():
                    listed = sum(c.msgcount for c in self._connections)
                    self.report.missing = max(listed - published, 0)
                if not self.options.loop or published == 0:
                    break
                self._stop.wait(MIN_PASS_S - (time.monotonic() - began))
        finally:
            self.report.wall_s = time.monotonic() - started
            self.report.stopped = self._stop.is_set()
        return self.report

    def _publish_latched_before(self, start_ns: int) -> None:
        """Publish, at once, what a latched subscriber would hold of what the latched topics
        recorded before ``start_ns`` (a start offset or segment): every ``/tf_static`` message
        (each may hold other edges) and the last of any other (a ``/map`` republished for an
        hour is one map), so a node started for the query segment still gets ``/tf_static``."""
        if not self._latched_connections or start_ns <= self._reader.start_time:
            return
        last: dict[int, tuple] = {}  # connection id -> (connection, raw) of a keep-last-1 topic
        published = 0
        try:
            for conn, _, raw in self._reader.messages(
                connections=self._latched_connections, start=self._reader.start_time, stop=start_ns
            ):
                if self._stop.is_set():
                    return
                if topic_is_tf_static(self._conn_topic[conn.id]):
                    self._publish(conn, raw)
                    published += 1
                else:
                    last[conn.id] = (conn, raw)
        except STORAGE_ERRORS as exc:
            raise PlaybackError(str(damaged(self.bag, exc))) from exc
        for conn, raw in last.values():
            self._publish(conn, raw)
        if published or last:
            logger.info(
                "published %d latched message(s) recorded before the start", published + len(last)
            )

    def _publish(self, conn, raw) -> None:
        topic = self._conn_topic[conn.id]
        self._note_published(conn.id, raw)  # before: a fast answer may beat the note
        self._conn_publisher[conn.id].publish(bytes(raw))
        self.report.counts[topic] += 1
        if self._on_publish is not None:
            self._on_publish(topic)

    def _play_once(self, start_ns: int, stop_ns: int | None) -> int:
        published = 0
        first_ns = None
        wall0 = time.monotonic()
        messages = self._reader.messages(
            connections=self._connections, start=start_ns, stop=stop_ns
        )
        for conn, stamp_ns, raw in messages:
            if first_ns is None:
                first_ns, wall0 = stamp_ns, time.monotonic()
                self._start_pass(first_ns, wall0)
            delay = wall0 + (stamp_ns - first_ns) / 1e9 / self.options.rate - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            if -delay > LATE_S:
                self.report.late += 1
                self.report.max_late_s = max(self.report.max_late_s, -delay)
            if self._stop.is_set():
                break
            self._publish(conn, raw)
            published += 1
        return published

    def close(self) -> None:
        """Destroy the publishers and close the bag."""
        for publisher in self._publishers.values():
            self.node.destroy_publisher(publisher)
        if self._subscription is not None:
            self.node.destroy_subscription(self._subscription)
        self._reader.close()
        self._stop.close()


def play_bag(
    bag: str | pathlib.Path,
    options: PlayOptions = PlayOptions(),
    *,
    node_name: str = "relformer_bag_player",
    handle_signals: bool = True,
    on_publish: Callable[[str], None] | None = None,
) -> PlayReport:
    """Start rclpy, replay ``bag`` with a ``Player`` and shut down; SIGINT/SIGTERM stop cleanly.

    The participant uses the shipped Fast DDS large-images profile (``fastdds_profile``) unless
    the environment names a profiles file already, or this process created one before.

    ``on_publish``: see ``Player``.

    Returns:
        The ``PlayReport`` (counts per topic).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    # Images of 0.5 MB or more reach best-effort subscribers only with the large-images
    # transport profile on this (the publishing) side; the user's own profile file wins.
    with large_images_profile():
        # args=[]: never let rcl read sys.argv (it would take "--remap a:=b" as a global remap)
        rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(node_name, context=context)
    executor = None
    spinner = None
    previous: dict[int, Any] = {}
    player = None
    try:
        player = Player(node, bag, options, on_publish)
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda *_: player.stop())
        if options.record_topic:
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            spinner = threading.Thread(target=executor.spin, name="player-spin", daemon=True)
            spinner.start()
        report = player.run()
        if not report.stopped:
            player.flush()
        if options.record_topic and not report.stopped:
            player.linger(0.5)  # let the last outputs of the node arrive
        return report
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if player is not None:
            player.close()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if spinner is not None:
            spinner.join(timeout=2.0)


def play_and_record(
    bag: str | pathlib.Path,
    options: PlayOptions,
    estimate_bag: str | pathlib.Path,
    *,
    on_publish: Callable[[str], None] | None = None,
) -> tuple[PlayReport, int]:
    """``play_bag`` and write the poses that arrived on ``options.record_topic`` into a new bag.

    The recorded bag's receive times are the poses' stamps plus their latency (see
    ``PlayReport.recorded``), so ``receive - header stamp`` is the wall time from the image's
    publication to the pose's arrival, whatever the rate and the bag's log times.

    Returns:
        (the replay's report, the number of poses written to ``estimate_bag``).
    """
    from relformer_ros.bags.writer import write_raw_messages

    if not options.record_topic:
        raise PlaybackError("play_and_record needs options.record_topic")
    estimate_bag = pathlib.Path(estimate_bag)
    if estimate_bag.exists():
        raise PlaybackError(f"{estimate_bag} exists; choose another output path")
    report = play_bag(bag, options, on_publish=on_publish)
    record = {"replayed": str(bag), "complete": not report.stopped}
    count = write_raw_messages(
        estimate_bag,
        options.record_topic,
        report.record_type,
        report.recorded,
        custom_data={layout.LIVE_RECORD_KEY: json.dumps(record)},
    )
    return report, count
