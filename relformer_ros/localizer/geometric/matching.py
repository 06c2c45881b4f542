"""Descriptor matching of two feature sets: nearest neighbours, Lowe's ratio test, one-to-one."""

from __future__ import annotations

import cv2
import numpy as np

from relformer_ros.localizer.geometric.features import LocalFeatures

_NORMS = {"orb": cv2.NORM_HAMMING, "sift": cv2.NORM_L2}


def match_features(a: LocalFeatures, b: LocalFeatures, ratio: float) -> np.ndarray:
    """(M, 2) int64 index pairs (row in ``a``, row in ``b``) of distinctive one-to-one matches.

    Each feature of ``a`` takes its nearest neighbour in ``b`` when it is closer than ``ratio``
    times the second nearest; a feature of ``b`` claimed twice keeps only its closest match.
    The cost is |a|·|b| distance evaluations (brute force, bounded by the keypoint budget).
    """
    if a.backend != b.backend:
        raise ValueError(f"cannot match {a.backend} features with {b.backend} features")
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    matcher = cv2.BFMatcher(_NORMS[a.backend])
    da, db = a.descriptors, b.descriptors
    if a.backend == "sift":
        da, db = da.astype(np.float32), db.astype(np.float32)
    knn = matcher.knnMatch(da, db, k=2)
    rows = [
        (m[0].queryIdx, m[0].trainIdx, m[0].distance)
        for m in knn
        if len(m) == 2 and (m[0].distance < ratio * m[1].distance)
    ]
    if not rows:
        return np.zeros((0, 2), np.int64)
    arr = np.array(rows, dtype=np.float64)
    # one-to-one: sort by distance, keep the first claim of each feature of b
    arr = arr[np.argsort(arr[:, 2], kind="stable")]
    _, first = np.unique(arr[:, 1], return_index=True)
    kept = arr[np.sort(first)]
    kept = kept[np.argsort(kept[:, 0], kind="stable")]
    return kept[:, :2].astype(np.int64)
