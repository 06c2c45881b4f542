"""The anchor map: verified matches between covisible anchors and the 3D points they give.

Every anchor's keypoints may carry a world point. An anchor added is matched to its covisible
neighbours (optical axes within ``covisible_max_angle_deg``, most similar global descriptors
first); a match survives when it lies on the epipolar lines of the two known poses (Sampson
distance). Each keypoint of an anchor, its matches in the neighbours and, through the
neighbours' own edges, its matches in the neighbours' neighbours that are not its own (two
hops; a view reached at two different keypoints is left out) form a track of at most
``tracks.MAX_TRACK_VIEWS`` views, triangulated by DLT and kept when it reprojects within
``max_triangulation_error_px`` in every view and its rays meet at
``min_triangulation_angle_deg`` or more. A keypoint with a valid depth reading takes its point
from the depth image instead. The second hop lengthens the tracks without matching more
anchors: in a replica of ``make demo`` (4 covisible anchors) it took the median pose error from
0.051 m / 1.59° to 0.037 m / 1.01°, and on the synthetic test scenes ORB's anchor points from
2.1 % to 1.5 % off in depth (docs/results.md).

The points of an anchor depend only on its edges and its neighbours' edges, so adding or
removing an anchor recomputes just the keypoints whose tracks that edge changes: the anchor's,
its neighbours' matched to it, and their neighbours' matched to those (``_dependents``); a
removal leaves no edge or point that a removed anchor supported. Neighbours are chosen when an
anchor is added, among the anchors then in the map; when one leaves, the later anchors that
could have chosen it choose again (``rechoices``, ``relink``; ``localizer.rematch``), so the map
stays the one a build of the anchors left, in their order, would give.

The matching of a new anchor (the slow part) needs only the views of its neighbours:
``verified_matches`` runs on views taken from the map earlier, outside the owner's lock, and
``link`` then links only the neighbours still in the map as they were. The
Localizer's change is ``insert`` / ``unlink`` (the structure, under its lock, with the
neighbours chosen), then the matching, ``link`` (under the lock again) and ``recompute`` (the
points it touched), one change at a time, the lock free while it matches and triangulates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping

import numpy as np

from relformer_ros.geometry.epipolar import fundamental_from_poses, sampson_error
from relformer_ros.geometry.triangulation import (
    projection_matrix,
)
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.features import LocalFeatures
from relformer_ros.localizer.geometric.matching import match_features
from relformer_ros.localizer.geometric.tracks import (
    concat_tracks,
    pad_tracks,
    triangulate_tracks,
    unambiguous,
)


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


Pending = dict[int, "np.ndarray | None"]
"""Points to recompute after a change: anchor id -> keypoint rows (None: all of them)."""


def _edge_key(a: int, b: int) -> tuple[int, int]:
    return (a, b) if a < b else (b, a)


class AnchorMap:
    """Edges (verified anchor–anchor matches) and per-anchor world points; not thread-safe:
    the Localizer's lock guards every change but ``recompute``, which its writers run one at a
    time outside it."""

    def __init__(self, cfg: GeometryConfig) -> None:
        self.cfg = cfg
        self._views: dict[int, AnchorView] = {}
        self._edges: dict[tuple[int, int], np.ndarray] = {}
        # the edges' index, id -> neighbour ids in the order the edges were stored (the order
        # a scan of the edges would give, so the points do not depend on the index)
        self._adjacent: dict[int, dict[int, None]] = {}
        self._points: dict[int, np.ndarray] = {}
        self._sigmas: dict[int, np.ndarray] = {}
        # (ids (N,), world_from_cam (N, 4, 4)) of the views in order, kept up to date by each
        # change once built (restacking 1,000 poses for every new anchor took ~2 ms)
        self._pose_table: tuple[np.ndarray, np.ndarray] | None = None
        self._projections: dict[int, np.ndarray] = {}  # id -> (3, 4) K [R | t], filled lazily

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
        ids, poses = self._poses()
        sim = np.array([similarity.get(int(i), -np.inf) for i in ids], np.float64)
        return self._choose(world_from_cam, ids, poses, sim)

    def _choose(
        self, world_from_cam: np.ndarray, ids: np.ndarray, poses: np.ndarray, sim: np.ndarray
    ) -> list[int]:
        """``covisible`` among the candidates ``ids`` (their poses, their similarities)."""
        cos_max = np.cos(np.radians(self.cfg.covisible_max_angle_deg))
        here = world_from_cam[:3, 3]
        facing = poses[:, :3, 2] @ optical_axis(world_from_cam) >= cos_max
        ids, poses, sim = ids[facing], poses[facing], sim[facing]
        dist = np.linalg.norm(poses[:, :3, 3] - here, axis=1)
        order = np.lexsort((dist, -sim))[: self.cfg.covisible_anchors * self.cfg.covisible_pool]
        pool, centres = ids[order].tolist(), poses[order, :3, 3]
        chosen: list[int] = []
        taken = [here]
        while pool and len(chosen) < self.cfg.covisible_anchors:
            k = 0
            if chosen:
                gaps = np.linalg.norm(centres[:, None] - np.stack(taken)[None], axis=2).min(1)
                k = int(np.argmax(gaps))
            chosen.append(pool.pop(k))
            taken.append(centres[k])
            centres = np.delete(centres, k, axis=0)
        return chosen

    def order(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids (N,), world_from_cam (N, 4, 4)) of the views in the order they were added."""
        return self._poses()

    def later_facing(self, anchor_id: int) -> list[int]:
        """The anchors added after ``anchor_id`` that could have chosen it as a neighbour (it
        faces them within ``covisible_max_angle_deg``), in the map's order."""
        ids, poses = self._poses()
        k = int(np.flatnonzero(ids == anchor_id)[0])
        cos_max = np.cos(np.radians(self.cfg.covisible_max_angle_deg))
        axis = optical_axis(self._views[anchor_id].world_from_cam)
        later = ids[k + 1 :]
        return later[poses[k + 1 :, :3, 2] @ axis >= cos_max].tolist()

    def rechoices(
        self, removed: AnchorView, position: int, later: list[int], sims: np.ndarray
    ) -> list[tuple[int, list[int], list[int], list[int]]]:
        """After ``removed`` (once at ``position`` in the map's order) left the map: for each
        anchor of ``later`` (added after it; ``sims`` (len(later), N + 1) its similarity to the
        N anchors in the map's order, then to ``removed``) whose neighbours would have been
        others without it, (its id, the neighbours to drop, those to match, its new choice in
        order): what a map built afresh from the anchors left would have. Each chooses among
        the anchors before it, as when it was added; only those that had ``removed`` among
        their most similar candidates (its pool) can choose otherwise."""
        ids, poses = self._poses()
        index = {int(i): k for k, i in enumerate(ids)}
        out = []
        for row in self._had_in_pool(later, sims, index):
            anchor_id, k = later[row], index[later[row]]
            here = self._views[anchor_id].world_from_cam
            without = self._choose(here, ids[:k], poses[:k], sims[row, :k])
            chose = self._choose(
                here,
                np.insert(ids[:k], position, removed.id),
                np.insert(poses[:k], position, removed.world_from_cam, axis=0),
                np.insert(sims[row, :k], position, sims[row, -1]),
            )
            drop = [i for i in chose if i not in without and i != removed.id]
            add = [i for i in without if i not in chose]
            if drop or add:
                out.append((anchor_id, drop, add, without))
        return out

    def _had_in_pool(self, later: list[int], sims: np.ndarray, index: dict[int, int]) -> list[int]:
        """Rows of ``later`` whose pool (the most similar facing candidates before them) may
        have held the removed anchor (``sims``' last column): fewer candidates beat it."""
        _, poses = self._poses()
        cos_max = np.cos(np.radians(self.cfg.covisible_max_angle_deg))
        rows = np.array([index[a] for a in later])
        axes = poses[:, :3, 2]
        facing = axes[rows] @ axes.T >= cos_max
        before = np.arange(len(axes))[None, :] < rows[:, None]
        beaten = (sims[:, :-1] > sims[:, -1:]) & facing & before
        pool = self.cfg.covisible_anchors * self.cfg.covisible_pool
        return np.flatnonzero(beaten.sum(axis=1) < pool).tolist()

    def _projection(self, anchor_id: int) -> np.ndarray:
        """(3, 4) projection matrix of an anchor's local-feature camera (cached)."""
        P = self._projections.get(anchor_id)
        if P is None:
            view = self._views[anchor_id]
            P = projection_matrix(view.features.camera.K, view.world_from_cam)
            self._projections[anchor_id] = P
        return P

    def _poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids (N,), world_from_cam (N, 4, 4)) of every view, in the map's order."""
        if self._pose_table is None:
            ids = np.fromiter(self._views, np.int64, len(self._views))
            poses = np.stack([v.world_from_cam for v in self._views.values()])
            self._pose_table = ids, poses
        return self._pose_table

    def _insert_view(self, view: AnchorView) -> None:
        self._views[view.id] = view
        if self._pose_table is not None:  # new arrays: a caller may hold the old ones
            ids, poses = self._pose_table
            self._pose_table = (
                np.append(ids, view.id),
                np.concatenate([poses, view.world_from_cam[None]]),
            )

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
        self._insert_view(view)
        edges = {}
        for other in neighbours:
            if other == view.id or other not in self._views:
                continue
            # matched lower id first: the ratio test is one-sided, so the edge must not depend
            # on which of the two anchors came first
            a, b = sorted((view, self._views[other]), key=lambda v: v.id)
            edges[_edge_key(view.id, other)] = self.verified_matches(a, b)
        self.recompute(self._link(view.id, edges)[1])

    def insert(self, view: AnchorView) -> Pending:
        """Put ``view`` in the map without edges, its points NaN; the points to
        ``recompute``. Its matches follow with ``link``."""
        if view.id in self._views:
            raise ValueError(f"anchor {view.id} is already in the map")
        self._insert_view(view)
        return self._link(view.id, {})[1]

    def link(
        self, anchor_id: int, matched: Iterable[tuple[AnchorView, np.ndarray]]
    ) -> tuple[list[int], Pending]:
        """Give an anchor ``insert`` put in the map (no edges yet) its matches, computed
        after the insert: (neighbour view, ``verified_matches(neighbour, view)``) pairs, every
        neighbour's id below ``anchor_id``. A neighbour no longer in the map, or no longer the
        same view (the map was replaced meanwhile), is skipped. Returns (the neighbours linked,
        the points to ``recompute``)."""
        if anchor_id not in self._views:
            raise ValueError(f"anchor {anchor_id} is not in the map")
        if self._adjacent.get(anchor_id):
            raise ValueError(f"anchor {anchor_id} is already linked")
        return self._link(anchor_id, self._edges_to(anchor_id, matched))

    def relink(
        self,
        anchor_id: int,
        drop: Iterable[int],
        matched: Iterable[tuple[AnchorView, np.ndarray]],
        chosen: list[int],
    ) -> Pending:
        """Change a linked anchor's own neighbours (``rechoices``): drop its edges to ``drop``
        and add the ``matched`` ones (as ``link`` takes them), its edges then stored in the
        order of its new choice ``chosen``, as a fresh build stores them; the points to
        ``recompute``. An anchor no longer in the map is left alone."""
        if anchor_id not in self._views:
            return {}
        pending: Pending = {anchor_id: None}
        for other in drop:
            if other in self._adjacent.get(anchor_id, {}):
                pending = merge_pending(pending, self._both_sides(anchor_id, other))
                del self._edges[_edge_key(anchor_id, other)]
                del self._adjacent[anchor_id][other]
                del self._adjacent[other][anchor_id]
        linked = []
        for key, pairs in self._edges_to(anchor_id, matched).items():
            if len(pairs):
                self._edges[key] = pairs
                self._adjacent.setdefault(anchor_id, {})[key[0]] = None
                self._adjacent.setdefault(key[0], {})[anchor_id] = None
                linked.append(key[0])
        self._store_in_build_order(anchor_id, chosen)
        for other in linked:
            pending = merge_pending(pending, self._both_sides(anchor_id, other))
        return pending

    def _both_sides(self, a: int, b: int) -> Pending:
        """The points whose tracks the edge a–b changes (it exists): all of ``b``'s (its
        neighbours' order, which its tracks follow, changes too) and those reached through the
        edge from either side."""
        both = merge_pending(self._dependents(a, [b]), self._dependents(b, [a]))
        return merge_pending(both, {b: None})

    def _store_in_build_order(self, anchor_id: int, chosen: list[int]) -> None:
        """Reorder the edges (and so each anchor's neighbours, which the tracks follow) as a
        build adding the anchors in the map's order stores them: by the later anchor of each
        edge, its own edges in the order it chose them (``chosen`` for ``anchor_id``)."""
        index = {a: k for k, a in enumerate(self._views)}
        groups: dict[int, list[tuple[int, int]]] = {}
        for key in self._edges:
            later = max(key, key=index.__getitem__)
            groups.setdefault(later, []).append(key)
        rank = {a: r for r, a in enumerate(chosen)}
        mine = groups.get(anchor_id, [])
        mine.sort(key=lambda k: rank.get(min(k, key=index.__getitem__), len(rank)))
        ordered = [k for later in sorted(groups, key=index.__getitem__) for k in groups[later]]
        self._edges = {k: self._edges[k] for k in ordered}
        self._adjacent = {}
        for a, b in self._edges:
            self._adjacent.setdefault(a, {})[b] = None
            self._adjacent.setdefault(b, {})[a] = None

    def _edges_to(
        self, anchor_id: int, matched: Iterable[tuple[AnchorView, np.ndarray]]
    ) -> dict[tuple[int, int], np.ndarray]:
        """The edges of ``anchor_id`` to the neighbours still in the map as they were matched
        (ValueError for a neighbour not older than it)."""
        edges = {}
        for other, pairs in matched:
            if other.id >= anchor_id:
                raise ValueError(f"neighbour {other.id} is not older than anchor {anchor_id}")
            if self._views.get(other.id) is other:
                edges[(other.id, anchor_id)] = np.asarray(pairs, np.int32)
        return edges

    def _link(
        self, anchor_id: int, edges: Mapping[tuple[int, int], np.ndarray]
    ) -> tuple[list[int], Pending]:
        """Store the non-empty ``edges`` of a new anchor (its points NaN for now); (the
        neighbours linked, the points to recompute)."""
        linked = []
        for key, pairs in edges.items():
            if len(pairs):
                other = key[0] if key[1] == anchor_id else key[1]
                self._edges[key] = pairs
                self._adjacent.setdefault(anchor_id, {})[other] = None
                self._adjacent.setdefault(other, {})[anchor_id] = None
                linked.append(other)
        n = len(self._views[anchor_id].features)
        self._points[anchor_id], self._sigmas[anchor_id] = (
            np.full((n, 3), np.nan),
            np.full(n, np.nan),
        )
        return linked, {anchor_id: None, **self._dependents(anchor_id, linked)}

    def remove(self, anchor_id: int) -> None:
        """Drop an anchor, its edges, and recompute its former neighbours (no-op if absent)."""
        self.recompute(self.unlink(anchor_id))

    def unlink(self, anchor_id: int) -> Pending:
        """``remove`` but for the points: the points to ``recompute`` (the former neighbours'
        keep the removed anchor's observations until then)."""
        if anchor_id not in self._views:
            return {}
        former = self.neighbours(anchor_id)
        dirty = self._dependents(anchor_id, former)
        for other in former:
            del self._edges[_edge_key(anchor_id, other)]
            del self._adjacent[other][anchor_id]
        self._adjacent.pop(anchor_id, None)
        del self._views[anchor_id]
        self._projections.pop(anchor_id, None)
        if self._pose_table is not None:
            ids, poses = self._pose_table
            keep = ids != anchor_id
            self._pose_table = (ids[keep], poses[keep]) if self._views else None
        del self._points[anchor_id]
        del self._sigmas[anchor_id]
        return dirty

    def recompute(self, pending: Pending) -> None:
        """Recompute the points ``insert`` / ``link`` / ``unlink`` left pending (anchors no longer
        in the map are skipped). It only replaces point arrays, so it may run outside the
        owner's lock while frames read the map, one writer at a time (``Localizer``)."""
        self._retriangulate({a: rows for a, rows in pending.items() if a in self._views})

    def clear(self) -> None:
        self._views.clear()
        self._edges.clear()
        self._adjacent.clear()
        self._points.clear()
        self._sigmas.clear()
        self._pose_table = None
        self._projections.clear()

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
        self._pose_table = None
        self._projections = {}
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

    def _edge_pairs(self, anchor_id: int, other: int) -> np.ndarray:
        """(M, 2) keypoint rows (in ``anchor_id``, in ``other``) of their edge."""
        a, b = _edge_key(anchor_id, other)
        pairs = self._edges[a, b]
        return pairs if a == anchor_id else pairs[:, ::-1]

    def _dependents(self, anchor_id: int, linked: Iterable[int]) -> dict[int, np.ndarray]:
        """{anchor: keypoint rows} whose tracks change when the edges between ``anchor_id``
        and ``linked`` appear or go (``anchor_id`` itself left out): each linked anchor's
        keypoints in its edge, and its other neighbours' keypoints matched to those."""
        linked = list(linked)
        dirty: dict[int, list[np.ndarray]] = {}
        for b in linked:
            rows_b = self._edge_pairs(b, anchor_id)[:, 0]
            dirty.setdefault(b, []).append(rows_b)
            reached = np.zeros(len(self._views[b].features), bool)
            reached[rows_b] = True
            for a in self._adjacent.get(b, ()):
                # an anchor linked to ``anchor_id`` itself never reaches it through b
                if a != anchor_id and a not in linked:
                    pairs = self._edge_pairs(a, b)
                    dirty.setdefault(a, []).append(pairs[reached[pairs[:, 1]], 0])
        rows = {a: np.unique(np.concatenate(r)) for a, r in dirty.items()}
        return {a: r for a, r in rows.items() if len(r)}

    def _retriangulate(self, dirty: Mapping[int, np.ndarray | None]) -> None:
        """Recompute the points of the keypoint rows of each anchor in ``dirty`` (None: all of
        them; the other tracks did not change), the tracks of all in one batch. New arrays: a
        saved snapshot may hold the old ones."""
        fresh = self._triangulate(dirty)
        for anchor_id, rows in dirty.items():
            points, sigmas = fresh[anchor_id]
            if rows is not None:
                keep_old = np.ones(len(points), bool)
                keep_old[rows] = False
                points[keep_old] = self._points[anchor_id][keep_old]
                sigmas[keep_old] = self._sigmas[anchor_id][keep_old]
            self._points[anchor_id], self._sigmas[anchor_id] = points, sigmas

    def _matches_two_hops(self, anchor_id: int, only: np.ndarray | None):
        """[(keypoint rows in the anchor, other view id, its keypoint rows)]: the anchor's
        matches in its neighbours, then, through their edges, in the neighbours' neighbours
        that are not its own (of the keypoints where the (N,) mask ``only`` is set).

        A view matched directly is not reached again through a neighbour: a keypoint its direct
        matching left out failed the ratio test or the epipolar check there (adding those took
        the demo room's /pose from 0.037 m / 1.02° to 0.050 m / 1.35°)."""
        adjacent = self._adjacent.get(anchor_id, {})
        direct = []
        for neighbour in adjacent:
            pairs = self._edge_pairs(anchor_id, neighbour)
            if only is not None:
                pairs = pairs[only[pairs[:, 0]]]
            if len(pairs):
                direct.append((pairs[:, 0], neighbour, pairs[:, 1]))
        second = []
        for mine, neighbour, theirs in direct:
            mine_of = np.full(len(self._views[neighbour].features), -1, np.int64)
            mine_of[theirs] = mine
            for far in self._adjacent.get(neighbour, ()):
                if far != anchor_id and far not in adjacent:
                    pairs = self._edge_pairs(neighbour, far)
                    rows = mine_of[pairs[:, 0]]
                    ok = rows >= 0
                    if ok.any():
                        second.append((rows[ok], far, pairs[ok, 1]))
        return direct + second

    def _observations(self, anchor_id: int, only: np.ndarray | None = None):
        """(keypoint rows (M,), (P (M, 3, 4), pixels (M, 2), centres (M, 3))) of the anchor's
        matches over two hops, at most one per keypoint and other view: a view reached
        through two neighbours at different keypoints is left out of that track (which one
        is right cannot be told, and choosing would make the points depend on the order the
        anchors came in)."""
        found = self._matches_two_hops(anchor_id, only)
        if not found:
            return np.zeros(0, np.int64), None
        rows = np.concatenate([r for r, _, _ in found]).astype(np.int64)
        view_ids = np.concatenate([np.full(len(r), v, np.int64) for r, v, _ in found])
        theirs = np.concatenate([t for _, _, t in found]).astype(np.int64)
        keep = unambiguous(rows, view_ids, theirs, len(self._views[anchor_id].features))
        pix = np.concatenate([self._views[v].features.keypoints[t] for _, v, t in found])
        views, at = np.unique(view_ids[keep], return_inverse=True)
        P = np.stack([self._projection(int(v)) for v in views])[at]
        centres = np.stack([self._views[int(v)].world_from_cam[:3, 3] for v in views])[at]
        return rows[keep], (P, pix[keep].astype(np.float64), centres)

    def _triangulate(
        self, requests: Mapping[int, np.ndarray | None]
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """{anchor: (points (N, 3), sigmas (N,))} of the keypoint rows asked for each anchor
        (None: all), NaN elsewhere and where none; one batched triangulation for all."""
        out, batch = {}, []
        for anchor_id, rows in requests.items():
            view = self._views[anchor_id]
            n = len(view.features)
            out[anchor_id] = (np.full((n, 3), np.nan), np.full(n, np.nan))
            only = None
            if rows is not None:
                only = np.zeros(n, bool)
                only[rows] = True
            kp_rows, obs = self._observations(anchor_id, only)
            if len(kp_rows):
                own = (
                    self._projection(anchor_id),
                    view.features.keypoints,
                    view.world_from_cam[:3, 3],
                )
                batch.append((anchor_id, pad_tracks(kp_rows, obs, own)))
        if batch:
            tracks = concat_tracks([t for _, t in batch])
            keep, X, angle = triangulate_tracks(*tracks[1:], self.cfg)
            owner = np.repeat(np.arange(len(batch)), [len(t[0]) for _, t in batch])[keep]
            kp_rows = tracks[0][keep]
            for k, (anchor_id, _) in enumerate(batch):
                mine = owner == k
                points, sigmas = out[anchor_id]
                points[kp_rows[mine]] = X[mine]
                ray = self.ray_sigma(self._views[anchor_id], X[mine])
                sigmas[kp_rows[mine]] = ray / np.sin(np.radians(angle[mine]))
        for anchor_id in requests:
            self._depth_points(self._views[anchor_id], *out[anchor_id])
        return out

    def _depth_points(self, view: AnchorView, points: np.ndarray, sigmas: np.ndarray) -> None:
        """Overwrite ``points`` / ``sigmas`` (N,) with the anchor's depth points where it has
        them."""
        if view.depth_points is None:
            return
        has_depth = np.isfinite(view.depth_points[:, 0])
        D = view.depth_points[has_depth]
        points[has_depth] = D
        depth_sigma = (
            self.cfg.depth_sigma_ratio
            * (D - view.world_from_cam[:3, 3])
            @ view.world_from_cam[:3, 2]
        )
        sigmas[has_depth] = np.maximum(depth_sigma, self.ray_sigma(view, D))

    def ray_sigma(self, view: AnchorView, X: np.ndarray) -> np.ndarray:
        """(n,) lateral 1σ of points at X seen from the anchor: the keypoint σ and the accuracy
        of the anchor's rotation (``floor_rotation_deg`` turns its rays), in quadrature. A
        triangulated point's σ divides it by the sine of its rays' angle: with anchor poses
        0.5° off and only the keypoint σ, the points' median error rose from 0.05 to 0.21 m
        while their median σ stayed 0.095 m (17 % beyond 5σ), and a pose solved on them came
        out 1.6 m / 17° off at 19σ (synth-2000; docs/results.md, "Anchor poses with errors").
        ``floor_position_m`` is not added here: at its default (2 mm, for exact anchors) it
        outweighed the keypoint σ of near points and refused right poses of small rooms."""
        cam = view.features.camera
        dist = np.linalg.norm(X - view.world_from_cam[:3, 3], axis=1)
        keypoint = dist * self.cfg.keypoint_sigma / (0.5 * (cam.fx + cam.fy))
        return np.hypot(keypoint, dist * np.radians(self.cfg.floor_rotation_deg))


def merge_pending(first: Pending, then: Pending) -> Pending:
    """The points two changes left pending, together."""
    out = dict(first)
    for a, rows in then.items():
        if a not in out:
            out[a] = rows
        elif out[a] is None or rows is None:
            out[a] = None
        else:
            out[a] = np.union1d(out[a], rows)
    return out
