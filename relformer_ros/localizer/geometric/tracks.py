"""Tracks of an anchor's keypoints across the anchor map, padded into batches, and their
triangulation (DLT, the views that reproject badly dropped, DLT again; the ray angle checked).
What ``AnchorMap`` triangulates its points with (``anchor_map``)."""

from __future__ import annotations

import numpy as np

from relformer_ros.geometry.triangulation import (
    reprojection_errors,
    triangulate_dlt,
    triangulation_angle_deg,
)
from relformer_ros.localizer.geometric.config import GeometryConfig

MAX_TRACK_VIEWS = 8
"""Views in one track at most (the anchor, then its direct matches, then two-hop ones)."""


def pad_tracks(rows, obs, own):
    """Tracks padded to the longest: (kp rows (T,), P (T, L, 3, 4), uv (T, L, 2),
    centres (T, L, 3), valid (T, L)); view 0 of every track is the anchor itself, and a track
    keeps its first ``MAX_TRACK_VIEWS`` - 1 matches (the cost grows with L²).

    ``obs`` = (P (M, 3, 4), uv (M, 2), centres (M, 3)) of the matches, ``rows`` their (M,)
    keypoint rows in the anchor; ``own`` = (P (3, 4), keypoints (N, 2), centre (3,)).
    """
    order = np.argsort(rows, kind="stable")
    rows = rows[order]
    kp_rows, start, counts = np.unique(rows, return_index=True, return_counts=True)
    slot = np.arange(len(rows)) - np.repeat(start, counts) + 1
    if len(slot) and slot.max() >= MAX_TRACK_VIEWS:  # the first ones (direct matches) stay
        order, rows, slot = (
            order[slot < MAX_TRACK_VIEWS],
            rows[slot < MAX_TRACK_VIEWS],
            slot[slot < MAX_TRACK_VIEWS],
        )
        counts = np.minimum(counts, MAX_TRACK_VIEWS - 1)
    T, L = len(kp_rows), int(counts.max()) + 1
    P, uv, centres = np.zeros((T, L, 3, 4)), np.zeros((T, L, 2)), np.zeros((T, L, 3))
    valid = np.zeros((T, L), bool)
    P[:, 0], uv[:, 0], centres[:, 0], valid[:, 0] = own[0], own[1][kp_rows], own[2], True
    track = np.repeat(np.arange(T), counts)
    P[track, slot], uv[track, slot] = obs[0][order], obs[1][order]
    centres[track, slot], valid[track, slot] = obs[2][order], True
    return kp_rows, P, uv, centres, valid


def concat_tracks(parts):
    """The padded tracks of several anchors as one batch, padded to the longest."""
    L = max(p[1].shape[1] for p in parts)

    def pad(a):
        return np.concatenate([a, np.zeros((a.shape[0], L - a.shape[1], *a.shape[2:]), a.dtype)], 1)

    kp_rows = np.concatenate([p[0] for p in parts])
    return (kp_rows, *(np.concatenate([pad(p[i]) for p in parts]) for i in range(1, 5)))


def _reprojecting(P, uv, X, views, cfg: GeometryConfig) -> np.ndarray:
    """(T, L) the ``views`` in which X reprojects within the bound."""
    with np.errstate(invalid="ignore"):
        return views & (reprojection_errors(P, uv, X) <= cfg.max_triangulation_error_px)


def triangulate_tracks(P, uv, centres, valid, cfg: GeometryConfig):
    """Triangulate, drop the views that reproject badly, triangulate again; keep the tracks
    whose own view and at least one other pass both times and whose rays are wide enough.
    Returns (indices of the tracks kept, their points, their ray angles)."""
    X1 = triangulate_dlt(P, uv, valid)
    good = _reprojecting(P, uv, finite_or_zero(X1), valid, cfg)
    # only the tracks that lost a view change: the others' second system is the first one
    X2, redo = X1.copy(), np.nonzero((good != valid).any(axis=1))[0]
    if len(redo):
        X2[redo] = triangulate_dlt(P[redo], uv[redo], good[redo])
    finite = np.all(np.isfinite(X2), axis=1)
    good2 = _reprojecting(P, uv, finite_or_zero(X2), good, cfg)
    angle = triangulation_angle_deg(centres, finite_or_zero(X2), good2)
    keep = finite & good[:, 0] & good2[:, 0] & (good2.sum(1) >= cfg.min_track_views)
    keep &= (good2 == good).all(1) & (angle >= cfg.min_triangulation_angle_deg)
    return np.nonzero(keep)[0], X2[keep], angle[keep]


def unambiguous(rows: np.ndarray, views: np.ndarray, theirs: np.ndarray, n: int) -> np.ndarray:
    """(M,) indices, in order, of the first of each (row, view) whose every occurrence names
    the same keypoint ``theirs`` of that view (rows < ``n``)."""
    _, first, inverse = np.unique(views * n + rows, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    lowest = np.full(len(first), np.iinfo(np.int64).max)
    highest = np.full(len(first), -1)
    np.minimum.at(lowest, inverse, theirs)
    np.maximum.at(highest, inverse, theirs)
    return np.sort(first[lowest == highest])


def finite_or_zero(X: np.ndarray) -> np.ndarray:
    """``X`` with its non-finite entries 0 (a failed DLT), for the checks that follow."""
    return np.where(np.isfinite(X), X, 0.0)
