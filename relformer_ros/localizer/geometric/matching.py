"""Descriptor matching: nearest neighbours by one matrix product, Lowe's ratio test, one-to-one.

Distances come from a single BLAS product per call: ORB's binary strings as ±1 vectors
(Hamming = (256 − a·b) / 2), SIFT's as float vectors (squared L2 = |a|² + |b|² − 2 a·b). Matching
a query against several anchors stacks their descriptors into one product; the ratio test and
the one-to-one rule are applied per anchor, so the same scene point seen by two anchors does not
make its own match ambiguous.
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


def _distances(q: np.ndarray, db: np.ndarray, backend: str) -> np.ndarray:
    dot = q @ db.T
    if backend == "orb":
        return (q.shape[1] - dot) * 0.5
    sq = np.einsum("ij,ij->i", q, q)[:, None] + np.einsum("ij,ij->i", db, db)[None, :] - 2 * dot
    return np.sqrt(np.maximum(sq, 0.0))


def _ratio_one_to_one(d: np.ndarray, ratio: float) -> np.ndarray:
    """(M, 2) (row, column) matches of a distance block."""
    if d.shape[0] == 0 or d.shape[1] < 2:
        return np.zeros((0, 2), np.int64)
    best = np.argmin(d, axis=1)
    two = np.partition(d, 1, axis=1)[:, :2]
    rows = np.nonzero(two[:, 0] < ratio * two[:, 1])[0]
    cols = best[rows]
    # one-to-one: a column claimed twice keeps its closest row
    order = np.lexsort((two[rows, 0], cols))
    rows, cols = rows[order], cols[order]
    first = np.ones(len(cols), bool)
    first[1:] = cols[1:] != cols[:-1]
    keep = np.sort(np.nonzero(first)[0])
    pairs = np.stack([rows[keep], cols[keep]], axis=1)
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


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
    blocks = [_vectors(a, r) for a, r in zip(anchors, anchor_rows, strict=True)]
    d = _distances(_vectors(query, None), np.concatenate(blocks), query.backend)
    out, start = [], 0
    for block, rows in zip(blocks, anchor_rows, strict=True):
        pairs = _ratio_one_to_one(d[:, start : start + len(block)], ratio)
        start += len(block)
        if rows is not None and len(pairs):
            pairs[:, 1] = rows[pairs[:, 1]]
        out.append(pairs)
    return out


def match_features(a: LocalFeatures, b: LocalFeatures, ratio: float) -> np.ndarray:
    """(M, 2) int64 (row in ``a``, row in ``b``) distinctive one-to-one matches."""
    return match_many(a, [b], ratio)[0]
