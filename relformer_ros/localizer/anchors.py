"""The keyframe buffer: posed anchors with their stored features, capacity, eviction, de-dup.

An anchor is a keyframe whose camera pose in the map is known. Its backbone features are
computed once when it is added and kept (optionally in float16), together with the reference
half of each branch's pair projection (derived, rebuilt on load), a unit global descriptor for
retrieval and a small thumbnail. The buffer never runs the model; the Localizer does.

Eviction: with ``capacity`` reached, ``evict: oldest`` drops the anchor added first (FIFO);
``evict: refuse`` rejects the new anchor. De-duplication: an anchor closer than
``dedup_distance_m`` *and* ``dedup_angle_deg`` to an existing one is refused (``dedup: refuse``)
or replaces it (``dedup: replace``); ``dedup: off`` keeps all.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import OrderedDict
from collections.abc import Iterator
from typing import Literal

import numpy as np
import torch

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.localizer.feature_rows import FeatureRows
from relformer_ros.localizer.geometric.features import LocalFeatures
from relformer_ros.model.relformer import Features, ProjectedReference

logger = logging.getLogger(__name__)

MAX_ANCHOR_ID = 2**31 - 1
"""The largest anchor id: ids fit the ROS interfaces (uint32 ``anchor_id``, int32 marker ids)."""


class AnchorError(ValueError):
    """An anchor cannot be added, found or removed (the buffer is left unchanged)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Anchor:
    """One posed keyframe.

    Attributes:
        id: unique within its buffer (never reused).
        world_from_cam: (4, 4) float64 camera-to-map pose (REP 103 optical camera frame).
        frame_id: the map frame the pose is in.
        stamp_ns: capture time of the image.
        features: per-image model features, batch 1 (dtype as stored).
        descriptor: (D,) float32 unit global descriptor for retrieval.
        thumbnail: (h, w, 3) uint8 small RGB image for inspection.
        intrinsics: the anchor camera, if known.
        image_png: the model-input image as PNG bytes (for re-encoding with another model), or
            empty when not kept.
        local_features: keypoints and descriptors for the geometric stage, if extracted.
        depth_points: (N, 3) float64 world points of ``local_features``' keypoints from the
            anchor's depth image (NaN where it had no valid depth), or None without depth.
    """

    id: int
    world_from_cam: np.ndarray
    frame_id: str
    stamp_ns: int
    features: Features
    descriptor: np.ndarray
    thumbnail: np.ndarray
    intrinsics: Intrinsics | None = None
    image_png: bytes = b""
    local_features: LocalFeatures | None = None
    depth_points: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        return self.world_from_cam[:3, 3]


@dataclasses.dataclass(frozen=True)
class BufferConfig:
    """Capacity, eviction and de-duplication of the anchor buffer (see the module docstring)."""

    capacity: int = 1000
    evict: Literal["oldest", "refuse"] = "oldest"
    dedup: Literal["off", "refuse", "replace"] = "off"
    dedup_distance_m: float = 0.05
    dedup_angle_deg: float = 5.0


