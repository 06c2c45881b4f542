"""Batch-1 feature tensors of many keys in one preallocated tensor per field, a row per key.

The anchor buffer's hot path indexes a few rows of all anchors' features; stacking every
anchor's tensors anew after each change cost a full copy of the buffer (about a second at
1,000 anchors). Here a new key writes only its own row: a freed row is reused first, and when
none is left the storage doubles (amortised O(1) per add). Removing a key only frees its row.
"""

from __future__ import annotations

import dataclasses

import torch

from relformer_ros.model.relformer import Features

MIN_ROWS = 16


class FeatureRows:
    """Rows of batch-1 ``Features`` (or a subclass) keyed by int; not thread-safe (the owner
    holds its lock). Every key's tensors must have the shapes of the first key's."""

    def __init__(self) -> None:
        self._store: Features | None = None
        self._row: dict[int, int] = {}
        self._free: list[int] = []

    def __len__(self) -> int:
        return len(self._row)

    def row(self, key: int) -> int:
        """The storage row of ``key`` (KeyError if absent)."""
        return self._row[key]

    def put(self, key: int, feats: Features) -> None:
        """Store ``feats`` (batch 1) as ``key``'s row (replacing its previous row, if any).

        ValueError (nothing changed) when a field's shape or presence differs from the stored
        ones."""
        if len(feats) != 1:
            raise ValueError(f"expected batch-1 features, got a batch of {len(feats)}")
        self.check(feats)
        if self._store is None:
            self._store = feats.map(lambda t: t.new_zeros((MIN_ROWS, *t.shape[1:])))
        if key in self._row:
            row = self._row[key]
        else:
            row = self._free.pop() if self._free else self._grow()
        for f in dataclasses.fields(feats):
            value = getattr(feats, f.name)
            if value is not None:
                getattr(self._store, f.name)[row] = value[0]
        self._row[key] = row

    def remove(self, key: int) -> None:
        """Free ``key``'s row (KeyError if absent)."""
        self._free.append(self._row.pop(key))

    def clear(self) -> None:
        """Forget every key and release the storage."""
        self._store, self._row, self._free = None, {}, []

    def take(self, rows: torch.Tensor) -> Features:
        """float32 copies of the given storage ``rows`` (a (k,) long tensor), in that order."""
        if self._store is None:
            raise KeyError("no rows stored")
        return self._store.map(lambda t: t.index_select(0, rows).float())

    def check(self, feats: Features) -> None:
        """ValueError unless ``feats`` has the stored fields and shapes (anything fits while
        empty)."""
        if self._store is None:
            return
        for f in dataclasses.fields(feats):
            new, old = getattr(feats, f.name), getattr(self._store, f.name)
            if (new is None) != (old is None) or (
                new is not None and new.shape[1:] != old.shape[1:]
            ):
                have = None if old is None else tuple(old.shape[1:])
                got = None if new is None else tuple(new.shape[1:])
                raise ValueError(f"features '{f.name}' of shape {got}, the stored ones {have}")

    def _grow(self) -> int:
        """A new row at the end, doubling the storage when it is full; returns its index."""
        used = len(self._row) + len(self._free)
        capacity = len(self._store)
        if used == capacity:
            self._store = self._store.map(
                lambda t: torch.cat([t, t.new_zeros((capacity, *t.shape[1:]))])
            )
        return used
