"""Descriptor matching: nearest neighbours by one matrix product, Lowe's ratio test, one-to-one.

Similarities come from a single BLAS product per call: ORB's binary strings as ±1 vectors
(Hamming = (256 − a·b) / 2), SIFT's as float vectors (squared L2 = |a|² − (2 a·b − |b|²), the
bracket ranking the columns of a row). Matching a query against several anchors stacks their
descriptors into one product; the two best columns, the ratio test and the one-to-one rule are
taken per anchor (two passes over its block, no sort), so the same scene point seen by two
anchors does not make its own match ambiguous.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from relformer_ros.localizer.geometric.features import LocalFeatures


def _vectors(f: LocalFeatures, rows: np.ndarray | None) -> np.ndarray:
    desc = f.descriptors if rows is None else f.descriptors[rows]
    if f.backend == "orb":
        return np.unpackbits(desc, axis=1).astype(np.float32) * 2.0 - 1.0
    return desc.astype(np.float32)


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


def _top_two(block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def _block_matches(block, q_sq, dims, backend, ratio) -> np.ndarray:
    if block.shape[0] == 0 or block.shape[1] < 2:
        return np.zeros((0, 2), np.int64)
    best, first, second = _top_two(block)
    d1 = _distances(first, q_sq, dims, backend)
    d2 = _distances(second, q_sq, dims, backend)
    rows = np.nonzero(d1 < ratio * d2)[0]
    return _one_to_one(rows, best[rows], d1[rows]).astype(np.int64)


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
    q = _vectors(query, None)
    q_sq = np.einsum("ij,ij->i", q, q)
    blocks = [_vectors(a, r) for a, r in zip(anchors, anchor_rows, strict=True)]
    s = _similarities(q, np.concatenate(blocks), query.backend)
    out, start = [], 0
    for block, rows in zip(blocks, anchor_rows, strict=True):
        view = s[:, start : start + len(block)]
        pairs = _block_matches(view, q_sq, q.shape[1], query.backend, ratio)
        start += len(block)
        if rows is not None and len(pairs):
            pairs[:, 1] = rows[pairs[:, 1]]
        out.append(pairs)
    return out


def match_features(a: LocalFeatures, b: LocalFeatures, ratio: float) -> np.ndarray:
    """(M, 2) int64 (row in ``a``, row in ``b``) distinctive one-to-one matches."""
    return match_many(a, [b], ratio)[0]
