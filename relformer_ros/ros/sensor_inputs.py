"""The node's sensor inputs: image, image/compressed, camera_info, depth, anchor_pose and
initialpose callbacks, the checks a frame passes before it becomes the latest (header, stamp,
pixel budget, aspect, the twin of the frame before), and the throttled warnings of bad input.

A mixin of ``LocalizerNode`` (``node``), as ``AnchorServices`` is: it uses the node's settings,
locks, counters (``stats``), mailbox and histories, which the node creates.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from relformer_ros.localizer.preprocess import ImageError, check_image, other_aspect
from relformer_ros.localizer.prior import PosePrior
from relformer_ros.ros import conversions
from relformer_ros.ros.camera_frame import Frame, describe_camera, describe_depth
from relformer_ros.ros.conversions import ConversionError
from relformer_ros.ros.tf_listener import tf_frame

LOG_REPEAT_S = 5.0
"""An identical warning is logged again only after this long (with the count in between)."""
TAKEN_STAMPS = 8
"""The stamps of this many frames taken last are remembered: a frame of one of them is a twin
(one stream on image and image/compressed, the compressed one lagging a frame or more behind)."""
CAMERA_FLIPS = 3
"""Changes of camera_info's camera within LOG_REPEAT_S that make a warning (not a line each)."""
_NUMBERS = re.compile(r"\d+(?:\.\d+)?")
"""The numbers of a warning, left out to tell its kind (``_warn_input``)."""


def _without_subject(what: str, error: str) -> str:
    """``error`` with a leading ``what`` dropped: conversion errors often name their input
    ("camera_info: K ...", "depth image 400x300 ..."), and the node says it first."""
    for separator in (": ", " "):
        if error.startswith(what + separator):
            return error[len(what) + len(separator) :]
    return error


def _on_other_topic(seen: Iterable[tuple[int, str]], stamp_ns: int, what: str) -> bool:
    """Whether a frame of ``stamp_ns`` came on another input than ``what`` among ``seen``."""
    return any(s == stamp_ns and on != what for s, on in seen)


