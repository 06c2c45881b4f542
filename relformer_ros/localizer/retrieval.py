"""Anchor retrieval: the top-k anchors by cosine similarity of unit global descriptors."""

from __future__ import annotations

import numpy as np


def top_k(
    query: np.ndarray, database: np.ndarray, k: int, min_similarity: float = -1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the ``k`` most similar database descriptors, best first, above a threshold.

    Args:
        query: (D,) unit descriptor.
        database: (N, D) unit descriptors.
        k: how many to return at most.
        min_similarity: drop rows whose cosine similarity is below this.
    Returns:
        (rows (k',), similarities (k',)) with k' <= min(k, N).
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    database = np.asarray(database)
    if database.ndim != 2 or database.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    if query.shape != (database.shape[1],):
        raise ValueError(
            f"query descriptor {query.shape} does not match the database {database.shape}"
        )
    sims = database @ query.astype(database.dtype)
    k = min(k, sims.shape[0])
    rows = np.argpartition(-sims, k - 1)[:k]
    rows = rows[np.argsort(-sims[rows], kind="stable")]
    keep = sims[rows] >= min_similarity
    return rows[keep].astype(np.int64), sims[rows][keep].astype(np.float32)
