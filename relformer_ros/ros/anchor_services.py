"""The node's anchor services: ``add_anchor``, ``remove_anchor``, ``clear_anchors``,
``save_anchors``, ``load_anchors`` and ``localize`` (docs/node.md, Services).

``AnchorServices`` is a part of ``LocalizerNode`` (a mixin): the handlers read the node's
latest frame, camera, matched poses and depth, and its settings, and answer in the response
(``LocalizerNode._guarded`` turns an unexpected exception into a failed one).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from relformer_interfaces.srv import AddAnchor, LoadAnchors, Localize, RemoveAnchor, SaveAnchors
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from relformer_ros.localizer.anchor_store import (
    AnchorPathError,
    ensure_directory,
    resolve_in_store,
)
from relformer_ros.localizer.anchors import Anchor, AnchorError
from relformer_ros.localizer.geometric.depth import DepthError, depth_problem
from relformer_ros.localizer.localizer import Localized
from relformer_ros.localizer.persistence import AnchorFileError
from relformer_ros.localizer.preprocess import ImageError, other_aspect
from relformer_ros.ros import conversions
from relformer_ros.ros.camera_frame import Frame, describe_camera, describe_depth
from relformer_ros.ros.conversions import ConversionError


class AnchorServices:
    """The service handlers of ``LocalizerNode`` (which provides every attribute they use)."""

    def _request_frame(self, image: Image) -> tuple[Frame, str]:
        """The frame add_anchor encodes and where it is from: the request's image, or the latest
        frame when the request has none (ConversionError saying why neither can be used)."""
        if conversions.is_empty(image):
            with self._frame_lock:
                frame = self._latest
            if frame is None:
                raise ConversionError(
                    f"no image in the request and none received yet on {self._image_topic}"
                )
            return self._fit_camera(frame), "latest"
        try:
            if image.header.frame_id:  # an empty one is unsaid: taken
                self._check_camera_frame(image.header.frame_id)
            rgb = conversions.image_to_rgb(image, self.settings.max_image_pixels)
            stamp_ns = conversions.time_to_ns(image.header.stamp)
        except ConversionError as e:
            raise ConversionError(f"request image: {e}") from None
        frame = Frame(rgb, stamp_ns, None, time.monotonic(), image.header.frame_id)
        return self._fit_camera(frame), "request"

    def _fit_camera(self, frame: Frame) -> Frame:
        """``frame`` with camera_info's camera when it has none (a frame of before the first
        camera_info, a request image): as it is at its size, scaled at another size of the same
        aspect ratio (a downscaled image); none for another aspect ratio (another camera)."""
        with self._frame_lock:
            intr, undistortion = self._intrinsics, self._undistortion
        if frame.intrinsics is not None or intr is None:
            return frame
        w, h = frame.rgb.shape[1], frame.rgb.shape[0]
        if (w, h) != (intr.width, intr.height):
            if other_aspect(w, h, intr):
                return frame  # not from the camera of camera_info
            intr = intr.scaled(w, h)
            undistortion = None if undistortion is None else undistortion.resized(w, h)
        return dataclasses.replace(frame, intrinsics=intr, undistortion=undistortion)

    def _srv_add_anchor(self, req: AddAnchor.Request, res: AddAnchor.Response) -> None:
        res.success, res.anchor_id = False, 0
        try:
            frame, source = self._request_frame(req.image)
            unknown = self._unknown_camera(frame)
            if unknown:
                raise ConversionError(unknown)
            pose, pose_from = self._request_pose(req.pose, frame.stamp_ns)
            depth, depth_from = self._request_depth(req.depth, frame)
        except ConversionError as e:
            res.message = str(e)
            return
        try:
            # the response comes after the commit; its matches and map points follow on the
            # map thread
            anchor, evicted = self.localizer.add_anchor(
                frame.pinhole_rgb,
                pose,
                self.settings.map_frame,
                stamp_ns=frame.stamp_ns,
                intrinsics=frame.intrinsics,
                depth=depth,
                wait=False,
            )
        except DepthError as e:
            res.message = f"depth: {e}"
            return
        except (AnchorError, ImageError) as e:
            res.message = str(e)
            return
        res.success, res.anchor_id = True, anchor.id
        depth_text = depth_from
        if depth is not None:
            depth_text += f": {describe_depth_points(anchor)}"
        res.message = (
            f"anchor {anchor.id} added: {describe_image(frame, source)}"
            f", intrinsics {describe_camera(frame.intrinsics, frame.undistortion, self._images)}"
            f", pose from {pose_from}, depth {depth_text}"
            + (f"; removed {evicted}" if evicted else "")
        )
        warnings = [
            w
            for w in (
                self._assumed_camera(frame),
                self._depth_problem(depth),
                self.localizer.view_conflict(anchor),
            )
            if w
        ]
        if warnings:  # two call sites: rclpy ties a log call site to one severity
            res.message += "".join(f"; WARNING: {w}" for w in warnings)
            self._log.warning(res.message)
        else:
            self._log.info(res.message)

    def _depth_problem(self, depth: np.ndarray | None) -> str:
        """A warning for a depth image that gave the anchor few or no depth points."""
        if depth is None:
            return ""
        return depth_problem(depth, self.localizer.cfg.geometry.depth_range_m)

    def _request_pose(self, pose: PoseStamped, stamp_ns: int) -> tuple[np.ndarray, str]:
        """An add_anchor request's pose and where it is from: the request's, or with an empty
        ``frame_id`` the anchor_pose matched to the image stamp (ConversionError why not)."""
        s = self.settings
        if pose.header.frame_id:
            try:
                matrix, _, _ = conversions.pose_stamped_to_matrix(
                    pose, s.map_frame, s.max_coordinate_m
                )
            except ConversionError as e:
                raise ConversionError(f"request pose: {e}") from None
            return matrix, "request"
        match = self._poses.match(stamp_ns, round(s.time_tolerance_s * 1e9))
        if match is None:
            raise ConversionError(
                f"no pose in the request (empty frame_id) and no anchor_pose within "
                f"{s.time_tolerance_s} s of the image stamp {stamp_ns}"
            )
        return match[0], f"anchor_pose at {match[1]}"

    def _request_depth(self, depth: Image, frame: Frame) -> tuple[np.ndarray | None, str]:
        """An add_anchor request's depth, as the frame's pinhole camera sees it, and where it is
        from: the request's, or when it has none depth_topic's matched to the image stamp."""
        rgb = frame.rgb
        if conversions.is_empty(depth):
            metres, depth_from = self._matched_depth(frame.stamp_ns, rgb)
            return frame.pinhole_depth(metres), depth_from
        try:
            size = (rgb.shape[1], rgb.shape[0])
            metres = conversions.depth_to_metres(depth, size, self.settings.max_image_pixels)
            return frame.pinhole_depth(metres), f"request ({describe_depth(depth)})"
        except ConversionError as e:
            raise ConversionError(f"request depth: {e}") from None

    def _unknown_camera(self, frame: Frame) -> str:
        """Why ``frame`` cannot become an anchor or be localized, or "": camera_info describes
        another image size, so its camera is unknown (the geometric stage triangulates and
        solves with the anchor's intrinsics; a guessed camera gives poses decimetres off, or
        metres, with a σ that does not say so)."""
        with self._frame_lock:
            known = self._intrinsics
        relformer_only = self.settings.geometry.mode == "relformer"  # resize + crop then
        if frame.intrinsics is not None or known is None or relformer_only:
            return ""
        w, h = frame.rgb.shape[1], frame.rgb.shape[0]
        return (
            f"the image is {w}x{h} but camera_info's camera is {known.width}x{known.height}, "
            "another aspect ratio: its intrinsics are unknown; send an image of camera_info's "
            "camera (at its size or scaled)"
        )

    def _assumed_camera(self, frame: Frame) -> str:
        """A warning for an anchor made without any camera_info (the 7-Scenes camera at its
        size is assumed), or "" when its camera is known or no geometry runs."""
        if frame.intrinsics is not None or self.settings.geometry.mode == "relformer":
            return ""
        w, h = frame.rgb.shape[1], frame.rgb.shape[0]
        return (
            f"no camera_info received yet on {self.resolve_topic_name('camera_info')}: the "
            f"7-Scenes camera at {w}x{h} is assumed, and the geometric poses against this "
            "anchor are only as right as that guess; publish camera_info first"
        )

    def _srv_remove_anchor(self, req: RemoveAnchor.Request, res: RemoveAnchor.Response) -> None:
        try:
            self.localizer.remove_anchor(int(req.anchor_id), wait=False)
        except AnchorError as e:
            res.success, res.message = False, str(e)
            return
        res.success, res.message = True, f"anchor {req.anchor_id} removed"
        self._log.info(res.message)

    def _srv_clear_anchors(self, req: Trigger.Request, res: Trigger.Response) -> None:
        n = self.localizer.clear_anchors()
        self._publish_markers(force=True)
        res.success, res.message = True, f"removed {n} anchors"
        self._log.info(res.message)

    def _anchor_path(self, requested: str, must_exist: bool) -> pathlib.Path:
        """The file a save/load request names (AnchorFileError why it may not): an empty path
        is the operator's anchor_file, any other must lie in the anchor store."""
        s = self.settings
        if not requested.strip():
            path = s.anchor_file_path()
            if path is None:
                raise AnchorPathError("no path in the request and anchor_file is empty")
            if not must_exist:
                self._ensure_store_for(path)
            return path
        store = s.anchor_store()
        if not must_exist:
            ensure_directory(store)
        return resolve_in_store(store, requested, must_exist)

    def _ensure_store_for(self, path: pathlib.Path) -> None:
        """Before a save to ``path``: the anchor store, created private, when ``path`` is in it
        (the write itself would create it as any folder)."""
        store = self.settings.anchor_store()
        if path.is_relative_to(store):
            ensure_directory(store)

    def _srv_save_anchors(self, req: SaveAnchors.Request, res: SaveAnchors.Response) -> int | None:
        """Save; the anchors in the file (changes during the save are not in it)."""
        try:
            path = self._anchor_path(req.path, must_exist=False)
            res.path = str(path)
            # written without the anchors' lock: frames and the other services carry on
            _, saved = self.localizer.save_snapshot(path)
        except AnchorFileError as e:
            res.success, res.message = False, str(e)
            return None
        res.success = True
        res.message = f"saved {saved} anchors to {path}"
        self._log.info(res.message)
        return saved

    def _srv_load_anchors(self, req: LoadAnchors.Request, res: LoadAnchors.Response) -> int | None:
        """Load; the anchors the file held."""
        try:
            path = self._anchor_path(req.path, must_exist=True)
            res.path = str(path)
            said: list[str] = []  # this call's, whatever other loads run beside it
            n = self.localizer.load(path, reencode=req.reencode, notes=said)
        except AnchorFileError as e:
            res.success, res.message = False, f"{e}; the anchors are unchanged"
            return None
        self._publish_markers(force=True)
        self._settle_heap("anchors loaded")
        notes = "".join(f"; {note}" for note in said)
        res.success, res.message = True, f"loaded {n} anchors from {path}{notes}"
        self._log.info(res.message)
        return n

    def _request_camera(self, info: CameraInfo, frame: Frame) -> Frame:
        """The frame of a localize request with its camera: the request's camera_info, else
        the frame's own."""
        if info.width == 0 or info.height == 0 or not any(info.k):
            return frame
        try:
            intr, undistortion = conversions.camera_info_to_camera(
                info, self._images, self.settings.max_image_pixels
            )
        except ConversionError as e:
            raise ConversionError(f"request camera_info: {e}") from None
        if (intr.width, intr.height) != (frame.rgb.shape[1], frame.rgb.shape[0]):
            raise ConversionError(
                f"request camera_info is {intr.width}x{intr.height}, the image "
                f"{frame.rgb.shape[1]}x{frame.rgb.shape[0]}"
            )
        return dataclasses.replace(frame, intrinsics=intr, undistortion=undistortion)

    def _srv_localize(self, req: Localize.Request, res: Localize.Response) -> None:
        res.success = False
        try:
            frame, source = self._request_frame(req.image)
            frame = self._request_camera(req.camera_info, frame)
            unknown = self._unknown_camera(frame)
            if unknown:  # a guessed camera: a confident pose metres off
                raise ConversionError(f"{unknown}, or give its camera_info in the request")
            intr, rgb = frame.intrinsics, frame.pinhole_rgb
            with self._localize_lock:  # waits for the stream's frame in progress, if any
                result = self.localizer.localize(rgb, intr, frame.stamp_ns, stream=False)
        except (ConversionError, ImageError) as e:
            res.message = str(e)
            return
        res.anchor_ids = [int(i) for i in result.anchor_ids]
        res.similarities = [float(v) for v in result.similarities]
        if not isinstance(result, Localized):
            res.message = f"not localized: {result.reason}"
            return
        try:
            res.pose = conversions.matrix_to_pose_with_covariance(
                result.world_from_cam,
                result.covariance,
                result.frame_id,
                conversions.ns_to_time(result.stamp_ns),
            )
        except ConversionError as e:  # a degenerate pose: refused like the stream's
            res.message = f"not localized: pose not representable: {e}"
            return
        res.success, res.method = True, result.method
        res.num_inliers, res.num_matches = result.num_inliers, result.num_matches
        res.geometric_reason = result.geometric_reason
        camera = describe_camera(intr, frame.undistortion, self._images)
        res.message = (
            f"localized ({result.method}) the {describe_image(frame, source)}, intrinsics {camera}"
        )


def describe_image(frame: Frame, source: str) -> str:
    """Which image a request used and its size; the latest frame's age too (an empty request
    image takes the latest accepted frame, however long ago it came)."""
    text = f"{source} image {frame.rgb.shape[1]}x{frame.rgb.shape[0]}"
    if source == "latest":
        text += f", received {time.monotonic() - frame.received:.1f} s ago"
    return text


def describe_depth_points(anchor: Anchor) -> str:
    """How many of the anchor's keypoints got a 3D point from its depth image."""
    points = anchor.depth_points
    n = 0 if points is None else int(np.isfinite(points[:, 0]).sum())
    total = 0 if anchor.local_features is None else len(anchor.local_features)
    return f"{n}/{total} keypoints with a depth point"