class SensorInputs:
    """The input callbacks and checks of ``LocalizerNode``."""

    # -- logging -----------------------------------------------------------------------------
    def _warn_input(self, message: str) -> None:
        """Log a bad-input warning; one of the same kind (the text with its numbers left out:
        a stale stamp's age, a size) again only every LOG_REPEAT_S seconds."""
        now = time.monotonic()
        kind = _NUMBERS.sub("#", message)
        with self._repeats_lock:
            last, suppressed = self._repeats.get(kind, (-np.inf, 0))
            if now - last < LOG_REPEAT_S:
                self._repeats[kind] = (last, suppressed + 1)
                return
            self._repeats[kind] = (now, 0)
            if len(self._repeats) > 256:
                self._repeats = {kind: (now, 0)}
        if suppressed:
            message += f" ({suppressed} more like this in the last {now - last:.0f} s)"
        self._log.warning(message)

    def _reject(
        self, what: str, error: str, twin: bool = False, stamp_ns: int | None = None
    ) -> None:
        """A frame not taken: logged (throttled) and counted; a ``twin`` (of one taken on the
        other topic, or of one rejected there: ``stamp_ns`` among the last rejected) is not
        counted towards "every frame rejected" (one bad camera frame on image and
        image/compressed is one; a driver repeating one stamp on one topic is not a twin)."""
        if stamp_ns is not None:
            with self._frame_lock:
                twin = twin or _on_other_topic(self._rejected_stamps, stamp_ns, what)
                self._rejected_stamps.append((stamp_ns, what))
        error = _without_subject(what, error)
        self.stats.on_rejected(f"{what}: {error}", twin=twin)
        self._warn_input(f"{what} dropped: {error}")

    def _refuse(self, what: str, error: str) -> None:
        """Input other than a frame not used (the previous good one stays): log and count."""
        error = _without_subject(what, error)
        self.stats.on_refused(f"{what}: {error}")
        self._warn_input(f"{what} ignored: {error}")

    # -- inputs ------------------------------------------------------------------------------
    def _check_camera_frame(self, frame_id: str) -> None:
        """ConversionError unless ``frame_id`` is ``camera_frame`` (any when that is empty; a
        leading slash ignored, as tf2 does)."""
        camera_frame = self.settings.camera_frame
        if camera_frame and tf_frame(frame_id) != camera_frame:
            raise ConversionError(f"frame_id {frame_id!r} is not the camera frame {camera_frame!r}")

    def _check_image_header(self, frame_id: str, stamp_ns: int) -> None:
        s = self.settings
        self._check_camera_frame(frame_id)
        if stamp_ns == 0:  # a pose, its TF and odometry lookups need the time of the image
            raise ConversionError("no stamp: header.stamp is 0 (the driver did not stamp it)")
        now_ns = self.get_clock().now().nanoseconds
        if now_ns <= 0:  # sim time before the first /clock: nothing to compare with
            return
        age_s = (now_ns - stamp_ns) / 1e9
        if s.max_image_age_s > 0 and age_s > s.max_image_age_s:
            raise ConversionError(
                f"stale stamp: {age_s:.3f} s older than the node clock (max_image_age_s "
                f"{s.max_image_age_s})"
            )
        if s.max_future_s > 0 and -age_s > s.max_future_s:
            raise ConversionError(
                f"stamp from the future: {-age_s:.3f} s ahead of the node clock (max_future_s "
                f"{s.max_future_s})"
            )

    def _accept_frame(
        self, what: str, convert: Callable[[], np.ndarray], header: Any, nbytes: int
    ) -> None:
        now = time.monotonic()
        self.stats.on_received(now)
        stamp_ns = None
        try:
            stamp_ns = conversions.time_to_ns(header.stamp)
            self.stats.on_stamp(stamp_ns, nbytes)  # before any refusal: it arrived
            self._check_image_header(header.frame_id, stamp_ns)
            with self._frame_lock:
                taken_on = self._taken_on(stamp_ns)
            if taken_on is not None:  # before decoding it: a frame of that stamp was taken
                self._reject(what, self._repeat_error(), twin=taken_on != what)
                return
            rgb = check_image(convert())
        except (ConversionError, ImageError) as e:  # never the latest frame, never localized
            self._reject(what, str(e), stamp_ns=stamp_ns)
            return
        with self._frame_lock:
            intr, undistortion = self._intrinsics, self._undistortion
        if intr is not None and other_aspect(rgb.shape[1], rgb.shape[0], intr):
            self._reject(  # refused now: the localizer would refuse it only once it has anchors
                what,
                f"{rgb.shape[1]}x{rgb.shape[0]} is not of camera_info's camera "
                f"{intr.width}x{intr.height} (another aspect ratio)",
                stamp_ns=stamp_ns,
            )
            return
        if undistortion is not None and rgb.shape[:2] != (intr.height, intr.width):
            self._reject(
                what,
                f"image {rgb.shape[1]}x{rgb.shape[0]} is not of the calibrated "
                f"camera {intr.width}x{intr.height} (camera_info)",
                stamp_ns=stamp_ns,
            )
            return
        frame = Frame(rgb, stamp_ns, intr, now, header.frame_id, undistortion)
        if not self._take_latest(what, frame):
            return
        self.stats.on_taken(now)
        if self._mailbox.put(frame):
            self.stats.on_dropped()

    def _take_latest(self, what: str, frame: Frame) -> bool:
        """Make ``frame`` the latest, unless it has the stamp of one of the last frames taken
        (``TAKEN_STAMPS``: one stream on both ``image`` and ``image/compressed``, a driver
        repeating its stamp: it would be localized and published twice), which is rejected;
        one stamped before the latest is taken, with a warning (its pose is published out of
        order). Whether it was taken."""
        with self._frame_lock:
            last = None if self._latest is None else self._latest.stamp_ns
            taken_on = self._taken_on(frame.stamp_ns)
            if taken_on is None:
                self._latest = frame
                self._taken_stamps.append((frame.stamp_ns, what))
        if taken_on is not None:  # its twin was taken while this one was being decoded
            self._reject(what, self._repeat_error(), twin=taken_on != what)
            return False
        if last is not None and frame.stamp_ns < last:
            self._warn_input(
                f"image stamps went back {(last - frame.stamp_ns) / 1e9:.3f} s (a driver's clock "
                "reset? a replay started over?): its poses are published out of order"
            )
        return True

    def _taken_on(self, stamp_ns: int) -> str | None:
        """The input ("image", "compressed image") on which a frame of ``stamp_ns`` was taken
        among the last ``TAKEN_STAMPS``, or None (see ``_take_latest``); with ``_frame_lock``
        held."""
        return next((on for s, on in self._taken_stamps if s == stamp_ns), None)

    def _repeat_error(self) -> str:
        both = (
            " (one stream on image and image/compressed?)" if self.settings.use_compressed else ""
        )
        return f"the stamp of a frame taken already{both}: not localized twice"

    def _on_image(self, msg: Image) -> None:
        budget = self.settings.max_image_pixels
        self._accept_frame(
            "image", lambda: conversions.image_to_rgb(msg, budget), msg.header, len(msg.data)
        )

    def _on_compressed(self, msg: CompressedImage) -> None:
        budget = self.settings.max_image_pixels
        self._accept_frame(
            "compressed image",
            lambda: conversions.compressed_to_rgb(msg, budget),
            msg.header,
            len(msg.data),
        )

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self._check_camera_frame(msg.header.frame_id)
            intr, undistortion = conversions.camera_info_to_camera(
                msg, self._images, self.settings.max_image_pixels
            )
        except ConversionError as e:  # the previous good camera_info stays in force
            self._refuse("camera_info", str(e))
            return
        with self._frame_lock:
            changed = intr != self._intrinsics or undistortion is not self._undistortion
            self._intrinsics, self._undistortion = intr, undistortion
        if changed:
            self._camera_changed(describe_camera(intr, undistortion, self._images))

    def _camera_changed(self, camera: str) -> None:
        """Log a new camera once; one that keeps changing (two drivers on one topic, a
        calibration flipping) as a throttled warning instead of a line per message."""
        now = time.monotonic()
        changes = self._camera_changes
        changes.append(now)
        while changes and now - changes[0] > LOG_REPEAT_S:
            changes.popleft()
        if len(changes) < CAMERA_FLIPS:  # a new camera, or a change back (a size switched)
            self._log.info(f"camera intrinsics: {camera}")
        else:
            self._warn_input(
                f"camera_info: the camera changed {len(changes)} times in {LOG_REPEAT_S:g} s "
                f"(two drivers on one topic? a calibration flipping?); now {camera}"
            )

    def _on_anchor_pose(self, msg: PoseStamped) -> None:
        try:
            pose, _, stamp_ns = conversions.pose_stamped_to_matrix(
                msg, self.settings.map_frame, self.settings.max_coordinate_m
            )
        except ConversionError as e:
            self._refuse("anchor_pose", str(e))
            return
        self._poses.add(stamp_ns, pose)

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        """An operator's "the robot is about here": retrieval keeps to the anchors near it until
        a geometric fix (``localizer.prior``)."""
        s = self.settings
        try:
            pose, _, stamp_ns = conversions.pose_stamped_to_matrix(
                msg, s.map_frame, s.max_coordinate_m
            )
            cov = np.asarray(msg.pose.covariance, np.float64).reshape(6, 6)
            if not np.all(np.isfinite(cov)):
                raise ConversionError("the covariance is not finite")
            if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
                raise ConversionError("the covariance is not symmetric")
            lowest = float(np.linalg.eigvalsh(cov).min())
            if lowest < -1e-9 * max(1.0, float(np.abs(cov).max())):  # e.g. a negative variance
                raise ConversionError(
                    f"the covariance is not positive semi-definite (eigenvalue {lowest:.3g})"
                )
            prior = PosePrior(
                pose[:3, 3], cov[:3, :3], s.prior_radius_m, s.prior_gate_sigmas, stamp_ns
            )
        except (ConversionError, ValueError) as e:
            self._refuse("initialpose", str(e))
            return
        self.localizer.set_prior(prior)
        if self._map_odom is not None and s.base_frame:  # RViz's pose is of the robot base
            self._map_odom.on_initial_pose(pose, s.base_frame, stamp_ns)
        self._log.info(
            f"initialpose at {np.round(pose[:3, 3], 3).tolist()}: {self.localizer.prior_state()}"
        )

    def _on_depth(self, msg: Image) -> None:
        # kept as the message: only the few frames that become anchors are ever converted
        s = self.settings
        try:
            self._check_camera_frame(msg.header.frame_id)
            stamp_ns = conversions.time_to_ns(msg.header.stamp)
            # an oversized one is not kept for later either (DEPTH_HISTORY of them)
            conversions.check_pixels(msg.width, msg.height, s.max_image_pixels, "depth image")
        except ConversionError as e:
            self._refuse("depth image", str(e))
            return
        self._depths.add(stamp_ns, msg)
        with self._frame_lock:
            self._depth_counts["received"] += 1

    def _matched_depth(self, stamp_ns: int, rgb: np.ndarray) -> tuple[np.ndarray | None, str]:
        """(metres, what it is) of the depth_topic image matched to ``stamp_ns``; (None, why
        there is none) without a match. ConversionError for a matched image that is unusable."""
        if not self._depth_topic:
            return None, "none"
        tolerance_s = self.settings.time_tolerance_s
        wait_s = self.settings.depth_wait_s
        match = self._depths.match(stamp_ns, round(tolerance_s * 1e9), wait_s=wait_s)
        if match is None:
            return None, f"none (no depth image within {tolerance_s} s on {self._depth_topic})"
        msg, depth_stamp = match
        try:
            size = (rgb.shape[1], rgb.shape[0])
            depth = conversions.depth_to_metres(msg, size, self.settings.max_image_pixels)
        except ConversionError as e:
            where = f"depth image at {depth_stamp} on {self._depth_topic}"
            raise ConversionError(f"{where}: {e}") from None
        return depth, f"{self._depth_topic} at {depth_stamp} ({describe_depth(msg)})"
