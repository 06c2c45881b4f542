"""A small TF buffer: the frame tree of ``/tf`` and ``/tf_static``, looked up at a stamp.

What the node needs of tf2 (whose Python package the PyPI wheels lack): each frame has one
parent; static edges hold one transform, dynamic edges the last ``cache_s`` seconds of samples,
interpolated between the two that bracket a stamp (never extrapolated). A sample older than an
edge's window is dropped, unless ``JUMP_SAMPLES`` such samples come in a row, each newer than
the one before: time jumped back (a bag replayed in a loop without ``/clock``), and the edge
starts over from them. ``clear_dynamic`` forgets every dynamic edge (the node calls it when its
ROS clock jumps back, as tf2 does). ``lookup`` chains the edges through the frames' common
ancestor. No rclpy here: the node converts the messages.
"""

from __future__ import annotations

import bisect
import dataclasses
import threading
import time

import numpy as np

from relformer_ros.data.message_edge import checked_xyzw, pose_from_checked_xyzw
from relformer_ros.geometry.interpolation import interpolate_pose

MAX_SAMPLES = 10_000  # per dynamic edge, whatever cache_s says
MAX_DEPTH = 64  # a longer chain of parents is a loop
JUMP_SAMPLES = 3  # samples older than the window, in a row and in order: time jumped back
LATE_S = 1.0
"""A stamp this far past an edge's latest sample may still get one (waited for); further, the
edge has stopped (odometry not running, a replay restarted) and a lookup fails at once."""


class TransformLookupError(LookupError):
    """No transform between two frames at a stamp; the message says which edge and why."""


class NotYetError(TransformLookupError):
    """The frames are connected but an edge has no sample at or after the stamp yet (and its
    latest is at most ``LATE_S`` older)."""


Sample = np.ndarray | tuple[tuple[float, ...], tuple[float, ...]]
"""parent_from_child: a (4, 4) pose, or (position, (x, y, z, w)) checked by ``checked_xyzw``
and made a pose when first looked up (most /tf samples never are)."""


@dataclasses.dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int]
    poses: list[Sample]  # parent_from_child
    # samples older than the window, in a row: a history that starts over if it goes on
    restart: list[tuple[int, Sample]] = dataclasses.field(default_factory=list)


