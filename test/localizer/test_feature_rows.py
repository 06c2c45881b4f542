"""Incremental feature rows: rows reused and grown, and an anchor buffer after any sequence of
adds and removals holds exactly what a buffer built afresh from its anchors holds."""

import numpy as np
import pytest
import torch

from relformer_ros.localizer.anchors import Anchor, AnchorBuffer, AnchorError, BufferConfig
from relformer_ros.localizer.feature_rows import MIN_ROWS, FeatureRows
from relformer_ros.model.relformer import Features, ProjectedReference


def _features(rng: np.random.Generator, cls=Features) -> Features:
    def t(*shape):
        return torch.from_numpy(rng.normal(size=(1, *shape)).astype(np.float32)).half()

    return cls(trans=t(4, 3, 3), rot=t(2, 3, 3), match=t(5, 2, 2))


def _anchor(rng: np.random.Generator, anchor_id: int) -> tuple[Anchor, ProjectedReference]:
    pose = np.eye(4)
    pose[:3, 3] = rng.uniform(-3, 3, 3)
    desc = rng.normal(size=8).astype(np.float32)
    anchor = Anchor(
        id=anchor_id,
        world_from_cam=pose,
        frame_id="map",
        stamp_ns=anchor_id,
        features=_features(rng),
        descriptor=desc / np.linalg.norm(desc),
        thumbnail=np.zeros((2, 2, 3), np.uint8),
    )
    return anchor, _features(rng, ProjectedReference)


def _assert_same_stacks(a: AnchorBuffer, b: AnchorBuffer) -> None:
    np.testing.assert_array_equal(a.stacked_ids, b.stacked_ids)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    np.testing.assert_array_equal(a.world_from_anchor, b.world_from_anchor)
    if not len(a):
        return
    rows = np.random.default_rng(0).permutation(len(a))
    for name in ("feature_rows", "projected_rows"):
        x, y = getattr(a, name)(rows), getattr(b, name)(rows)
        for field in ("trans", "rot", "match"):
            assert torch.equal(getattr(x, field), getattr(y, field)), (name, field)


def test_rows_are_written_once_reused_after_removal_and_grown_when_full():
    rng = np.random.default_rng(1)
    rows = FeatureRows()
    feats = {k: _features(rng) for k in range(MIN_ROWS + 5)}
    for k, f in feats.items():
        rows.put(k, f)
    assert len(rows) == MIN_ROWS + 5
    freed = rows.row(3)
    rows.remove(3)
    rows.put(100, feats[0])
    assert rows.row(100) == freed  # the freed row, not a new one
    index = torch.tensor([rows.row(k) for k in (7, 100, MIN_ROWS + 4)])
    got = rows.take(index)
    for i, k in enumerate((7, 0, MIN_ROWS + 4)):
        assert torch.equal(got.trans[i], feats[k].trans[0].float())
        assert got.trans.dtype == torch.float32


def test_a_row_of_another_shape_is_refused_and_changes_nothing():
    rng = np.random.default_rng(2)
    rows = FeatureRows()
    rows.put(1, _features(rng))
    bad = Features(trans=torch.zeros(1, 4, 3, 2), rot=torch.zeros(1, 2, 3, 3), match=None)
    with pytest.raises(ValueError, match="trans"):
        rows.put(2, bad)
    assert len(rows) == 1
    buffer = AnchorBuffer("map")
    anchor, projected = _anchor(rng, 1)
    buffer.add(anchor, projected)
    other, _ = _anchor(rng, 2)
    with pytest.raises(AnchorError, match="anchor 2"):
        buffer.add(other, bad)
    assert buffer.ids == [1]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dedup", ["off", "replace"])
def test_incremental_stacks_equal_a_fresh_build_after_random_adds_and_removals(seed, dedup):
    rng = np.random.default_rng(seed)
    cfg = BufferConfig(capacity=25, evict="oldest", dedup=dedup, dedup_distance_m=0.8)
    buffer = AnchorBuffer("map", cfg)
    projected = {}
    for step in range(120):
        if len(buffer) and rng.random() < 0.35:
            buffer.remove(int(rng.choice(buffer.ids)))
        elif rng.random() < 0.03:
            buffer.clear()
        else:
            anchor, proj = _anchor(rng, buffer.new_id())
            buffer.add(anchor, proj)
            projected[anchor.id] = proj
        if step % 10 == 0:  # the stacks are read between changes, as frames do
            assert len(buffer.stacked_ids) == len(buffer)
        fresh = AnchorBuffer("map", cfg)
        fresh.replace_all(list(buffer), [projected[i] for i in buffer.ids], buffer.next_id)
        _assert_same_stacks(buffer, fresh)
