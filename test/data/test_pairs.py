"""Pair mining by descriptor similarity with pose filters, checked against rendered overlap."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
from scene_overlap import depth_overlap
from thumbnails import thumbnail_descriptor

from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.pairs import (
    PairMiningConfig,
    leave_one_scene_out,
    mine_pairs,
    rotation_angle_deg,
)
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import SceneConfig, generate_scene
from relformer_ros.data.synthetic.trajectory import generate_trajectory

UNBOUNDED = PairMiningConfig(max_distance=None, max_angle_deg=None)


def _frame(i: int, x: float, scene: str = "a", seq: str = "seq-01", yaw_deg: float = 0.0,
           pose: np.ndarray | None = None):  # fmt: skip
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[0, 3] = x
    T = T if pose is None else pose
    root = pathlib.Path("/data") / scene
    return PosedFrame(root / seq / f"frame-{i:06d}.color.png", T, scene, seq, root)


def test_nearest_by_cosine_excluding_self_and_other_scenes():
    frames = [_frame(0, 0.0), _frame(1, 0.1), _frame(2, 0.2), _frame(3, 0.0, scene="b")]
    desc = np.array([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [1.0, 0.0]])
    pool = mine_pairs(frames, desc, cfg=PairMiningConfig(num_neighbors=2))
    assert pool.neighbours[0].tolist() == [1, 2]  # most similar first, never itself or scene b
    assert pool.neighbours[3].tolist() == []  # alone in its scene
    assert pool.query_indices.tolist() == [0, 1, 2]
    assert pool.pairs(per_query=1) == [(0, 1), (1, 0), (2, 1)]
    q, r = pool.frame_pairs(per_query=1)[0]
    assert q is frames[0] and r is frames[1]
    # Cosine similarity ignores descriptor scale.
    scaled = mine_pairs(frames, desc * [[3.0], [0.5], [2.0], [1.0]], cfg=PairMiningConfig(2))
    assert [n.tolist() for n in scaled.neighbours] == [n.tolist() for n in pool.neighbours]


def test_pose_bounds_filter_the_pool():
    frames = [
        _frame(0, 0.0),
        _frame(1, 0.5),
        _frame(2, 5.0),
        _frame(3, 0.2, yaw_deg=90),
        _frame(4, 0.01),
    ]
    desc = np.ones((5, 3)) + np.arange(5)[:, None] * 1e-3
    cfg = PairMiningConfig(
        num_neighbors=10, max_distance=1.0, max_angle_deg=30.0, min_distance=0.05
    )
    pool = mine_pairs(frames, desc, cfg=cfg)
    assert sorted(pool.neighbours[0].tolist()) == [1]  # 2 too far, 3 turned, 4 a duplicate
    assert sorted(mine_pairs(frames, desc, cfg=UNBOUNDED).neighbours[0].tolist()) == [1, 2, 3, 4]
    assert rotation_angle_deg(frames[0].world_from_cam, frames[3].world_from_cam) == pytest.approx(
        90
    )


def test_queries_against_a_database_and_sequence_exclusion():
    db = [_frame(0, 0.0, seq="seq-01"), _frame(1, 0.1, seq="seq-02")]
    queries = [_frame(5, 0.05, seq="seq-01")]
    pool = mine_pairs(queries, np.eye(2)[:1], db, np.eye(2), cfg=UNBOUNDED)
    assert pool.neighbours[0].tolist() == [0, 1]  # a query is not in the database: no self
    cross = mine_pairs(
        queries,
        np.eye(2)[:1],
        db,
        np.eye(2),
        cfg=PairMiningConfig(max_distance=None, exclude_same_sequence=True),
    )
    assert cross.neighbours[0].tolist() == [1]
    with pytest.raises(ValueError, match="database_descriptors"):
        mine_pairs(queries, np.eye(2)[:1], db)


def test_callable_descriptors_and_validation():
    frames = [_frame(i, 0.1 * i) for i in range(4)]
    pool = mine_pairs(
        frames, lambda f: np.array([1.0, f.position[0]]), cfg=PairMiningConfig(num_neighbors=1)
    )
    assert pool.neighbours[3].tolist() == [2]
    with pytest.raises(ValueError, match=r"\(N=4, D\)"):
        mine_pairs(frames, np.ones((3, 2)))
    with pytest.raises(ValueError, match="NaN"):
        mine_pairs(frames, np.full((4, 2), np.nan))


def test_sampling_from_the_pool_is_seeded():
    frames = [_frame(i, 0.01 * i) for i in range(10)]
    pool = mine_pairs(
        frames, np.random.default_rng(0).normal(size=(10, 8)), cfg=PairMiningConfig(num_neighbors=5)
    )
    draws = [pool.sample(0, np.random.default_rng(s))[1] for s in range(30)]
    assert {id(f) for f in draws} <= {id(frames[i]) for i in pool.neighbours[0]}
    assert len({id(f) for f in draws}) > 1
    assert (
        pool.sample(0, np.random.default_rng(3))[1] is pool.sample(0, np.random.default_rng(3))[1]
    )


def test_leave_one_scene_out():
    frames = [_frame(0, 0, "chess"), _frame(1, 0, "fire"), _frame(2, 0, "chess")]
    seen, unseen = leave_one_scene_out(frames, "chess")
    assert [f.scene for f in seen] == ["fire"] and len(unseen) == 2
    with pytest.raises(ValueError, match="not among"):
        leave_one_scene_out(frames, "office")


def test_mined_pairs_overlap_in_rendered_scene():
    """Thumbnail descriptors of rendered views mine pairs whose ground-truth overlap (depth
    reprojection through the true poses) is far above that of random pairs."""
    scene = generate_scene(21, SceneConfig(texture_size=64))
    K = Intrinsics.seven_scenes(64, 48)
    renderer = Renderer(scene, K, noise_std=0)
    frames, depths, descs = [], [], []
    for s in range(2):
        poses = generate_trajectory(scene, 400, seed=100 + s)[::8]
        for i, T in enumerate(poses):
            rgb, depth = renderer.render(T)
            frames.append(_frame(i, 0.0, "synth", f"seq-{s + 1:02d}", pose=T))
            depths.append(depth)
            descs.append(thumbnail_descriptor(rgb, (8, 6)))
    cfg = PairMiningConfig(num_neighbors=5, max_distance=2.0, max_angle_deg=45.0)
    pool = mine_pairs(frames, np.stack(descs), cfg=cfg)
    mined = pool.pairs()
    assert len(pool.query_indices) > 0.7 * len(frames)

    def overlap(i: int, j: int) -> float:
        return depth_overlap(
            depths[i], K, frames[i].world_from_cam, depths[j], K, frames[j].world_from_cam, stride=2
        )

    mined_overlap = np.array([overlap(i, j) for i, j in mined])
    rng = np.random.default_rng(0)
    random_pairs = rng.integers(0, len(frames), size=(len(mined), 2))
    random_overlap = np.array([overlap(i, j) for i, j in random_pairs if i != j])
    assert np.mean(mined_overlap > 0.1) > 0.9
    assert np.median(mined_overlap) > 0.4
    assert np.median(mined_overlap) > 2 * np.median(random_overlap)
    # Descriptors alone (no pose bounds) already find overlapping views.
    by_appearance = mine_pairs(
        frames,
        np.stack(descs),
        cfg=PairMiningConfig(num_neighbors=3, max_distance=None, max_angle_deg=None),
    ).pairs()
    assert np.median([overlap(i, j) for i, j in by_appearance]) > 0.3


@pytest.fixture(scope="module")
def revisited_scene(tmp_path_factory, small_render_config):
    """The shared small render config, but a mapping and a revisiting query pass of 20 frames
    13 s apart each: the shared scene's 0.4 s sequences overlap fully within a sequence and
    not at all across, which no descriptor could get wrong."""
    from relformer_ros.data.synthetic.generate import render_scene
    from relformer_ros.data.synthetic.trajectory import TrajectoryConfig

    cfg = dataclasses.replace(
        small_render_config,
        frames_per_sequence=20,
        revisit="test",
        trajectory=TrajectoryConfig(fps=1.5),
    )
    return render_scene(cfg, tmp_path_factory.mktemp("revisit") / "synth-007", 7)


def test_pairs_mined_with_the_feature_bank_descriptor_overlap(revisited_scene):
    """Training mines with ``FeatureBank.descriptors()`` (the pretrained backbone's pooled
    features), not thumbnails: its pairs overlap in ground truth (rendered depth reprojected
    through the true poses), and across passes it finds the views of the same content."""
    import torch

    from relformer_ros.data.image_io import read_depth
    from relformer_ros.data.seven_scenes import read_seven_scenes
    from relformer_ros.model.config import preset
    from relformer_ros.model.relformer import build_model
    from relformer_ros.training.feature_bank import compute_bank

    frames = read_seven_scenes(revisited_scene, "all")
    torch.manual_seed(0)
    model = build_model(preset("tiny"))  # bundled ImageNet Lite0 weights, nothing downloaded
    desc = compute_bank(model, frames, progress=False).descriptors()
    assert desc.shape == (len(frames), 1280) and np.all(np.isfinite(desc))
    depths = [read_depth(f.depth_path) for f in frames]
    K = frames[0].intrinsics

    def overlap(i: int, j: int) -> float:
        a, b = frames[i], frames[j]
        return depth_overlap(depths[i], K, a.world_from_cam, depths[j], K, b.world_from_cam, 2)

    rng = np.random.default_rng(0)
    random_pairs = [(i, j) for i, j in rng.integers(0, len(frames), size=(200, 2)) if i != j]
    random_overlap = np.array([overlap(i, j) for i, j in random_pairs])
    cross = [(i, j) for i, j in random_pairs if frames[i].sequence != frames[j].sequence]
    random_cross = np.array([overlap(i, j) for i, j in cross])

    cfg = PairMiningConfig(num_neighbors=5, max_distance=2.0, max_angle_deg=45.0)
    pool = mine_pairs(frames, desc, cfg=cfg)
    assert len(pool.query_indices) > 0.7 * len(frames)
    mined = np.array([overlap(i, j) for i, j in pool.pairs()])
    assert np.mean(mined > 0.1) > 0.9
    assert np.median(mined) > 0.4 and np.median(mined) > 2 * np.median(random_overlap)
    # The mapping pass's most similar frame to each query-pass frame, by descriptor alone
    across = PairMiningConfig(
        num_neighbors=1, max_distance=None, max_angle_deg=None, exclude_same_sequence=True
    )
    top = np.array([overlap(i, j) for i, j in mine_pairs(frames, desc, cfg=across).pairs()])
    assert np.median(top) > 0.4 and np.median(top) > 2 * np.mean(random_cross)


def test_rotation_angle_is_the_geodesic_rotation_error():
    from scipy.spatial.transform import Rotation

    from relformer_ros.geometry.errors import rotation_error_deg

    rng = np.random.default_rng(0)
    a, b = np.tile(np.eye(4), (5, 1, 1)), np.tile(np.eye(4), (5, 1, 1))
    a[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
    b[:, :3, :3] = Rotation.random(5, random_state=2).as_matrix()
    b[:, :3, 3] = rng.normal(size=(5, 3))  # translations do not matter
    np.testing.assert_array_equal(
        rotation_angle_deg(a, b), rotation_error_deg(a[:, :3, :3], b[:, :3, :3])
    )
    # a tiny turn stays accurate (arccos of the trace loses half its digits there)
    tiny = np.eye(4)
    tiny[:3, :3] = Rotation.from_rotvec([0.0, 1e-7, 0.0]).as_matrix()
    assert rotation_angle_deg(np.eye(4), tiny) == pytest.approx(np.degrees(1e-7), rel=1e-6)


def test_thumbnail_descriptor_reads_frames(rendered_scene):
    from relformer_ros.data.image_io import read_rgb
    from relformer_ros.data.seven_scenes import read_seven_scenes

    frame = read_seven_scenes(rendered_scene, "train")[0]
    d = thumbnail_descriptor(frame)
    assert d.shape == (3 * 16 * 12,) and d.dtype == np.float32
    assert np.linalg.norm(d) == pytest.approx(1.0, rel=1e-5) and abs(d.mean()) < 1e-6
    np.testing.assert_array_equal(d, thumbnail_descriptor(read_rgb(frame.image_path)))
