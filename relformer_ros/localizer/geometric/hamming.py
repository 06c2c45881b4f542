"""Exact Hamming nearest neighbours of binary (ORB) descriptors: faiss, on one thread.

faiss's flat binary index compares 256-bit strings by XOR and popcount (no approximation): the
two nearest anchor descriptors of each query descriptor in about a third of the time of the
±1 float32 matrix product on one AVX2 core (docs/performance.md), without a distance matrix in
memory, and on the calling thread only (the call releases the GIL, so it runs beside the
network). OpenMP keeps its thread count per calling thread, so every call sets it to one: a
pool of one thread per core beside the busy network thread spins at its barriers (matching
took 20-50x longer so in a measurement). Without faiss, ``available`` is False and the caller
takes the float path.
"""

from __future__ import annotations

import logging

import numpy as np

logger = logging.getLogger(__name__)

try:
    import faiss
except ImportError as e:  # the float product stands in (slower, same matches)
    faiss = None
    logger.info("faiss is not installed (%s): ORB matching uses the float product", e)


def available() -> bool:
    """Whether ``top_two`` can run (faiss imported)."""
    return faiss is not None


def top_two(query: np.ndarray, database: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per row of ``query`` (Nq, B) uint8 packed bits, against ``database`` (Ndb >= 2, B):
    (index of the nearest row, its Hamming distance, the runner-up's distance), the distances
    float64."""
    if database.shape[0] < 2 or database.shape[1] != query.shape[1]:
        raise ValueError(f"need >= 2 database rows of {query.shape[1]} bytes, got {database.shape}")
    faiss.omp_set_num_threads(1)  # OpenMP's thread count is per calling thread
    index = faiss.IndexBinaryFlat(8 * query.shape[1])
    index.add(np.ascontiguousarray(database))
    distances, rows = index.search(np.ascontiguousarray(query), 2)
    return rows[:, 0].astype(np.int64), *distances.T.astype(np.float64)
