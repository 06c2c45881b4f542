"""Test side of the anchor-file tests: crafted files with a valid checksum, and a localizer's whole
anchor state (buffer, map, id counter) to compare before and after a refused load."""

from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from relformer_ros.localizer import persistence
from relformer_ros.localizer.localizer import Localizer


def read_payload(path: pathlib.Path) -> dict[str, Any]:
    return persistence.read_anchor_file(path)


def write_payload(payload: dict[str, Any], out: pathlib.Path) -> pathlib.Path:
    """Write ``payload`` as an anchor file whose checksum holds: a file only the field checks
    can refuse."""
    return persistence.write_payload(payload, out)


def craft(good: pathlib.Path, out: pathlib.Path, edit: Callable[[dict], None]) -> pathlib.Path:
    """A copy of the anchor file ``good`` with ``edit(payload)`` applied and a valid checksum."""
    payload = read_payload(good)
    edit(payload)
    return write_payload(payload, out)


def _bytes(a: np.ndarray | torch.Tensor | None) -> bytes | None:
    if a is None:
        return None
    if isinstance(a, torch.Tensor):
        a = a.float().numpy()
    return np.ascontiguousarray(a).tobytes()


def anchor_state(loc: Localizer) -> tuple:
    """Everything a load may change, as comparable bytes."""
    anchors = tuple(
        (
            a.id,
            _bytes(a.world_from_cam),
            _bytes(a.descriptor),
            _bytes(a.features.trans),
            None if a.local_features is None else _bytes(a.local_features.keypoints),
        )
        for a in loc.anchors()
    )
    m = loc.anchor_map
    anchor_map = (
        tuple(sorted((k, _bytes(v)) for k, v in m.edges.items())),
        tuple((i, _bytes(m.points(i)), _bytes(m.sigmas(i))) for i in m.ids),
    )
    return anchors, anchor_map, loc.buffer.next_id, id(loc.anchor_map)
