"""Adding and removing the Localizer's anchors: each anchor's features, descriptor, local
features and depth points are computed without the lock, committed under it with its covisible
neighbours, and its matches and map points recomputed after it on the map thread
(``wait=False``) or before the call returns. A mixin of ``Localizer`` (``localizer``), which
holds the buffer, the anchor map, the locks and the executors it uses.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Iterator, Sequence
from concurrent.futures import Future

import cv2
import numpy as np
import torch

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.transforms import denormalize_image
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.geometry.poses import check_rigid
from relformer_ros.localizer import rematch
from relformer_ros.localizer.anchor_file_io import anchor_view
from relformer_ros.localizer.anchors import Anchor, AnchorError
from relformer_ros.localizer.geometric.anchor_map import (
    AnchorMap,
    AnchorView,
    Pending,
    merge_pending,
)
from relformer_ros.localizer.geometric.depth import check_depth, depth_points
from relformer_ros.model.relformer import Features, ProjectedReference

logger = logging.getLogger(__name__)

QUAT_TOL = 1e-3
SAME_VIEW_SIMILARITY = 0.98
SAME_VIEW_APART = (1.0, 30.0)
"""Two anchors whose descriptors are this similar show the same view; posed further apart than
this (m, deg), one pose is likely wrong (``view_conflict``). Set for the shipped model on
synthetic rooms only (2026-12-25, 8 synthetic test rooms, 17,688 pairs of distinct frames: the
most similar pair was 0.976, and none at 0.95 or above lay more than 0.61 m apart; the same
image is 1.0): it catches an image added again, or a near copy, with another pose; real
repetitive places and other checkpoints were not measured."""


def check_pose(world_from_cam: np.ndarray) -> np.ndarray:
    """A finite rigid (4, 4) pose; raises AnchorError naming the problem."""
    try:
        return check_rigid(world_from_cam, "pose", atol=QUAT_TOL)
    except ValueError as e:
        raise AnchorError(str(e)) from None


def _log_failure(done: Future) -> None:
    """Log a map recompute that raised on the map thread (nobody waits for its result)."""
    error = done.exception()
    if error is not None:
        logger.error("map points not recomputed: %s", error, exc_info=error)


class AnchorEditing:
    """The anchor changes of ``Localizer``."""

    # -- anchors -----------------------------------------------------------------------------
    @torch.no_grad()
    def _encode(
        self, image: np.ndarray, intrinsics: Intrinsics | None
    ) -> tuple[Features, np.ndarray, torch.Tensor]:
        x = self.preprocess(image, intrinsics)
        feats = self.engine.extract(x[None], with_global=True)
        desc = feats.global_desc[0].double().numpy()
        desc = (desc / max(np.linalg.norm(desc), 1e-12)).astype(np.float32)
        return feats, desc, x

    def add_anchor(
        self,
        image: np.ndarray,
        world_from_cam: np.ndarray,
        frame_id: str | None = None,
        stamp_ns: int = 0,
        intrinsics: Intrinsics | None = None,
        depth: np.ndarray | None = None,
        wait: bool = True,
    ) -> tuple[Anchor, list[int]]:
        """Encode ``image`` and store it as an anchor; returns (anchor, ids evicted/replaced).

        ``depth``: an optional (H, W) float z-depth in metres aligned with ``image`` (0 or NaN:
        no reading); its keypoints then take their map points from it.
        ``wait``: return once the anchor is matched to its neighbours and the map points the
        change touches are recomputed; False returns after the commit (the anchor is retrieved
        at once; its matches and map points follow on the map thread, and the next change, a
        save or ``wait_for_map`` waits for them).
        Raises AnchorError / ImageError / DepthError (buffer unchanged) for bad poses, frames,
        images or depth.
        """
        frame_id = self.cfg.map_frame if frame_id is None else frame_id
        if frame_id != self.cfg.map_frame:
            raise AnchorError(
                f"anchor pose is in frame '{frame_id}', the map frame is '{self.cfg.map_frame}'"
            )
        pose = check_pose(world_from_cam)
        # everything slow runs without the lock (frames keep being localized meanwhile): the
        # model and the features before the commit, the matching and triangulation after it
        anchor, projected = self._prepare(image, pose, frame_id, stamp_ns, intrinsics, depth)
        link = None
        with self._committing():
            anchor = dataclasses.replace(anchor, id=self.buffer.new_id())
            before = self.buffer.stacked_ids, self.buffer.descriptors  # with the evicted ones
            evicted = self.buffer.add(anchor, projected)
            pending: Pending = {}
            rematches = []
            for anchor_id in evicted:
                rematches.append(rematch.plan(self.anchor_map, anchor_id, *before))
                pending = merge_pending(pending, self.anchor_map.unlink(anchor_id))
            if anchor.local_features is not None:
                link = anchor_view(anchor), self._covisible_views(anchor)
                pending = merge_pending(pending, self.anchor_map.insert(link[0]))
            anchor_map = self.anchor_map
        self._finish(anchor_map, pending, wait, link, rematches)
        return anchor, evicted

    @contextlib.contextmanager
    def _committing(self) -> Iterator[None]:
        """Takes ``_map_writer`` for a change and ``_lock`` for its commit; ``_map_writer``
        stays held for ``_finish`` to release, unless the commit raises."""
        self._map_writer.acquire()
        try:
            with self._lock:
                yield
        except BaseException:
            self._map_writer.release()
            raise

    def _finish(
        self,
        anchor_map: AnchorMap,
        pending: Pending,
        wait: bool,
        link: tuple[AnchorView, list[AnchorView]] | None = None,
        rematches: Sequence[rematch.Rematch | None] = (),
    ) -> None:
        """The rest of a change after its commit: re-choose the neighbours of the anchors
        added after those it removed (``rematches``), match ``link``'s new view to its chosen
        neighbours and link them (under the lock), recompute ``pending``'s map points, and
        release ``_map_writer``, which the caller took for the change; here (``wait``) or on
        the map thread."""

        def run() -> None:
            todo = pending
            try:
                for job in rematches:
                    if job is not None:
                        todo = merge_pending(todo, rematch.run(anchor_map, job, self._lock))
                if link is not None:
                    new, views = link
                    matched = [(v, anchor_map.verified_matches(v, new)) for v in views]
                    with self._lock:
                        todo = merge_pending(todo, anchor_map.link(new.id, matched)[1])
                anchor_map.recompute(todo)
            except BaseException:
                self._owe(anchor_map, todo)
                raise
            else:
                self._repay(anchor_map)
            finally:
                self._map_writer.release()

        if wait:
            run()
            return
        try:
            future = self._mapper.submit(run)
        except RuntimeError:  # the map thread is shut down (closing): finish the change here
            run()
            return
        future.add_done_callback(_log_failure)

    def _repay(self, anchor_map: AnchorMap) -> None:
        """Recompute the points a failed recompute of ``anchor_map`` left undone, once: if that
        raises too they are given up (logged), so a failure that repeats on those rows does not
        take every later change's points with it."""
        if self._owed is None:  # the common case, read without the lock: this thread runs at
            return  # nice +10, and preempted while holding the lock it would stall the frames
        with self._lock:
            owed, self._owed = self._owed, None
        if owed is None or owed[0] is not anchor_map:
            return
        try:
            anchor_map.recompute(owed[1])
        except Exception as e:
            with self._lock:
                self.map_failures += 1
            logger.error("map points of %d anchors not recomputed, given up: %s", len(owed[1]), e)

    def _owe(self, anchor_map: AnchorMap, todo: Pending) -> None:
        """Keep ``todo`` (with what was owed before) for the next change of ``anchor_map`` to
        recompute: this one raised."""
        with self._lock:
            self.map_failures += 1
            before = self._owed[1] if self._owed and self._owed[0] is anchor_map else {}
            self._owed = (anchor_map, merge_pending(before, todo))

    def wait_for_map(self, timeout_s: float = 60.0) -> bool:
        """Wait until no change is recomputing map points; False if ``timeout_s`` passed."""
        if not self._map_writer.acquire(timeout=timeout_s):
            return False
        self._map_writer.release()
        return True

    def _prepare(
        self,
        image: np.ndarray,
        pose: np.ndarray,
        frame_id: str,
        stamp_ns: int,
        intrinsics: Intrinsics | None,
        depth: np.ndarray | None,
    ) -> tuple[Anchor, ProjectedReference]:
        """(the anchor, id 0 until committed; its projected reference): the model, the local
        features, the depth points, the thumbnail and the kept image (no lock)."""
        feats, desc, x = self._encode(image, intrinsics)
        local = self.extractor(image, self._camera(image, intrinsics))
        points = None
        if depth is not None:
            geo = self.cfg.geometry
            points = depth_points(local, check_depth(depth, image.shape), pose, geo.depth_range_m)
        # the descriptor is kept separately (normalised, for retrieval)
        stored = dataclasses.replace(feats, global_desc=None).map(lambda t: t.to(self._dtype))
        anchor = Anchor(
            id=0,
            world_from_cam=pose,
            frame_id=frame_id,
            stamp_ns=int(stamp_ns),
            features=stored,
            descriptor=desc,
            thumbnail=cv2.resize(image, self.cfg.thumbnail_size, interpolation=cv2.INTER_AREA),
            intrinsics=intrinsics,
            image_png=self._png(x) if self.cfg.keep_images else b"",
            local_features=local,
            depth_points=points,
        )
        return anchor, self._project(stored)

    def _covisible_views(self, anchor: Anchor) -> list[AnchorView]:
        """The views of the anchors to match a new one with (``AnchorMap.covisible`` by pose
        and global descriptor), chosen under the lock at its commit, before it is in the map."""
        sims = self.buffer.descriptors @ anchor.descriptor
        similarity = dict(zip(self.buffer.stacked_ids.tolist(), sims.tolist(), strict=True))
        ids = self.anchor_map.covisible(anchor.world_from_cam, similarity)
        return [self.anchor_map.view(i) for i in ids]

    def _camera(self, image: np.ndarray, intrinsics: Intrinsics | None) -> Intrinsics:
        """The image's camera; without intrinsics, the 7-Scenes camera at its size (what the
        model's fallback preprocessing assumes too)."""
        h, w = image.shape[:2]
        return Intrinsics.seven_scenes(w, h) if intrinsics is None else intrinsics.scaled(w, h)

    @torch.no_grad()
    def _project(self, stored: Features) -> ProjectedReference:
        # kept in the compute precision when it is narrower than fp32 (bf16), else as stored
        proj = self.engine.project_reference(stored.map(lambda t: t.float()))
        dtype = self._dtype if self.engine.compute_dtype == torch.float32 else None
        return proj if dtype is None else proj.map(lambda t: t.to(dtype))

    def _png(self, x: torch.Tensor) -> bytes:
        cfg = self.model.cfg
        rgb = denormalize_image(x, cfg.normalization_mean, cfg.normalization_std)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        return buf.tobytes() if ok else b""

    def remove_anchor(self, anchor_id: int, wait: bool = True) -> Anchor:
        """Remove an anchor (AnchorError if there is none); ``wait`` as in ``add_anchor``."""
        with self._committing():
            before = self.buffer.stacked_ids, self.buffer.descriptors
            anchor = self.buffer.remove(anchor_id)
            job = rematch.plan(self.anchor_map, anchor_id, *before)
            pending = self.anchor_map.unlink(anchor_id)
            anchor_map = self.anchor_map
        self._finish(anchor_map, pending, wait, rematches=[job])
        return anchor

    def clear_anchors(self) -> int:
        with self._map_writer, self._lock:
            self.anchor_map.clear()
            return self.buffer.clear()

    def anchors(self) -> Iterator[Anchor]:
        with self._lock:
            return iter(list(self.buffer))

    def view_conflict(self, anchor: Anchor) -> str:
        """A warning when another anchor shows ``anchor``'s view (``SAME_VIEW_SIMILARITY``) from
        a pose further than ``SAME_VIEW_APART`` (an operator's typo, the pose of another
        frame, the same image added again with a new pose), else ""."""
        with self._lock:
            sims = self.buffer.descriptors @ np.asarray(anchor.descriptor, np.float32)
            same = (self.buffer.stacked_ids != anchor.id) & (sims >= SAME_VIEW_SIMILARITY)
            ids, sims = self.buffer.stacked_ids[same], sims[same]
            poses = self.buffer.world_from_anchor[same]
        for other_id, sim, other in zip(ids, sims, poses, strict=True):  # any of them
            dist = float(np.linalg.norm(other[:3, 3] - anchor.world_from_cam[:3, 3]))
            angle = float(rotation_error_deg(other[:3, :3], anchor.world_from_cam[:3, :3]))
            if dist > SAME_VIEW_APART[0] or angle > SAME_VIEW_APART[1]:
                return (
                    f"anchor {int(other_id)} shows the same view (descriptor similarity "
                    f"{sim:.2f}) from a pose {dist:.2f} m / {angle:.0f}° away: is one of the "
                    "two poses wrong?"
                )
        return ""

    def should_add_keyframe(self, world_from_cam: np.ndarray) -> bool:
        """True when the camera moved/rotated past the keyframe thresholds since the nearest
        anchor (or there is none)."""
        with self._lock:
            near = self.buffer.nearest(check_pose(world_from_cam))
        if near is None:
            return True
        _, dist, angle = near
        return dist > self.cfg.keyframe_distance_m or angle > self.cfg.keyframe_angle_deg
