"""Pair mining: descriptor nearest neighbours filtered by pose bounds, and the scene split.

A query's pool holds its nearest neighbours by global image descriptor (cosine similarity) that
pass the pose bounds; training samples pairs from it. ``leave_one_scene_out`` splits seen from
unseen scenes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from relformer_ros.data.frame import PosedFrame
from relformer_ros.geometry.errors import rotation_error_deg

Descriptors = np.ndarray | Callable[[PosedFrame], np.ndarray]


@dataclasses.dataclass(frozen=True)
class PairMiningConfig:
    """How a query's reference pool is chosen (defaults suit indoor scenes)."""

    num_neighbors: int = 40  # descriptor neighbours considered per query (the paper keeps 40)
    max_distance: float | None = 2.0  # metres between camera centres; None: unbounded
    min_distance: float = 0.0  # metres; > 0 drops near-duplicates
    max_angle_deg: float | None = 60.0  # relative rotation angle; None: unbounded
    exclude_same_sequence: bool = False  # only pair across sequences (like 7-Scenes test pairs)
    chunk_size: int = 512  # queries per similarity block (memory: chunk x database floats)


@dataclasses.dataclass(frozen=True, eq=False)
class PairPool:
    """For each query, the database frames it may be paired with, best descriptor match first.

    Attributes:
        queries, database: the frames (the same list when mining within one set).
        neighbours: one (k_i,) int array of database indices per query (k_i may be 0).
    """

    queries: Sequence[PosedFrame]
    database: Sequence[PosedFrame]
    neighbours: tuple[np.ndarray, ...]

    @property
    def query_indices(self) -> np.ndarray:
        """Indices of queries with a non-empty pool."""
        return np.array([i for i, n in enumerate(self.neighbours) if len(n)], dtype=np.int64)

    def sample(self, query: int, rng: np.random.Generator) -> tuple[PosedFrame, PosedFrame]:
        """(query, reference) with the reference drawn uniformly from the query's pool."""
        pool = self.neighbours[query]
        if len(pool) == 0:
            raise IndexError(f"query {query} has no neighbours")
        return self.queries[query], self.database[int(rng.choice(pool))]

    def pairs(self, per_query: int | None = None) -> list[tuple[int, int]]:
        """(query index, database index) of the best ``per_query`` neighbours (all if None)."""
        return [(q, int(d)) for q, n in enumerate(self.neighbours) for d in n[:per_query]]

    def frame_pairs(self, per_query: int | None = None) -> list[tuple[PosedFrame, PosedFrame]]:
        """Like ``pairs`` but as (query, reference) frames."""
        return [(self.queries[q], self.database[d]) for q, d in self.pairs(per_query)]


def _descriptor_matrix(frames: Sequence[PosedFrame], desc: Descriptors) -> np.ndarray:
    if callable(desc):
        mat = np.stack([np.asarray(desc(f), dtype=np.float32).reshape(-1) for f in frames])
    else:
        mat = np.asarray(desc, dtype=np.float32)
    if mat.ndim != 2 or mat.shape[0] != len(frames):
        raise ValueError(f"descriptors must be (N={len(frames)}, D), got {mat.shape}")
    if not np.all(np.isfinite(mat)):
        raise ValueError("descriptors contain NaN or inf")
    return mat / np.maximum(np.linalg.norm(mat, axis=1, keepdims=True), 1e-12)


def _codes(a: list, b: list) -> tuple[np.ndarray, np.ndarray]:
    """Integer labels of the items of two lists, equal where the items are equal."""
    table: dict = {}
    codes = [table.setdefault(x, len(table)) for x in [*a, *b]]
    return np.array(codes[: len(a)], dtype=np.int64), np.array(codes[len(a) :], dtype=np.int64)


def rotation_angle_deg(world_from_a: np.ndarray, world_from_b: np.ndarray) -> np.ndarray:
    """Angle in degrees of the relative rotation between (..., 4, 4) poses.

    The geodesic ``geometry.errors.rotation_error_deg`` of their rotation blocks.
    """
    return rotation_error_deg(world_from_a[..., :3, :3], world_from_b[..., :3, :3])


def mine_pairs(
    queries: Sequence[PosedFrame],
    query_descriptors: Descriptors,
    database: Sequence[PosedFrame] | None = None,
    database_descriptors: Descriptors | None = None,
    cfg: PairMiningConfig | None = None,
) -> PairPool:
    """Mine reference pools by cosine similarity of global descriptors.

    For each query, the ``cfg.num_neighbors`` most similar database frames of the same scene
    (never the query itself) are kept if they pass the pose bounds. With ``database=None`` the
    queries are their own database.

    Args:
        queries, database: frames; descriptors are (N, D) arrays or a callable frame -> (D,).
    """
    cfg = cfg or PairMiningConfig()
    same_set = database is None
    if same_set:
        database, database_descriptors = queries, query_descriptors
    elif database_descriptors is None:
        raise ValueError("database_descriptors are required with a database")
    q_desc = _descriptor_matrix(queries, query_descriptors)
    d_desc = q_desc if same_set else _descriptor_matrix(database, database_descriptors)
    if q_desc.shape[1] != d_desc.shape[1]:
        raise ValueError(f"descriptor sizes differ: {q_desc.shape[1]} vs {d_desc.shape[1]}")
    q_scene, d_scene = _codes([f.scene for f in queries], [f.scene for f in database])
    q_seq, d_seq = _codes(
        [(f.scene, f.sequence) for f in queries], [(f.scene, f.sequence) for f in database]
    )
    q_pose = np.stack([f.world_from_cam for f in queries])
    d_pose = np.stack([f.world_from_cam for f in database])
    k = min(cfg.num_neighbors, len(database))
    neighbours: list[np.ndarray] = []
    for start in range(0, len(queries), cfg.chunk_size):
        stop = min(start + cfg.chunk_size, len(queries))
        sim = q_desc[start:stop] @ d_desc.T
        invalid = q_scene[start:stop, None] != d_scene[None, :]
        if cfg.exclude_same_sequence:
            invalid |= q_seq[start:stop, None] == d_seq[None, :]
        if same_set:
            invalid[np.arange(stop - start), np.arange(start, stop)] = True
        sim[invalid] = -np.inf
        top = np.argpartition(-sim, k - 1, axis=1)[:, :k] if k > 0 else np.zeros((stop - start, 0))
        for row, cand in enumerate(top.astype(np.int64)):
            cand = cand[np.argsort(-sim[row, cand], kind="stable")]
            cand = cand[np.isfinite(sim[row, cand])]
            qi = start + row
            dist = np.linalg.norm(d_pose[cand, :3, 3] - q_pose[qi, :3, 3], axis=1)
            keep = dist >= cfg.min_distance
            if cfg.max_distance is not None:
                keep &= dist <= cfg.max_distance
            if cfg.max_angle_deg is not None:
                keep &= rotation_angle_deg(q_pose[qi], d_pose[cand]) <= cfg.max_angle_deg
            neighbours.append(cand[keep])
    return PairPool(queries=queries, database=database, neighbours=tuple(neighbours))


def leave_one_scene_out(
    frames: Sequence[PosedFrame], held_out: str
) -> tuple[list[PosedFrame], list[PosedFrame]]:
    """(seen, unseen): frames of every other scene, and of ``held_out`` (for unseen-scene tests)."""
    scenes = {f.scene for f in frames}
    if held_out not in scenes:
        raise ValueError(f"scene {held_out!r} not among {sorted(scenes)}")
    seen = [f for f in frames if f.scene != held_out]
    unseen = [f for f in frames if f.scene == held_out]
    return seen, unseen
