"""The feature cache key: what the stored maps depend on, and nothing else."""

import dataclasses

import pytest
import torch

from relformer_ros.config import replace
from relformer_ros.data.datasets import DatasetConfig, load_frames
from relformer_ros.model.config import preset
from relformer_ros.training.config import TrainConfig
from relformer_ros.training.feature_bank import FeatureBank, bank_key


def test_key_follows_the_stored_maps_not_the_heads(tiny_scenes_root):
    frames = load_frames(DatasetConfig(root=str(tiny_scenes_root), split="train"))
    cfg = preset("tiny")
    key = bank_key(cfg, frames, 1, 0)
    # same backbone maps: the conv ablation and other rotation parameters share the cache
    assert bank_key(replace(cfg, variant="conv"), frames, 1, 0) == key
    assert bank_key(replace(cfg, rotation_repr="quat"), frames, 1, 0) == key
    # pool_mode changes nothing where nothing is reduced
    unreduced = dataclasses.replace(cfg, rot=dataclasses.replace(cfg.rot, pool_mode="unshuffle"))
    assert bank_key(unreduced, frames, 1, 0) == key
    # no maps (baseline), other pooling or pool mode, views, seed or images: another cache
    pooled = dataclasses.replace(cfg, rot=dataclasses.replace(cfg.rot, pool=2))
    unshuffled = dataclasses.replace(
        pooled, rot=dataclasses.replace(pooled.rot, pool_mode="unshuffle")
    )
    others = [
        bank_key(replace(cfg, variant="baseline"), frames, 1, 0),
        bank_key(pooled, frames, 1, 0),
        bank_key(unshuffled, frames, 1, 0),
        bank_key(cfg, frames, 2, 0),
        bank_key(cfg, frames, 2, 1),
        bank_key(cfg, frames[:-1], 1, 0),
    ]
    assert key not in others and len(set(others)) == len(others)


def test_key_changes_when_a_dataset_is_written_again_in_place(tiny_scenes_root, tmp_path):
    import shutil

    import numpy as np

    root = tmp_path / "copy"
    shutil.copytree(tiny_scenes_root, root)
    frames = load_frames(DatasetConfig(root=str(root), split="train"))
    cfg = preset("tiny")
    key = bank_key(cfg, frames, 1, 0)
    assert bank_key(cfg, load_frames(DatasetConfig(root=str(root), split="train")), 1, 0) == key
    # another trajectory at the same paths: the poses differ
    moved = [dataclasses.replace(frames[0], world_from_cam=np.eye(4)), *frames[1:]]
    assert bank_key(cfg, moved, 1, 0) != key
    # an image rewritten with other content
    with open(frames[0].image_path, "ab") as f:
        f.write(b"\0")
    assert bank_key(cfg, frames, 1, 0) != key


def test_turned_copies_store_their_turns_and_poses_follow(tiny_scenes_root, tmp_path):
    import numpy as np
    import torch

    from relformer_ros.data.view_rotation import ViewRotationConfig, fits
    from relformer_ros.geometry.rotations import is_rotation_matrix
    from relformer_ros.model.relformer import build_model
    from relformer_ros.training.feature_bank import cached_bank, compute_bank

    frames = load_frames(DatasetConfig(root=str(tiny_scenes_root), split="train"))[:4]
    torch.manual_seed(0)
    model = build_model(preset("tiny")).eval()
    turn = ViewRotationConfig(max_yaw_deg=8.0, max_pitch_deg=1.0, max_roll_deg=1.0)
    assert bank_key(model.cfg, frames, 3, 0, turn) != bank_key(model.cfg, frames, 3, 0)
    assert bank_key(model.cfg, frames, 1, 0, turn) == bank_key(model.cfg, frames, 1, 0)
    args = (model, frames, 3, 0, torch.float32)
    plain, turned = (
        compute_bank(*args, progress=False),
        compute_bank(*args, progress=False, view_rotation=turn),
    )
    assert plain.view_rotations is None
    R = turned.view_rotations.reshape(4, 3, 3, 3).numpy()
    assert np.array_equal(R[:, 0], np.tile(np.eye(3), (4, 1, 1)))  # copy 0: the test view
    assert not np.allclose(R[:, 1:], np.eye(3)) and bool(is_rotation_matrix(R).all())
    crop = 64 / round(64 * 256 / 224)  # the tiny preset's 64-px crop of a 73-px resize
    assert all(fits(f.intrinsics, R[i, c], crop) for i, f in enumerate(frames) for c in (1, 2))
    # the test-time views are untouched; the turned copies' features differ from the plain ones
    rows0 = torch.arange(4) * 3
    assert torch.equal(turned.trans[rows0], plain.trans[rows0])
    assert not torch.allclose(turned.trans[rows0 + 1], plain.trans[rows0 + 1])
    poses = torch.as_tensor(np.stack([f.world_from_cam for f in frames]))
    view = turned.view_poses(poses).numpy()
    assert np.allclose(view[:, 0], poses.numpy())
    assert np.allclose(view[:, 1, :3, :3], poses.numpy()[:, :3, :3] @ R[:, 1])
    assert np.allclose(view[:, 2, :3, 3], poses.numpy()[:, :3, 3])  # turned about the centre
    # the cache keeps the turns
    cached = cached_bank(
        tmp_path, *args, device="cpu", desc="t", progress=False, view_rotation=turn
    )
    again = cached_bank(tmp_path, *args, device="cpu", desc="t", progress=False, view_rotation=turn)
    assert torch.equal(cached.view_rotations, turned.view_rotations)
    assert torch.equal(again.view_rotations, turned.view_rotations)