class AnchorBuffer:
    """Anchors of one map frame, in insertion order, with stacked tensors for batched queries.

    The features and projected references live in ``FeatureRows`` (a row per anchor, written
    once when it is added); ``stacked_ids``, ``descriptors`` and ``poses`` are stacked once and
    then kept up to date by each change (a new array per change: a row appended or deleted, one
    copy, where restacking 1,000 anchors' arrays took ~7 ms), so the hot path only indexes them.
    """

    def __init__(self, frame_id: str, cfg: BufferConfig | None = None) -> None:
        if not frame_id:
            raise AnchorError("the anchor buffer needs a map frame id")
        self.frame_id = frame_id
        self.cfg = cfg or BufferConfig()
        self._anchors: OrderedDict[int, Anchor] = OrderedDict()
        self._features = FeatureRows()
        self._projected = FeatureRows()
        self._next_id = 1
        self._cache: dict[str, object] | None = None

    # -- queries -----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._anchors)

    def __iter__(self) -> Iterator[Anchor]:
        return iter(self._anchors.values())

    def __contains__(self, anchor_id: int) -> bool:
        return anchor_id in self._anchors

    def get(self, anchor_id: int) -> Anchor:
        try:
            return self._anchors[anchor_id]
        except KeyError:
            raise AnchorError(f"no anchor with id {anchor_id}") from None

    @property
    def ids(self) -> list[int]:
        return list(self._anchors)

    @property
    def next_id(self) -> int:
        return self._next_id

    def nearest(self, world_from_cam: np.ndarray) -> tuple[Anchor, float, float] | None:
        """(anchor, distance m, angle deg) of the anchor nearest in position, or None."""
        if not self._anchors:
            return None
        dist = np.linalg.norm(self.world_from_anchor[:, :3, 3] - world_from_cam[:3, 3], axis=1)
        i = int(np.argmin(dist))
        near = self._anchors[int(self.stacked_ids[i])]
        angle = float(rotation_error_deg(near.world_from_cam[:3, :3], world_from_cam[:3, :3]))
        return near, float(dist[i]), angle

    # -- changes -----------------------------------------------------------------------------
    def new_id(self) -> int:
        """Reserve the next anchor id (AnchorError once they are used up)."""
        if self._next_id > MAX_ANCHOR_ID:
            raise AnchorError(f"anchor ids are used up: the next would be above {MAX_ANCHOR_ID}")
        anchor_id = self._next_id
        self._next_id += 1
        return anchor_id

    def add(self, anchor: Anchor, projected: Features) -> list[int]:
        """Insert ``anchor`` (with its projected reference features); returns evicted ids.

        Raises AnchorError (buffer unchanged) for another frame, a duplicate id, a full buffer
        with ``evict: refuse``, or a near-duplicate with ``dedup: refuse``.
        """
        if anchor.frame_id != self.frame_id:
            raise AnchorError(
                f"anchor pose is in frame '{anchor.frame_id}', the map frame is '{self.frame_id}'"
            )
        if anchor.id in self._anchors:
            raise AnchorError(f"anchor id {anchor.id} already exists")
        self._check_shapes(anchor, projected)
        removed: list[int] = []
        cfg = self.cfg
        if cfg.dedup != "off":
            near = self.nearest(anchor.world_from_cam)
            if near and near[1] <= cfg.dedup_distance_m and near[2] <= cfg.dedup_angle_deg:
                if cfg.dedup == "refuse":
                    raise AnchorError(
                        f"anchor {near[0].id} is within {near[1]:.3f} m / {near[2]:.1f}° "
                        f"(de-dup bounds {cfg.dedup_distance_m} m / {cfg.dedup_angle_deg}°)"
                    )
                removed.append(near[0].id)
        if len(self._anchors) - len(removed) >= cfg.capacity:
            if cfg.evict == "refuse":
                raise AnchorError(f"the anchor buffer is full ({cfg.capacity} anchors)")
            oldest = next(i for i in self._anchors if i not in removed)
            removed.append(oldest)
        for anchor_id in removed:
            self._drop(anchor_id)
        self._insert(anchor, projected)
        self._next_id = max(self._next_id, anchor.id + 1)
        if removed:
            # the caller says so too (the node's response, its keyframe line): debug only
            logger.debug("anchor %d added, %s removed (dedup/capacity)", anchor.id, removed)
        return removed

    def remove(self, anchor_id: int) -> Anchor:
        """Remove and return an anchor (AnchorError if unknown)."""
        anchor = self.get(anchor_id)
        self._drop(anchor_id)
        return anchor

    def clear(self) -> int:
        """Remove every anchor; returns how many there were. Ids are not reused."""
        n = len(self._anchors)
        self._anchors.clear()
        self._features.clear()
        self._projected.clear()
        self._cache = None
        return n

    def replace_all(self, anchors: list[Anchor], projected: list[Features], next_id: int) -> None:
        """Swap in a complete set (used by loading; validated by the caller). Ids go on from
        the highest of ``next_id``, the set's and this buffer's own: none is handed out again."""
        if len(anchors) != len(projected):
            raise ValueError(f"{len(anchors)} anchors but {len(projected)} projected references")
        self.clear()
        for a, p in zip(anchors, projected, strict=True):
            self._insert(a, p)
        self._next_id = max([self._next_id, next_id, *(a.id + 1 for a in anchors)])

    def _insert(self, anchor: Anchor, projected: Features) -> None:
        self._features.put(anchor.id, anchor.features)
        self._projected.put(anchor.id, projected)
        self._anchors[anchor.id] = anchor
        if self._cache is not None:
            self._cache = self._appended(self._cache, anchor)

    def _check_shapes(self, anchor: Anchor, projected: Features) -> None:
        """AnchorError unless the anchor's tensors fit the stored ones (checked before any
        eviction, so a refused anchor changes nothing)."""
        try:
            self._features.check(anchor.features)
            self._projected.check(projected)
        except ValueError as e:
            raise AnchorError(f"anchor {anchor.id}: {e}") from None

    def _drop(self, anchor_id: int) -> None:
        del self._anchors[anchor_id]
        self._features.remove(anchor_id)
        self._projected.remove(anchor_id)
        if self._cache is not None:
            self._cache = _deleted(self._cache, anchor_id) if self._anchors else None

    # -- stacked views for the hot path ------------------------------------------------------
    def _stack(self) -> dict[str, np.ndarray]:
        if self._cache is None:
            anchors = list(self._anchors.values())
            self._cache = {
                "ids": np.array([a.id for a in anchors], dtype=np.int64),
                "descriptors": np.stack([a.descriptor for a in anchors]).astype(np.float32)
                if anchors
                else np.zeros((0, 0), np.float32),
                "poses": np.stack([a.world_from_cam for a in anchors])
                if anchors
                else np.zeros((0, 4, 4)),
                "feature_slots": np.array(
                    [self._features.row(a.id) for a in anchors], dtype=np.int64
                ),
                "projected_slots": np.array(
                    [self._projected.row(a.id) for a in anchors], dtype=np.int64
                ),
            }
        return self._cache

    def _appended(self, cache: dict[str, np.ndarray], anchor: Anchor) -> dict[str, np.ndarray]:
        """``cache`` with the row of ``anchor`` (just inserted) appended, as new arrays (a
        caller may still hold the old ones)."""
        if len(cache["ids"]) == 0:
            self._cache = None
            return self._stack()
        row = {
            "ids": np.array([anchor.id], np.int64),
            "descriptors": np.asarray(anchor.descriptor, np.float32)[None],
            "poses": np.asarray(anchor.world_from_cam)[None],
            "feature_slots": np.array([self._features.row(anchor.id)], np.int64),
            "projected_slots": np.array([self._projected.row(anchor.id)], np.int64),
        }
        return {k: np.concatenate([cache[k], row[k]]) for k in cache}

    @property
    def stacked_ids(self) -> np.ndarray:
        """(N,) anchor ids in the row order of the stacked arrays."""
        return self._stack()["ids"]

    @property
    def descriptors(self) -> np.ndarray:
        """(N, D) unit descriptors, rows as ``stacked_ids``."""
        return self._stack()["descriptors"]

    @property
    def world_from_anchor(self) -> np.ndarray:
        """(N, 4, 4) world_from_cam, rows as ``stacked_ids``."""
        return self._stack()["poses"]

    def projected_rows(self, rows: np.ndarray) -> ProjectedReference:
        """Projected reference features (float32) of the given stacked rows."""
        return self._rows(self._projected, "projected_slots", rows)  # type: ignore[return-value]

    def feature_rows(self, rows: np.ndarray) -> Features:
        """Stored backbone features (float32) of the given stacked rows."""
        return self._rows(self._features, "feature_slots", rows)

    def _rows(self, store: FeatureRows, slots_key: str, rows: np.ndarray) -> Features:
        if not self._anchors:
            raise AnchorError("the anchor buffer is empty")
        slots = self._stack()[slots_key][np.asarray(rows, dtype=np.int64)]
        return store.take(torch.as_tensor(slots, dtype=torch.long))


def _deleted(cache: dict[str, np.ndarray], anchor_id: int) -> dict[str, np.ndarray]:
    """``cache`` without the row of ``anchor_id``, as new arrays."""
    keep = cache["ids"] != anchor_id
    return {k: v[keep] for k, v in cache.items()}
