"""The anchor map: verified matches between covisible anchors and the 3D points they give.

Every anchor's keypoints may carry a world point. An anchor added is matched to its covisible
neighbours (optical axes within ``covisible_max_angle_deg``, most similar global descriptors
first); a match survives when it lies on the epipolar lines of the two known poses (Sampson
distance). Each keypoint of an anchor and its matches in the neighbours form a small track,
triangulated by DLT and kept when it reprojects within ``max_triangulation_error_px`` in
every view and its rays meet at ``min_triangulation_angle_deg`` or more. A keypoint with a
valid depth reading takes its point from the depth image instead.

The points of an anchor depend only on its own edges, so adding or removing an anchor
recomputes just that anchor and its neighbours, and removal leaves no edge or point that a
removed anchor supported. Neighbours are chosen when an anchor is added, among the anchors then
in the map: a removal does not re-match the survivors, so after evictions the map can hold
fewer edges than one built afresh from the same anchors.

The matching of a new anchor (the slow part) needs only the views of its neighbours:
``verified_matches`` runs on views taken from the map earlier, outside the owner's lock, and
``add_matched`` then links only the neighbours still in the map as they were.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping

import numpy as np

from relformer_ros.geometry.epipolar import fundamental_from_poses, sampson_error
from relformer_ros.geometry.triangulation import (
    projection_matrix,
    reprojection_errors,
    triangulate_dlt,
    triangulation_angle_deg,
)
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.features import LocalFeatures
from relformer_ros.localizer.geometric.matching import match_features


@dataclasses.dataclass(frozen=True, eq=False)
class AnchorView:
    """What the map needs of one anchor: its pose, local features and depth points."""

    id: int
    world_from_cam: np.ndarray
    features: LocalFeatures
    depth_points: np.ndarray | None = None  # (N, 3) world points, NaN where no depth


def optical_axis(world_from_cam: np.ndarray) -> np.ndarray:
    """(3,) the camera's viewing direction (its z axis) in the world."""
    return world_from_cam[:3, 2]


def _edge_key(a: int, b: int) -> tuple[int, int]:
    return (a, b) if a < b else (b, a)