def test_a_turned_view_of_an_image_of_another_aspect_is_refused(tiny_scenes_root, tmp_path):
    """A 100x200 image in a scene of an 80x64 camera: its intrinsics scaled per axis gave it
    non-square pixels, silently; a rescaled view (160x128) is taken."""
    import shutil

    import cv2
    import numpy as np

    from relformer_ros.data.format_error import DataFormatError
    from relformer_ros.data.view_rotation import ViewRotationConfig
    from relformer_ros.model.relformer import build_model
    from relformer_ros.training.feature_bank import compute_bank

    root = tmp_path / "scenes"
    shutil.copytree(tiny_scenes_root, root)
    frames = load_frames(DatasetConfig(root=str(root), split="train"))[:2]
    model = build_model(preset("tiny")).eval()
    turn = ViewRotationConfig(max_yaw_deg=8.0, max_pitch_deg=1.0, max_roll_deg=1.0)
    bigger = cv2.resize(cv2.imread(str(frames[1].image_path)), (160, 128))
    cv2.imwrite(str(frames[1].image_path), bigger)
    compute_bank(model, frames, 2, 0, torch.float32, progress=False, view_rotation=turn)
    cv2.imwrite(str(frames[1].image_path), np.zeros((200, 100, 3), np.uint8))
    with pytest.raises(DataFormatError, match="100x200 is not the camera's 80x64 view rescaled"):
        compute_bank(model, frames, 2, 0, torch.float32, progress=False, view_rotation=turn)