class TransformBuffer:
    """Thread-safe frame tree; ``set_transform`` per received transform, ``lookup`` per use."""

    def __init__(self, cache_s: float = 10.0) -> None:
        if cache_s <= 0:
            raise ValueError(f"cache_s must be positive, got {cache_s}")
        self.cache_ns = round(cache_s * 1e9)
        self._edges: dict[str, _Edge] = {}  # child -> its edge to its parent
        self._lock = threading.Lock()
        self._added = threading.Condition(self._lock)

    def set_transform(
        self, parent: str, child: str, stamp_ns: int, parent_from_child: np.ndarray, static: bool
    ) -> None:
        """Add one transform; a new parent (or a static/dynamic switch) replaces the edge."""
        pose = np.asarray(parent_from_child, np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"{parent} -> {child}: not a finite (4, 4) pose")
        self._add(parent, child, stamp_ns, pose, static)

    def set_xyzw(
        self, parent: str, child: str, stamp_ns: int, position, quat_xyzw, static: bool
    ) -> None:
        """``set_transform`` of a position and geometry_msgs (x, y, z, w) quaternion, checked
        now (ValueError, as ``pose_from_xyzw``) and made a pose only when looked up."""
        try:
            sample = checked_xyzw(position, quat_xyzw)
        except ValueError as e:
            raise ValueError(f"{parent} -> {child}: {e}") from e
        self._add(parent, child, stamp_ns, sample, static)

    def _add(self, parent: str, child: str, stamp_ns: int, pose: Sample, static: bool) -> None:
        if not parent or not child or parent == child:
            raise ValueError(f"a transform needs two distinct frames, got {parent!r} -> {child!r}")
        with self._lock:
            edge = self._edges.get(child)
            if edge is None or edge.parent != parent or edge.static != static or static:
                self._edges[child] = _Edge(parent, static, [stamp_ns], [pose])
            else:
                self._insert(edge, stamp_ns, pose)
            self._added.notify_all()

    def _insert(self, edge: _Edge, stamp_ns: int, pose: Sample) -> None:
        if stamp_ns < edge.stamps[-1] - self.cache_ns:
            self._maybe_restart(edge, stamp_ns, pose)
            return
        edge.restart.clear()  # the old samples before were strays
        i = bisect.bisect_left(edge.stamps, stamp_ns)
        if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
            edge.poses[i] = pose
            return
        edge.stamps.insert(i, stamp_ns)
        edge.poses.insert(i, pose)
        oldest = edge.stamps[-1] - self.cache_ns
        drop = max(bisect.bisect_left(edge.stamps, oldest), len(edge.stamps) - MAX_SAMPLES)
        if drop > 0:
            del edge.stamps[:drop], edge.poses[:drop]

    @staticmethod
    def _maybe_restart(edge: _Edge, stamp_ns: int, pose: Sample) -> None:
        """A sample older than ``edge``'s window: kept aside; ``JUMP_SAMPLES`` of them in a row,
        each newer than the last, replace the edge's history (time jumped back)."""
        if edge.restart and stamp_ns <= edge.restart[-1][0]:
            edge.restart.clear()
        edge.restart.append((stamp_ns, pose))
        if len(edge.restart) >= JUMP_SAMPLES:
            edge.stamps[:] = [s for s, _ in edge.restart]
            edge.poses[:] = [p for _, p in edge.restart]
            edge.restart.clear()

    def clear_dynamic(self) -> None:
        """Forget every dynamic edge's samples (static ones stay): the clock jumped back."""
        with self._lock:
            self._edges = {c: e for c, e in self._edges.items() if e.static}

    def lookup(self, target: str, source: str, stamp_ns: int, wait_s: float = 0.0) -> np.ndarray:
        """target_from_source (4, 4) at ``stamp_ns`` (0: the latest of every edge).

        ``wait_s``: while an edge has no sample at or after the stamp yet, wait up to this long
        for one (odometry of an image's moment often arrives just after the image); frames that
        are not connected fail at once. Raises TransformLookupError.
        """
        deadline = time.monotonic() + wait_s
        with self._lock:
            while True:
                try:
                    return self._lookup(target, source, stamp_ns)
                except NotYetError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise
                    self._added.wait(left)

    def _lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        if target == source:
            return np.eye(4)
        up_source, up_target = self._chain(source), self._chain(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            raise TransformLookupError(
                f"no transform between {source!r} and {target!r}: they are not connected "
                f"(known frames: {', '.join(sorted(self._frames())) or 'none'})"
            )
        root_from_source = self._to(up_source, common, stamp_ns)
        root_from_target = self._to(up_target, common, stamp_ns)
        return np.linalg.inv(root_from_target) @ root_from_source

    def _chain(self, frame: str) -> list[str]:
        """[frame, its parent, ...] up to the root."""
        chain = [frame]
        while chain[-1] in self._edges:
            if len(chain) > MAX_DEPTH:
                raise TransformLookupError(f"the parents of {frame!r} form a loop")
            chain.append(self._edges[chain[-1]].parent)
        return chain

    def _to(self, chain: list[str], ancestor: str, stamp_ns: int) -> np.ndarray:
        """ancestor_from_frame along ``chain`` (frame first)."""
        pose = np.eye(4)
        for frame in chain:
            if frame == ancestor:
                return pose
            pose = self._edge_at(frame, stamp_ns) @ pose
        raise AssertionError("the ancestor is on the chain")

    def _edge_at(self, child: str, stamp_ns: int) -> np.ndarray:
        edge = self._edges[child]
        if edge.static or stamp_ns == 0:
            return _pose(edge, -1)
        i = bisect.bisect_left(edge.stamps, stamp_ns)
        if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
            return _pose(edge, i)
        if i == 0 or i == len(edge.stamps):
            side = "before the oldest" if i == 0 else "after the latest"
            known = edge.stamps[0] if i == 0 else edge.stamps[-1]
            late = i > 0 and stamp_ns - known <= LATE_S * 1e9
            error = NotYetError if late else TransformLookupError
            raise error(
                f"{edge.parent} -> {child} at {stamp_ns} is {side} sample ({known}, "
                f"{abs(stamp_ns - known) / 1e9:.3f} s away): no extrapolation"
            )
        t0, t1 = edge.stamps[i - 1], edge.stamps[i]
        return interpolate_pose(_pose(edge, i - 1), _pose(edge, i), (stamp_ns - t0) / (t1 - t0))

    def _frames(self) -> set[str]:
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def frames(self) -> set[str]:
        """Every frame named so far."""
        with self._lock:
            return self._frames()


def _pose(edge: _Edge, i: int) -> np.ndarray:
    """The edge's ``i``-th sample as a (4, 4) pose (converted once, in place)."""
    sample = edge.poses[i]
    if isinstance(sample, tuple):
        sample = edge.poses[i] = pose_from_checked_xyzw(*sample)
    return sample
