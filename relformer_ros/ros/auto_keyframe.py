"""``auto_keyframe``: a processed frame becomes an anchor when the anchor_pose of its stamp is
far enough from every anchor (``Localizer.should_add_keyframe``); a frame whose pose has not come
yet waits for it. A mixin of ``LocalizerNode`` (``node``), run on its worker thread.
"""

from __future__ import annotations

import numpy as np

from relformer_ros.localizer.anchors import AnchorError
from relformer_ros.localizer.geometric.depth import DepthError
from relformer_ros.localizer.preprocess import ImageError
from relformer_ros.ros.anchor_services import describe_depth_points
from relformer_ros.ros.camera_frame import Frame
from relformer_ros.ros.conversions import ConversionError

KEYFRAME_WAITING = 4
"""With auto_keyframe, how many processed frames without their anchor_pose yet are kept to be
tried again when it comes (after its image, as a bag or SLAM publishes it)."""


class AutoKeyframes:
    """The keyframing of ``LocalizerNode`` (``auto_keyframe``)."""

    def _maybe_add_keyframe(self, frame: Frame) -> None:
        """Make ``frame`` an anchor if its anchor_pose is far enough from every anchor. A frame
        whose pose has not arrived yet waits (the last ``KEYFRAME_WAITING``) and is tried again
        after the next frames: a bag writes each pose after its image, and SLAM publishes a
        pose after it has seen the image."""
        tolerance_ns = round(self.settings.time_tolerance_s * 1e9)
        candidates = [*self._keyframe_waiting, frame]  # oldest first; only this thread's
        found = [(c, *self._keyframe_pose(c, tolerance_ns)) for c in candidates]
        waiting = [c for c, _, final in found if not final][-KEYFRAME_WAITING:]
        self._keyframe_waiting = waiting
        for candidate, pose, _ in found:
            if pose is not None and not any(candidate is w for w in waiting):
                self._add_keyframe(candidate, pose)  # final, or too old to wait: as it is

    def _keyframe_pose(self, frame: Frame, tolerance_ns: int) -> tuple[np.ndarray | None, bool]:
        """(the anchor_pose nearest to ``frame``'s stamp within the tolerance, or None; whether
        that is final): it is once a pose at or after the stamp has come (poses come in stamp
        order), since a nearer one may still come until then."""
        match = self._poses.match(frame.stamp_ns, tolerance_ns)
        newest = self._poses.newest_stamp()
        final = newest is not None and newest >= frame.stamp_ns
        return (None if match is None else match[0]), final

    def _add_keyframe(self, frame: Frame, world_from_cam: np.ndarray) -> None:
        if not self.localizer.should_add_keyframe(world_from_cam):
            return
        frame = self._fit_camera(frame)  # a frame of before the first camera_info
        unknown = self._unknown_camera(frame)
        if unknown:
            self._keyframe_refused(unknown)
            return
        assumed = self._assumed_camera(frame)
        if assumed:
            self._warn_input(f"keyframe: {assumed}")
        try:
            depth, depth_from = self._matched_depth(frame.stamp_ns, frame.rgb)
            depth = frame.pinhole_depth(depth)
        except ConversionError as e:  # the keyframe is still worth having, without depth
            self._warn_input(f"keyframe added without depth: {e}")
            depth, depth_from = None, "none (unusable)"
        if depth is None and self._depth_topic:
            self._warn_input(f"keyframe depth: {depth_from}")
        try:
            anchor, evicted = self.localizer.add_anchor(
                frame.pinhole_rgb,
                world_from_cam,
                stamp_ns=frame.stamp_ns,
                intrinsics=frame.intrinsics,
                depth=depth,
                wait=False,
            )
        except (AnchorError, ImageError, DepthError) as e:
            self._keyframe_refused(str(e))
            return
        if depth is not None:
            with self._frame_lock:
                self._depth_counts["keyframes"] += 1
            problem = self._depth_problem(depth)
            if problem:
                self._warn_input(f"keyframe depth: {problem}")
        self._log.info(
            f"keyframe: anchor {anchor.id} added ({len(self.localizer.buffer)} anchors"
            + (f", {evicted} removed" if evicted else "")
            + (
                f"; depth {describe_depth_points(anchor)} from {depth_from}"
                if depth is not None
                else ""
            )
            + ")"
        )

    def _keyframe_refused(self, why: str) -> None:
        """A keyframe that could not be added: logged (throttled), and counted in /diagnostics
        (``inputs_refused``, ``last_input_error``)."""
        self.stats.on_refused(f"keyframe not added: {why}")
        self._warn_input(f"keyframe not added: {why}")
