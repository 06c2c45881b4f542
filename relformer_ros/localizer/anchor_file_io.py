"""Saving and loading a Localizer's anchors (``AnchorFileIO``, a part of ``Localizer``).

A save writes a snapshot of the anchors and their map without holding them (``persistence``);
a load checks every field of the file first (``anchor_checks``), brings the anchors to this
localizer (its storage precision, its model by re-encoding their kept images, its local-feature
backend by re-extracting them) and only then swaps them in, so a refused file changes nothing.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pathlib

import cv2
import numpy as np
import torch

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.anchor_checks import AnchorLayout, check_payload
from relformer_ros.localizer.anchors import Anchor
from relformer_ros.localizer.geometric.anchor_map import AnchorMap, AnchorView
from relformer_ros.localizer.persistence import (
    FEATURE_NAMES,
    AnchorFileError,
    AnchorSnapshot,
    anchors_from_payload,
    intrinsics_from_list,
    map_state_from_payload,
    read_anchor_file,
    save_anchors,
)

logger = logging.getLogger(__name__)


class AnchorFileIO:
    """The anchor-file methods of ``Localizer`` (which provides every attribute they use)."""

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Save the anchors atomically (``save_snapshot``); the path written."""
        return self.save_snapshot(path)[0]

    def save_snapshot(self, path: str | os.PathLike) -> tuple[pathlib.Path, int]:
        """Save the anchors atomically; (the path, how many anchors the file holds).

        The anchors are taken at one instant under the lock (references, no copy) and written
        without it: frames are localized and anchors added meanwhile, and the file holds the
        anchors as they were when the save began. Saves run one at a time and each takes its
        snapshot when its turn comes, so the file written last holds the newest anchors (and
        no save removes another's temp file). AnchorFileError if the path is unwritable.
        """
        with self._save_lock:
            with self._map_writer, self._lock:  # no change half done
                snapshot = AnchorSnapshot.of(self.buffer, self.anchor_map)
            written = self._saver.submit(
                save_anchors, path, snapshot, self.model_fingerprint, self.preprocess.canonical
            ).result()
            return written, len(snapshot.anchors)

    def load(
        self, path: str | os.PathLike, reencode: bool = False, notes: list[str] | None = None
    ) -> int:
        """Replace the buffer with the file's anchors; returns how many. ``notes`` gets what
        is worth saying of them (local features re-extracted, kept at another budget).

        A file from another model is refused unless ``reencode`` and it kept images. The anchor
        map is restored as saved; anchors without local features of this localizer's backend
        (a version-1 file, or another ``geometry.features``) get them from their kept images
        and the map is rebuilt (refused when an image was not kept, or when an anchor has depth
        points: the depth of the old keypoints only, which the new ones would lose). Every
        field of the file is checked first (``anchor_checks``: poses, ids, shapes for this
        model); on any error (AnchorFileError, one line) the buffer, the map and the id
        counter are unchanged.
        """
        payload = read_anchor_file(path)
        anchors = self._checked_anchors(payload, path, reencode)
        image_camera = intrinsics_from_list(payload["image_camera"])
        fresh = [self._local_of(a, image_camera, path) for a in anchors]
        anchors = [a for a, _ in fresh]
        said = self._local_features_notes(fresh, image_camera, path)
        new_map = self._loaded_map(anchors, payload, any(f for _, f in fresh), path)
        projected = [self._project(a.features) for a in anchors]
        with self._map_writer, self._lock:
            self.buffer.replace_all(anchors, projected, int(payload["next_id"]))
            self.anchor_map = self.geometric.map = new_map
            self._fix = None  # a fix in the old map says nothing about the new one
        if notes is not None:
            notes.extend(said)
        return len(anchors)

    def _checked_anchors(self, payload: dict, path, reencode: bool) -> list[Anchor]:
        """The file's anchors, checked for this localizer and in its storage precision
        (re-encoded when the file is another model's and ``reencode``); AnchorFileError."""
        same_model = payload.get("model_fingerprint") == self.model_fingerprint
        try:
            check_payload(payload, self.anchor_layout() if same_model else None)
        except AnchorFileError as e:
            raise AnchorFileError(f"{path}: {e}") from None
        if payload["frame_id"] != self.cfg.map_frame:
            raise AnchorFileError(
                f"{path}: anchors are in frame '{payload['frame_id']}', the map frame is "
                f"'{self.cfg.map_frame}'"
            )
        anchors = [self._stored_dtype(a) for a in anchors_from_payload(payload)]
        if len(anchors) > self.buffer.cfg.capacity:
            raise AnchorFileError(
                f"{path}: holds {len(anchors)} anchors, more than the buffer's capacity "
                f"{self.buffer.cfg.capacity}; raise the capacity (the node's buffer.capacity)"
            )
        if same_model:
            return anchors
        if not reencode:
            raise AnchorFileError(
                f"{path}: made by model {payload['model_fingerprint'][:12]}, this localizer "
                f"runs {self.model_fingerprint[:12]}; load with reencode to recompute"
            )
        old = intrinsics_from_list(payload["image_camera"])
        return [self._reencode(a, old, path) for a in anchors]

    def _local_features_notes(
        self, fresh: list[tuple[Anchor, bool]], image_camera: Intrinsics | None, path
    ) -> tuple[str, ...]:
        """Which anchors keep their local features and which got them re-extracted, logged
        and returned (the node's load_anchors answer says them)."""
        notes = []
        kept = [len(a.local_features) for a, f in fresh if not f and a.local_features]
        if kept and max(kept) > self.cfg.geometry.max_keypoints:
            notes.append(
                f"anchors keep the local features they were saved with (up to {max(kept)} "
                f"keypoints; max_keypoints {self.cfg.geometry.max_keypoints} applies to new ones)"
            )
        if redone := sum(f for _, f in fresh):
            size = "" if image_camera is None else f"{image_camera.width}x{image_camera.height} "
            notes.append(
                f"{self.cfg.geometry.features} features re-extracted from the kept {size}"
                f"images of {redone} of {len(fresh)} "
                "anchors: geometric poses against them are coarser than against anchors added "
                "from full-size images (add those again for full accuracy)"
            )
        for note in notes:
            logger.info("%s: %s", path, note)
        return tuple(notes)

    @torch.no_grad()
    def anchor_layout(self) -> AnchorLayout:
        """The descriptor length and feature shapes of this model's anchors (computed once)."""
        if self._layout is None:
            canonical = self.preprocess.canonical
            blank = np.zeros((canonical.height, canonical.width, 3), np.uint8)
            feats, desc, _ = self._encode(blank, canonical)
            shapes = tuple(
                (name, None if (t := getattr(feats, name)) is None else tuple(t.shape[1:]))
                for name in FEATURE_NAMES
                if name != "global_desc"
            )
            self._layout = AnchorLayout(int(desc.shape[0]), (*shapes, ("global_desc", None)))
        return self._layout

    def _stored_dtype(self, a: Anchor) -> Anchor:
        """``a`` with its features in this localizer's storage precision (a no-op when equal)."""
        return dataclasses.replace(a, features=a.features.map(lambda t: t.to(self._dtype)))

    def _local_of(self, a: Anchor, image_camera: Intrinsics | None, path) -> tuple[Anchor, bool]:
        """(the anchor with local features of this backend, whether they were re-extracted)."""
        backend = self.cfg.geometry.features
        if a.local_features is not None and a.local_features.backend == backend:
            return a, False
        if not a.image_png or image_camera is None:
            raise AnchorFileError(
                f"{path}: anchor {a.id} has no {backend} local features and kept no image to "
                "extract them from"
            )
        if a.depth_points is not None:  # the depth of the old keypoints only: it would be lost
            made = "no" if a.local_features is None else a.local_features.backend
            raise AnchorFileError(
                f"{path}: anchor {a.id} has depth for its {made} keypoints, which re-extracting "
                f"{backend} features would lose (the depth image is not kept); load it with "
                f"geometry.features: {made}"
            )
        local = self.extractor(_kept_image(a, path), image_camera)
        return dataclasses.replace(a, local_features=local), True

    def _loaded_map(self, anchors: list[Anchor], payload, rebuild: bool, path) -> AnchorMap:
        new_map = AnchorMap(self.cfg.geometry)
        try:
            state = None if rebuild else map_state_from_payload(payload)
            if state is not None:
                new_map.restore([anchor_view(a) for a in anchors], *state)
        except (AnchorFileError, ValueError) as e:
            raise AnchorFileError(f"{path}: anchor map: {e}") from None
        if state is not None:
            return new_map
        descriptors = np.stack([a.descriptor for a in anchors]) if anchors else None
        for i, a in enumerate(anchors):
            sims = descriptors[:i] @ a.descriptor
            similarity = {b.id: float(v) for b, v in zip(anchors[:i], sims, strict=True)}
            neighbours = new_map.covisible(a.world_from_cam, similarity)
            new_map.add(anchor_view(a), neighbours)
        return new_map

    def _reencode(self, a: Anchor, image_camera: Intrinsics | None, path) -> Anchor:
        if not a.image_png:
            raise AnchorFileError(f"{path}: anchor {a.id} kept no image; cannot re-encode")
        rgb = _kept_image(a, path)
        # the stored image is the old model's input, seen by the old canonical camera
        feats, desc, _ = self._encode(rgb, image_camera)
        stored = feats.map(lambda t: t.to(self._dtype))
        stored = dataclasses.replace(stored, global_desc=None)
        return dataclasses.replace(a, features=stored, descriptor=desc)


def anchor_view(anchor: Anchor) -> AnchorView:
    """What the anchor map keeps of an anchor: its id, pose, local features and depth points."""
    return AnchorView(anchor.id, anchor.world_from_cam, anchor.local_features, anchor.depth_points)


def _kept_image(anchor: Anchor, path) -> np.ndarray:
    """The (H, W, 3) uint8 RGB image an anchor kept (AnchorFileError if it does not decode:
    the file's checks read only its header)."""
    bgr = cv2.imdecode(np.frombuffer(anchor.image_png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.ndim != 3:
        raise AnchorFileError(f"{path}: anchor {anchor.id}: image_png does not decode")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
