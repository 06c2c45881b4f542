"""The neighbours of the anchors added after one that leaves the map (removal, eviction).

An anchor chooses its covisible neighbours once, when it is added, among the anchors then in the
map (``AnchorMap.covisible``). When an anchor leaves, the later anchors that had it among their
candidates would have chosen otherwise without it: ``plan`` (at the change's commit, the
leaving anchor still in the map) keeps what is needed to re-choose theirs, and ``run`` (after the
commit, on the map thread) re-chooses them, matches the new pairs outside the owner's lock and
relinks them under it, so that the map equals one built afresh from the anchors left.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from relformer_ros.localizer.geometric.anchor_map import (
    AnchorMap,
    AnchorView,
    Pending,
    merge_pending,
)


@dataclasses.dataclass(frozen=True)
class Rematch:
    """An anchor leaving the map: its view, the anchors before it in the map's order and those
    after it that face it, and the global descriptors (rows as ``stacked_ids``) of all of them."""

    removed: AnchorView
    earlier: frozenset[int]
    later: tuple[int, ...]
    stacked_ids: np.ndarray
    descriptors: np.ndarray


def plan(
    anchor_map: AnchorMap, anchor_id: int, stacked_ids: np.ndarray, descriptors: np.ndarray
) -> Rematch | None:
    """What re-choosing after ``anchor_id`` leaves needs (None: no later anchor could have
    chosen it); call it before ``unlink``. ``descriptors`` must still hold the anchor's row
    (the buffer's arrays are replaced, never changed in place, so the ones taken before its
    removal stay as they were)."""
    if anchor_id not in anchor_map:
        return None
    later = anchor_map.later_facing(anchor_id)
    if not later:
        return None
    ids, _ = anchor_map.order()
    earlier = frozenset(ids[: int(np.flatnonzero(ids == anchor_id)[0])].tolist())
    return Rematch(anchor_map.view(anchor_id), earlier, tuple(later), stacked_ids, descriptors)


def run(anchor_map: AnchorMap, job: Rematch, lock: threading.Lock) -> Pending:
    """Re-choose, match and relink the later anchors' neighbours (the map no longer holds
    ``job.removed``); the points to recompute."""
    row = {int(i): r for r, i in enumerate(job.stacked_ids.tolist())}
    ids, _ = anchor_map.order()
    later = [a for a in job.later if a in anchor_map]
    if not later:
        return {}
    # the map's anchors as they were at the plan (an anchor the same change added comes after
    # every later one, so it is no candidate of theirs), then the removed one
    known = [row[int(i)] for i in ids if int(i) in row]
    candidates = job.descriptors[[*known, row[job.removed.id]]]
    sims = (job.descriptors[[row[a] for a in later]] @ candidates.T).astype(np.float64)
    sims = np.concatenate([sims[:, :-1], np.full((len(later), len(ids) - len(known)), -np.inf),
                           sims[:, -1:]], axis=1)  # fmt: skip
    # its place among the anchors left (another one the same change removed may have gone)
    position = sum(int(i) in job.earlier for i in ids)
    pending: Pending = {}
    plans = anchor_map.rechoices(job.removed, position, later, sims)
    for anchor_id, drop, add, chosen in plans:
        view = anchor_map.view(anchor_id)
        matched = [(anchor_map.view(a), anchor_map.verified_matches(anchor_map.view(a), view))
                   for a in add]  # fmt: skip
        with lock:
            change = anchor_map.relink(anchor_id, drop, matched, chosen)
            pending = merge_pending(pending, change)
    return pending