class AnchorMap:
    """Edges (verified anchor–anchor matches) and per-anchor world points; not thread-safe
    (the Localizer's lock guards it)."""

    def __init__(self, cfg: GeometryConfig) -> None:
        self.cfg = cfg
        self._views: dict[int, AnchorView] = {}
        self._edges: dict[tuple[int, int], np.ndarray] = {}
        # the edges' index, id -> neighbour ids in the order the edges were stored (the order
        # a scan of the edges would give, so the points do not depend on the index)
        self._adjacent: dict[int, dict[int, None]] = {}
        self._points: dict[int, np.ndarray] = {}
        self._sigmas: dict[int, np.ndarray] = {}

    # -- queries -----------------------------------------------------------------------------
    def __contains__(self, anchor_id: int) -> bool:
        return anchor_id in self._views

    def __len__(self) -> int:
        return len(self._views)

    def view(self, anchor_id: int) -> AnchorView:
        return self._views[anchor_id]

    def points(self, anchor_id: int) -> np.ndarray:
        """(N, 3) world points of the anchor's keypoints, NaN where none."""
        return self._points[anchor_id]

    def sigmas(self, anchor_id: int) -> np.ndarray:
        """(N,) 1σ in metres of each point (from its triangulation angle or depth), NaN where
        none."""
        return self._sigmas[anchor_id]

    def num_points(self, anchor_id: int) -> int:
        return int(np.isfinite(self._points[anchor_id][:, 0]).sum())

    def neighbours(self, anchor_id: int) -> list[int]:
        """Anchors with verified matches to ``anchor_id``."""
        return sorted(self._adjacent.get(anchor_id, ()))

    @property
    def ids(self) -> list[int]:
        return list(self._views)

    @property
    def edges(self) -> dict[tuple[int, int], np.ndarray]:
        """(a, b) with a < b -> (M, 2) int32 keypoint rows (in a, in b)."""
        return dict(self._edges)

    def covisible(self, world_from_cam: np.ndarray, similarity: Mapping[int, float]) -> list[int]:
        """Up to ``covisible_anchors`` ids to match a new anchor with.

        Candidates face within ``covisible_max_angle_deg``; of the most similar ones (global
        descriptor ``similarity`` per id; ids missing from it rank last, nearest first), the
        most similar is taken, then repeatedly the one farthest from all taken so far and from
        the new anchor: near-duplicates add little parallax, wide baselines triangulate well.
        """
        if not self._views:
            return []
        cos_max = np.cos(np.radians(self.cfg.covisible_max_angle_deg))
        here = world_from_cam[:3, 3]
        ids = np.fromiter(self._views, np.int64, len(self._views))
        poses = np.stack([v.world_from_cam for v in self._views.values()])
        facing = poses[:, :3, 2] @ optical_axis(world_from_cam) >= cos_max
        ids, poses = ids[facing], poses[facing]
        sim = np.array([similarity.get(int(i), -np.inf) for i in ids], np.float64)
        dist = np.linalg.norm(poses[:, :3, 3] - here, axis=1)
        order = np.lexsort((dist, -sim))  # most similar first, then nearest
        pool = ids[order][: self.cfg.covisible_anchors * self.cfg.covisible_pool].tolist()
        chosen: list[int] = []
        taken = [here]
        while pool and len(chosen) < self.cfg.covisible_anchors:
            if not chosen:
                pick = pool[0]
            else:
                centres = np.stack([self._views[i].world_from_cam[:3, 3] for i in pool])
                gaps = np.linalg.norm(centres[:, None] - np.stack(taken)[None], axis=2).min(1)
                pick = pool[int(np.argmax(gaps))]
            chosen.append(pick)
            taken.append(self._views[pick].world_from_cam[:3, 3])
            pool.remove(pick)
        return chosen

    def subset(self, ids: Iterable[int]) -> AnchorMap:
        """A map of the given anchors' views, points and sigmas only (ids not in the map are
        left out; no edges), sharing their arrays: what the geometric stage reads of a frame's
        candidates, taken under the owner's lock and used after it is released."""
        part = AnchorMap(self.cfg)
        for i in ids:
            if i in self._views:
                part._views[i] = self._views[i]
                part._points[i], part._sigmas[i] = self._points[i], self._sigmas[i]
        return part

    # -- changes -----------------------------------------------------------------------------
    def add(self, view: AnchorView, neighbours: Iterable[int]) -> None:
        """Insert ``view``, match it to ``neighbours`` and recompute the points involved."""
        if view.id in self._views:
            raise ValueError(f"anchor {view.id} is already in the map")
        self._views[view.id] = view
        edges = {}
        for other in neighbours:
            if other == view.id or other not in self._views:
                continue
            # matched lower id first: the ratio test is one-sided, so the edge must not depend
            # on which of the two anchors came first
            a, b = sorted((view, self._views[other]), key=lambda v: v.id)
            edges[_edge_key(view.id, other)] = self.verified_matches(a, b)
        self._link(view.id, edges)

    def add_matched(
        self, view: AnchorView, matched: Iterable[tuple[AnchorView, np.ndarray]]
    ) -> list[int]:
        """Insert ``view`` with matches computed earlier: (neighbour view, its
        ``verified_matches(neighbour, view)``) pairs, every neighbour's id below ``view.id``.

        A neighbour that is no longer in the map, or no longer the same view (the map was
        replaced meanwhile), is skipped. Returns the neighbours linked (those with matches).
        """
        if view.id in self._views:
            raise ValueError(f"anchor {view.id} is already in the map")
        edges = {}
        for other, pairs in matched:
            if other.id >= view.id:
                raise ValueError(f"neighbour {other.id} is not older than anchor {view.id}")
            if self._views.get(other.id) is other:
                edges[(other.id, view.id)] = np.asarray(pairs, np.int32)
        self._views[view.id] = view
        return self._link(view.id, edges)

    def _link(self, anchor_id: int, edges: Mapping[tuple[int, int], np.ndarray]) -> list[int]:
        """Store the non-empty ``edges`` of a new anchor and recompute the points involved;
        the neighbours linked."""
        linked = []
        for key, pairs in edges.items():
            if len(pairs):
                other = key[0] if key[1] == anchor_id else key[1]
                self._edges[key] = pairs
                self._adjacent.setdefault(anchor_id, {})[other] = None
                self._adjacent.setdefault(other, {})[anchor_id] = None
                linked.append(other)
        self._points[anchor_id], self._sigmas[anchor_id] = self._triangulate(anchor_id)
        for other in linked:  # only the neighbour's keypoints the new edge reaches changed
            self._retriangulate(other, self._edge_rows(other, anchor_id))
        return linked

    def remove(self, anchor_id: int) -> None:
        """Drop an anchor, its edges, and recompute its former neighbours (no-op if absent)."""
        if anchor_id not in self._views:
            return
        former = {other: self._edge_rows(other, anchor_id) for other in self.neighbours(anchor_id)}
        for other in former:
            del self._edges[_edge_key(anchor_id, other)]
            del self._adjacent[other][anchor_id]
        self._adjacent.pop(anchor_id, None)
        del self._views[anchor_id]
        del self._points[anchor_id]
        del self._sigmas[anchor_id]
        for other, rows in former.items():
            self._retriangulate(other, rows)

    def clear(self) -> None:
        self._views.clear()
        self._edges.clear()
        self._adjacent.clear()
        self._points.clear()
        self._sigmas.clear()

    def restore(
        self,
        views: Iterable[AnchorView],
        edges: Mapping[tuple[int, int], np.ndarray],
        points: Mapping[int, np.ndarray],
        sigmas: Mapping[int, np.ndarray],
    ) -> None:
        """Replace the whole map with stored state (as saved; nothing is recomputed)."""
        views = {v.id: v for v in views}
        for (a, b), m in edges.items():
            if a >= b or a not in views or b not in views:
                raise ValueError(f"edge ({a}, {b}) names an unknown anchor or is not ordered")
            na, nb = len(views[a].features), len(views[b].features)
            if (
                m.ndim != 2
                or m.shape[1] != 2
                or (len(m) and (m[:, 0].max() >= na or m[:, 1].max() >= nb or m.min() < 0))
            ):
                raise ValueError(f"edge ({a}, {b}): keypoint rows out of range")
        for i, v in views.items():
            if i not in points or points[i].shape != (len(v.features), 3):
                raise ValueError(f"anchor {i}: points missing or not ({len(v.features)}, 3)")
            if i not in sigmas or sigmas[i].shape != (len(v.features),):
                raise ValueError(f"anchor {i}: point sigmas missing or not ({len(v.features)},)")
        self._views = views
        self._edges = {k: np.asarray(v, np.int32) for k, v in edges.items()}
        self._adjacent = {}
        for a, b in self._edges:
            self._adjacent.setdefault(a, {})[b] = None
            self._adjacent.setdefault(b, {})[a] = None
        self._points = {i: np.asarray(points[i], np.float64) for i in views}
        self._sigmas = {i: np.asarray(sigmas[i], np.float64) for i in views}

    # -- building ----------------------------------------------------------------------------
    def verified_matches(self, a: AnchorView, b: AnchorView) -> np.ndarray:
        """(M, 2) int32 keypoint rows (in a, in b) of the matches on the two poses' epipolar
        geometry; reads only ``cfg`` and the views (safe without the owner's lock)."""
        pairs = match_features(a.features, b.features, self.cfg.ratio_test)
        if len(pairs) == 0:
            return np.zeros((0, 2), np.int32)
        F = fundamental_from_poses(
            a.features.camera.K, a.world_from_cam, b.features.camera.K, b.world_from_cam
        )
        uv_a = a.features.keypoints[pairs[:, 0]].astype(np.float64)
        uv_b = b.features.keypoints[pairs[:, 1]].astype(np.float64)
        ok = sampson_error(F, uv_a, uv_b) <= self.cfg.max_epipolar_error_px
        return pairs[ok].astype(np.int32)

    def _edge_rows(self, anchor_id: int, other: int) -> np.ndarray:
        """(M,) the keypoint rows of ``anchor_id`` in its edge with ``other``."""
        a, b = _edge_key(anchor_id, other)
        return self._edges[a, b][:, 0 if a == anchor_id else 1]

    def _retriangulate(self, anchor_id: int, rows: np.ndarray) -> None:
        """Recompute the points of the keypoint ``rows`` of an anchor whose other tracks did
        not change (new arrays: a saved snapshot may hold the old ones)."""
        n = len(self._views[anchor_id].features)
        only = np.zeros(n, bool)
        only[rows] = True
        fresh, fresh_sigmas = self._triangulate(anchor_id, only)
        points, sigmas = self._points[anchor_id].copy(), self._sigmas[anchor_id].copy()
        points[only], sigmas[only] = fresh[only], fresh_sigmas[only]
        self._points[anchor_id], self._sigmas[anchor_id] = points, sigmas

    def _observations(self, anchor_id: int, only: np.ndarray | None = None):
        """(keypoint rows (M,), (P (M, 3, 4), pixels (M, 2), centres (M, 3))) of the anchor's
        matches in its neighbours (of the keypoints where the (N,) mask ``only`` is set)."""
        rows, mats, pix, centres = [], [], [], []
        for neighbour in self._adjacent.get(anchor_id, ()):
            a, b = _edge_key(anchor_id, neighbour)
            m = self._edges[a, b]
            if only is not None:
                m = m[only[m[:, 0 if a == anchor_id else 1]]]
            mine, theirs = (m[:, 0], m[:, 1]) if a == anchor_id else (m[:, 1], m[:, 0])
            other = self._views[b if a == anchor_id else a]
            P = projection_matrix(other.features.camera.K, other.world_from_cam)
            rows.append(mine)
            mats.append(np.broadcast_to(P, (len(m), 3, 4)))
            pix.append(other.features.keypoints[theirs].astype(np.float64))
            centres.append(np.broadcast_to(other.world_from_cam[:3, 3], (len(m), 3)))
        if not rows:
            return np.zeros(0, np.int64), None
        obs = (np.concatenate(mats), np.concatenate(pix), np.concatenate(centres))
        return np.concatenate(rows).astype(np.int64), obs

    def _triangulate(
        self, anchor_id: int, only: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3), sigmas (N,)) of one anchor's keypoints, NaN where none (with the
        (N,) mask ``only``: of those keypoints, NaN elsewhere)."""
        view = self._views[anchor_id]
        n = len(view.features)
        points = np.full((n, 3), np.nan)
        sigmas = np.full(n, np.nan)
        rows, obs = self._observations(anchor_id, only)
        if len(rows):
            P_self = projection_matrix(view.features.camera.K, view.world_from_cam)
            kps = view.features.keypoints.astype(np.float64)
            tracks = _pad_tracks(rows, obs, (P_self, kps, view.world_from_cam[:3, 3]))
            kp_rows, X, angle = _triangulate_tracks(*tracks, self.cfg)
            points[kp_rows] = X
            sigmas[kp_rows] = self.ray_sigma(view, X) / np.sin(np.radians(angle))
        if view.depth_points is not None:
            has_depth = np.isfinite(view.depth_points[:, 0])
            D = view.depth_points[has_depth]
            points[has_depth] = D
            depth_sigma = (
                self.cfg.depth_sigma_ratio
                * (D - view.world_from_cam[:3, 3])
                @ (view.world_from_cam[:3, 2])
            )
            sigmas[has_depth] = np.maximum(depth_sigma, self.ray_sigma(view, D))
        return points, sigmas

    def ray_sigma(self, view: AnchorView, X: np.ndarray) -> np.ndarray:
        """(n,) lateral 1σ of points at X seen from the anchor with the keypoint σ."""
        cam = view.features.camera
        dist = np.linalg.norm(X - view.world_from_cam[:3, 3], axis=1)
        return dist * self.cfg.keypoint_sigma / (0.5 * (cam.fx + cam.fy))


def _pad_tracks(rows, obs, own):
    """Tracks padded to the longest: (kp rows (T,), P (T, L, 3, 4), uv (T, L, 2),
    centres (T, L, 3), valid (T, L)); view 0 of every track is the anchor itself.

    ``obs`` = (P (M, 3, 4), uv (M, 2), centres (M, 3)) of the matches, ``rows`` their (M,)
    keypoint rows in the anchor; ``own`` = (P (3, 4), keypoints (N, 2), centre (3,)).
    """
    order = np.argsort(rows, kind="stable")
    rows = rows[order]
    kp_rows, start, counts = np.unique(rows, return_index=True, return_counts=True)
    T, L = len(kp_rows), int(counts.max()) + 1
    P, uv, centres = np.zeros((T, L, 3, 4)), np.zeros((T, L, 2)), np.zeros((T, L, 3))
    valid = np.zeros((T, L), bool)
    P[:, 0], uv[:, 0], centres[:, 0], valid[:, 0] = own[0], own[1][kp_rows], own[2], True
    slot = np.arange(len(rows)) - np.repeat(start, counts) + 1
    track = np.repeat(np.arange(T), counts)
    P[track, slot], uv[track, slot] = obs[0][order], obs[1][order]
    centres[track, slot], valid[track, slot] = obs[2][order], True
    return kp_rows, P, uv, centres, valid


def _reprojecting(P, uv, X, views, cfg: GeometryConfig) -> np.ndarray:
    """(T, L) the ``views`` in which X reprojects within the bound."""
    with np.errstate(invalid="ignore"):
        return views & (reprojection_errors(P, uv, X) <= cfg.max_triangulation_error_px)


def _triangulate_tracks(kp_rows, P, uv, centres, valid, cfg: GeometryConfig):
    """Triangulate, drop the views that reproject badly, triangulate again; keep the tracks
    whose own view and at least one other pass both times and whose rays are wide enough."""
    good = _reprojecting(P, uv, _finite(triangulate_dlt(P, uv, valid)), valid, cfg)
    X2 = triangulate_dlt(P, uv, good)
    finite = np.all(np.isfinite(X2), axis=1)
    good2 = _reprojecting(P, uv, _finite(X2), good, cfg)
    angle = triangulation_angle_deg(centres, _finite(X2), good2)
    keep = finite & good[:, 0] & good2[:, 0] & (good2.sum(1) >= cfg.min_track_views)
    keep &= (good2 == good).all(1) & (angle >= cfg.min_triangulation_angle_deg)
    return kp_rows[keep], X2[keep], angle[keep]


def _finite(X: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(X), X, 0.0)
