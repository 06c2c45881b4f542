"""Descriptor matching: the two nearest neighbours per anchor, Lowe's ratio test, one-to-one.

ORB's binary strings are compared by exact Hamming distance (``hamming``: faiss, one thread);
without faiss, and for SIFT's float vectors, the distances come from a single BLAS product per
call: ORB's strings as ±1 vectors (Hamming = (256 − a·b) / 2), SIFT's as float vectors (squared
L2 = |a|² − (2 a·b − |b|²), the bracket ranking the columns of a row). Matching a query against
several anchors takes the two nearest neighbours, the ratio test and the one-to-one rule per
anchor, so the same scene point seen by two anchors does not make its own match ambiguous.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from relformer_ros.localizer.geometric import hamming
from relformer_ros.localizer.geometric.features import LocalFeatures

# (index of the nearest anchor row, its distance, the runner-up's distance) per query row
TopTwo = tuple[np.ndarray, np.ndarray, np.ndarray]


def _vectors(backend: str, descriptors: np.ndarray) -> np.ndarray:
    """Descriptors as float32 vectors (ORB's bits as ±1)."""
    if backend == "orb":
        return np.unpackbits(descriptors, axis=1).astype(np.float32) * 2.0 - 1.0
    return descriptors.astype(np.float32)


def _similarities(q: np.ndarray, db: np.ndarray, backend: str) -> np.ndarray:
    """(Nq, Ndb) float32, larger is closer: a·b (ORB) or 2 a·b − |b|² (SIFT)."""
    s = q @ db.T
    if backend != "orb":
        s *= 2.0
        s -= np.einsum("ij,ij->i", db, db)[None, :]
    return s


def _distances(s: np.ndarray, q_sq: np.ndarray, dims: int, backend: str) -> np.ndarray:
    """Descriptor distances of similarities ``s`` (rows of the query with |q|² = ``q_sq``)."""
    if backend == "orb":
        return (dims - s) * 0.5
    return np.sqrt(np.maximum(q_sq - s, 0.0))


def _top_two_of_block(block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of a similarity block: the best column, its and the runner-up's similarity.
    The best entries are overwritten (the block is a scratch view)."""
    rows = np.arange(block.shape[0])
    best = block.argmax(axis=1)
    first = block[rows, best]
    block[rows, best] = -np.inf
    return best, first, block.max(axis=1)


def _one_to_one(rows: np.ndarray, cols: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(M, 2) (row, column) pairs, sorted by row; a column claimed twice keeps its closest row."""
    order = np.lexsort((dist, cols))
    rows, cols = rows[order], cols[order]
    first = np.ones(len(cols), bool)
    first[1:] = cols[1:] != cols[:-1]
    pairs = np.stack([rows[first], cols[first]], axis=1)
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


def _matches(top: TopTwo | None, ratio: float) -> np.ndarray:
    if top is None:
        return np.zeros((0, 2), np.int64)
    best, d1, d2 = top
    rows = np.nonzero(d1 < ratio * d2)[0]
    return _one_to_one(rows, best[rows], d1[rows]).astype(np.int64)


def _float_top_two(query: LocalFeatures, descriptors: list[np.ndarray]) -> list[TopTwo | None]:
    """The two nearest neighbours per anchor from one stacked float product."""
    dims = query.descriptors.shape[1] * (8 if query.backend == "orb" else 1)
    q = _vectors(query.backend, query.descriptors)
    q_sq = np.einsum("ij,ij->i", q, q)
    db = _vectors(query.backend, np.concatenate(descriptors))
    s = _similarities(q, db, query.backend)
    out, start = [], 0
    for d in descriptors:
        block, start = s[:, start : start + len(d)], start + len(d)
        if len(d) < 2:
            out.append(None)
            continue
        best, first, second = _top_two_of_block(block)
        d1, d2 = (_distances(x, q_sq, dims, query.backend) for x in (first, second))
        out.append((best, d1, d2))
    return out


def _top_two(query: LocalFeatures, descriptors: list[np.ndarray]) -> list[TopTwo | None]:
    if query.backend == "orb" and hamming.available():
        return [None if len(d) < 2 else hamming.top_two(query.descriptors, d) for d in descriptors]
    return _float_top_two(query, descriptors)


def match_many(
    query: LocalFeatures,
    anchors: Sequence[LocalFeatures],
    ratio: float,
    anchor_rows: Sequence[np.ndarray | None] | None = None,
) -> list[np.ndarray]:
    """Per anchor, (M, 2) int64 (query row, anchor row) matches of distinctive one-to-one pairs.

    ``anchor_rows``: per anchor, the rows that may be matched (None: all), e.g. only keypoints
    with a map point. The cost is |query| · Σ|anchor rows| distance evaluations.
    """
    anchor_rows = list(anchor_rows) if anchor_rows is not None else [None] * len(anchors)
    for a in anchors:
        if a.backend != query.backend:
            raise ValueError(f"cannot match {query.backend} features with {a.backend} features")
    if len(query) < 1 or not anchors:
        return [np.zeros((0, 2), np.int64) for _ in anchors]
    descriptors = [
        a.descriptors if r is None else a.descriptors[r]
        for a, r in zip(anchors, anchor_rows, strict=True)
    ]
    out = []
    for top, rows in zip(_top_two(query, descriptors), anchor_rows, strict=True):
        pairs = _matches(top, ratio)
        if rows is not None and len(pairs):
            pairs[:, 1] = rows[pairs[:, 1]]
        out.append(pairs)
    return out


def match_features(a: LocalFeatures, b: LocalFeatures, ratio: float) -> np.ndarray:
    """(M, 2) int64 (row in ``a``, row in ``b``) distinctive one-to-one matches."""
    return match_many(a, [b], ratio)[0]
