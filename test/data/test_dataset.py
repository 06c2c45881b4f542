"""PairDataset contract: keys, shapes, relative pose conventions, seeding, pools, DataLoader."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from relformer_ros.data.pairs import PairMiningConfig, mine_pairs
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.transforms import TransformConfig, build_transform
from relformer_ros.geometry.poses import apply_relative_pose

SMALL = TransformConfig(resize=40, crop=32)


@pytest.fixture(scope="module")
def frames(rendered_scene):
    return read_seven_scenes(rendered_scene, "all")


def test_item_keys_shapes_and_relative_pose(frames):
    from relformer_ros.data.dataset import PairDataset

    pairs = [(frames[3], frames[0]), (frames[20], frames[14])]
    for frame in ("reference", "world"):
        ds = PairDataset(pairs, build_transform(SMALL, train=False), translation_frame=frame)
        assert len(ds) == 2
        item = ds[1]
        assert item["query_image"].shape == (3, 32, 32) and item["ref_image"].shape == (3, 32, 32)
        assert item["world_from_query"].shape == (4, 4) and item["rel_rotation"].shape == (3, 3)
        assert item["rel_translation"].shape == (3,) and item["rel_quat"].shape == (4,)
        assert item["scene"] == "synth-007" and item["query_path"].endswith(".color.png")
        q, r = pairs[1]
        Rq, Rr = q.world_from_cam[:3, :3], r.world_from_cam[:3, :3]
        np.testing.assert_allclose(item["rel_rotation"].numpy(), Rr.T @ Rq, atol=1e-6)
        dt = q.position - r.position
        expected_t = Rr.T @ dt if frame == "reference" else dt
        np.testing.assert_allclose(item["rel_translation"].numpy(), expected_t, atol=1e-6)
        back = apply_relative_pose(
            r.world_from_cam,
            item["rel_rotation"].double().numpy(),
            item["rel_translation"].double().numpy(),
            frame,
        )
        np.testing.assert_allclose(back, q.world_from_cam, atol=1e-5)
        assert item["rel_quat"][0] >= 0
        np.testing.assert_allclose(item["world_from_ref"].numpy(), r.world_from_cam, atol=1e-6)


def test_train_items_are_seeded_by_epoch(frames):
    from relformer_ros.data.dataset import PairDataset

    ds = PairDataset([(frames[1], frames[2])], build_transform(SMALL, train=True), seed=3)
    a = ds[0]["query_image"]
    torch.testing.assert_close(a, ds[0]["query_image"])
    ds.set_epoch(1)
    assert not torch.equal(a, ds[0]["query_image"])


def test_pool_dataset_samples_from_pool_and_batches(frames):
    from relformer_ros.data.dataset import PairDataset

    desc = np.stack([f.world_from_cam[:3, :].reshape(-1) for f in frames])
    pool = mine_pairs(
        frames, desc, cfg=PairMiningConfig(num_neighbors=4, max_distance=None, max_angle_deg=None)
    )
    ds = PairDataset(pool, build_transform(SMALL, train=True))
    assert len(ds) == len(pool.query_indices)
    refs = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        refs.add(ds[0]["ref_path"])
    allowed = {str(frames[i].image_path) for i in pool.neighbours[int(pool.query_indices[0])]}
    assert refs <= allowed and len(refs) > 1
    batch = next(iter(DataLoader(ds, batch_size=4)))
    assert batch["query_image"].shape == (4, 3, 32, 32) and batch["rel_rotation"].shape == (4, 3, 3)
    assert len(batch["scene"]) == 4


def test_validation(frames):
    import dataclasses

    from relformer_ros.data.dataset import PairDataset

    t = build_transform(SMALL, train=False)
    with pytest.raises(ValueError, match="translation_frame"):
        PairDataset([(frames[0], frames[1])], t, translation_frame="camera")
    other = dataclasses.replace(frames[1], scene="elsewhere")
    with pytest.raises(ValueError, match="mixes scenes"):
        PairDataset([(frames[0], other)], t)[0]
    with pytest.raises(IndexError):
        PairDataset([(frames[0], frames[1])], t)[1]