def test_banks_concatenate_in_order_and_a_plain_part_gets_identity_turns():
    def bank(n, fill, turned):
        turns = torch.full((n * 2, 3, 3), fill, dtype=torch.float64) if turned else None
        return FeatureBank(
            copies=2,
            trans=torch.full((n * 2, 4, 2, 2), fill),
            rot=torch.full((n * 2, 3, 2, 2), fill),
            global_desc=torch.full((n * 2, 5), fill),
            view_rotations=turns,
        )

    both = FeatureBank.cat([bank(2, 1.0, turned=True), bank(1, 2.0, turned=False)])
    assert both.num_images == 3 and both.match is None
    assert torch.equal(both.trans[:, 0, 0, 0], torch.tensor([1.0, 1.0, 1.0, 1.0, 2.0, 2.0]))
    assert torch.equal(both.view_rotations[4:], torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    assert FeatureBank.cat([bank(1, 0.0, False), bank(1, 0.0, False)]).view_rotations is None
    one_copy = FeatureBank(copies=1, trans=None, rot=None, global_desc=torch.zeros(1, 5))
    with pytest.raises(ValueError, match="different copies"):
        FeatureBank.cat([bank(1, 0.0, False), one_copy])
    with pytest.raises(ValueError, match="some banks store trans"):
        FeatureBank.cat([bank(1, 0.0, False), dataclasses.replace(bank(1, 0.0, False), trans=None)])


def _fixed_frames():
    """Three frames at fixed (absent) paths and poses: keys that depend on nothing local."""
    import pathlib

    import numpy as np

    from relformer_ros.data.frame import PosedFrame

    root = pathlib.Path("/nonexistent/relformer-key-test/scene")
    frames = []
    for i in range(3):
        T = np.eye(4)
        T[0, 3] = 0.5 * i
        image = root / "seq-01" / f"frame-{i:06d}.color.png"
        frames.append(PosedFrame(image, T, "scene", "seq-01", root))
    return frames


# Keys of the two shipped recipes (the base and the shipped model's) on ``_fixed_frames``, as
# computed before ``crop_shift`` existed: a changed value here means every cache of these runs
# would be recomputed. Update only with a BANK_VERSION bump (or a deliberate key change).
_SHIPPED_KEYS = {"default.yaml": "c66b5a5d71234866", "turned.yaml": "cbb52de8677b9b4c"}


@pytest.mark.parametrize("name", sorted(_SHIPPED_KEYS))
def test_the_default_crop_keeps_the_keys_of_existing_caches(name):
    import pathlib

    from relformer_ros.training.config import load_train_config

    path = pathlib.Path(__file__).parents[2] / "config" / "train" / name
    cfg = load_train_config(path)
    assert cfg.crop_shift == 0
    frames = _fixed_frames()
    args = (cfg.model, frames, cfg.feature_copies, cfg.seed, cfg.view_rotation)
    assert bank_key(*args) == bank_key(*args, cfg.crop_shift) == _SHIPPED_KEYS[name]


def test_a_crop_shift_other_than_the_default_gets_its_own_cache():
    from relformer_ros.model.input_transform import DEFAULT_CROP_SHIFT

    default = {f.name: f.default for f in dataclasses.fields(TrainConfig)}["crop_shift"]
    assert DEFAULT_CROP_SHIFT == 0 and default == DEFAULT_CROP_SHIFT
    cfg, frames = preset("tiny"), _fixed_frames()
    centred = bank_key(cfg, frames, 2, 0)
    assert bank_key(cfg, frames, 2, 0, crop_shift=0) == centred
    keys = {bank_key(cfg, frames, 2, 0, crop_shift=s) for s in (None, 4, 8)}
    assert len(keys) == 3 and centred not in keys
    # one copy is the test-time view only: no crop to shift, the cache is shared
    assert bank_key(cfg, frames, 1, 0, crop_shift=None) == bank_key(cfg, frames, 1, 0)


def test_crop_shift_reaches_the_train_time_views(tiny_scenes_root):
    from relformer_ros.model.input_transform import transform_config
    from relformer_ros.model.relformer import build_model
    from relformer_ros.training.feature_bank import compute_bank

    assert transform_config(preset("tiny")).max_shift == 0
    assert transform_config(preset("tiny"), max_shift=None).max_shift is None
    frames = load_frames(DatasetConfig(root=str(tiny_scenes_root), split="train"))[:3]
    torch.manual_seed(0)
    model = build_model(preset("tiny")).eval()
    args = (model, frames, 2, 0, torch.float32)
    centred = compute_bank(*args, progress=False)
    assert torch.equal(compute_bank(*args, progress=False, crop_shift=0).trans, centred.trans)
    paper = compute_bank(*args, progress=False, crop_shift=None)  # the paper's random crop
    test_rows = torch.arange(3) * 2
    assert torch.equal(paper.trans[test_rows], centred.trans[test_rows])
    assert not torch.allclose(paper.trans[test_rows + 1], centred.trans[test_rows + 1])


def test_train_config_reads_crop_shift_from_yaml(tmp_path):
    from relformer_ros.config import ConfigError
    from relformer_ros.training.config import load_train_config

    path = tmp_path / "train.yaml"
    frozen = "model: {backbone: {freeze: true}}\n"
    path.write_text(frozen)
    assert load_train_config(path).crop_shift == 0
    path.write_text(frozen + "crop_shift: null\n")
    assert load_train_config(path).crop_shift is None
    path.write_text(frozen + "crop_shift: 12\n")
    assert load_train_config(path).crop_shift == 12
    path.write_text(frozen + "crop_shift: -1\n")
    with pytest.raises(ConfigError, match="crop_shift must be >= 0"):
        load_train_config(path)
    path.write_text(frozen + "crop_shift: 1.5\n")
    with pytest.raises(ConfigError, match="crop_shift"):
        load_train_config(path)
