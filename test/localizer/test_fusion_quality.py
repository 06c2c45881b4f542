"""Fusion quality with the shipped default model on freshly rendered synthetic rooms: fusing
k = 3 anchors beats the best single anchor, and ray intersection beats composition when the
anchors surround the query.

The rooms (never used in training, validation or selection) are seen by the benchmark camera
(320×240, 10 Hz) along two independent sequences: anchors from the first, queries from the
second. They were chosen by ground truth alone (poses and depth overlap, never model outputs).
Room ``SEED``: 30 of its 50 query frames have >= 3 mapping frames within 1 m and 30°, and 8
query frames 1.2 s apart leave room for a ring of anchors around them (the ring test). The
fusion comparison also runs in ``MORE_SEEDS``, added on 2026-12-15 because 30 queries of one
room gave opposite verdicts for two models whose verdicts over 213 queries in 16 other rooms
agreed; they are the first four seeds from 7000 with >= 20 such queries, picked by that rule
before any model ran on them.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest
from scene_overlap import depth_overlap

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.synthetic.generate import RenderConfig, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import Scene, generate_scene
from relformer_ros.data.synthetic.trajectory import look_at
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.geometry.rotations import matrix_to_axis_angle
from relformer_ros.localizer.fusion import FusionConfig
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.weights import default_model_path

ROOT = pathlib.Path(__file__).resolve().parents[2]

SEED = 6226
MORE_SEEDS = (7005, 7006, 7018, 7019)
FRAMES = 300  # per sequence, 30 s at 10 Hz; only the frames used are rendered
ANCHOR_EVERY, QUERY_EVERY = 6, 6  # 50 anchors; 50 query candidates
# A query "has overlapping anchors" when >= 3 mapping frames are this close (ground truth).
NEAR_M, NEAR_DEG, NEAR_COUNT = 1.0, 30.0, 3
# Surrounding anchors: front, back, left and right of the query at this distance, all looking
# at the point the query looks at (its centre-pixel depth), each seeing >= MIN_OVERLAP of it.
RING_M, CLEARANCE_M, MIN_TARGET_M, MIN_OVERLAP = 0.5, 0.3, 1.5, 0.3
RINGS, RING_EVERY = 8, 12  # query frames 1.2 s apart


@dataclasses.dataclass(frozen=True)
class Room:
    seed: int
    cfg: RenderConfig
    renderer: Renderer
    scene: Scene
    sequences: list[np.ndarray]  # per sequence (F, 4, 4) world_from_cam

    def frame(self, s: int, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) of frame ``i`` of sequence ``s`` (0-based), as ``render_scene`` draws it."""
        rng = np.random.default_rng([self.seed, s + 1, i])
        return self.renderer.render(self.sequences[s][i], rng)

    def view(self, world_from_cam: np.ndarray, key: int) -> tuple[np.ndarray, np.ndarray]:
        return self.renderer.render(world_from_cam, np.random.default_rng([self.seed, 99, key]))


def _pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (m) and angles (deg) between poses a (N, 4, 4) and b (4, 4)."""
    dist = np.linalg.norm(a[:, :3, 3] - b[:3, 3], axis=1)
    angle = np.asarray(rotation_error_deg(a[:, :3, :3], np.broadcast_to(b[:3, :3], (len(a), 3, 3))))
    return dist, angle


def _errors(pose: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    return (
        float(position_error(pose[:3, 3], gt[:3, 3])),
        float(rotation_error_deg(pose[:3, :3], gt[:3, :3])),
    )


def _mahalanobis(pose: np.ndarray, covariance: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Squared Mahalanobis distances of the true pose from the reported one, in position and
    in rotation (small angles about the map axes, the covariance's convention)."""
    dp = gt[:3, 3] - pose[:3, 3]
    dr = np.asarray(matrix_to_axis_angle(gt[:3, :3] @ pose[:3, :3].T), dtype=np.float64)
    return (
        float(dp @ np.linalg.solve(covariance[:3, :3], dp)),
        float(dr @ np.linalg.solve(covariance[3:, 3:], dr)),
    )


def _render_room(seed: int) -> Room:
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    # the room as chosen (independent sequences; the benchmark's query passes now revisit)
    data.update(num_sequences=2, frames_per_sequence=FRAMES, test_sequences=1, revisit="none")
    cfg = from_dict(RenderConfig, data)
    scene = generate_scene(seed, cfg.scene)
    renderer = Renderer(scene, cfg.intrinsics(), noise_std=cfg.noise_std)
    return Room(seed, cfg, renderer, scene, sequence_poses(scene, cfg, seed))


RELFORMER_ONLY = GeometryConfig(mode="relformer")


@pytest.fixture(scope="module")
def room() -> Room:
    return _render_room(SEED)


@pytest.fixture(scope="module")
def shipped() -> Localizer:
    # this file measures Relformer's fusion: the geometric stage is off
    return Localizer.from_checkpoint(
        default_model_path(), LocalizerConfig(top_k=3, threads=1, geometry=RELFORMER_ONLY)
    )


def _fuse_in_room(room: Room, shipped: Localizer) -> tuple[list, list, list, list]:
    """(fused errors, top-1 errors, Mahalanobis distances, refusal reasons) of one room."""
    K = room.cfg.intrinsics()
    shipped.cfg = dataclasses.replace(shipped.cfg, top_k=3, fusion=FusionConfig())
    shipped.clear_anchors()
    anchor_rows = range(0, FRAMES, ANCHOR_EVERY)
    for i in anchor_rows:
        shipped.add_anchor(room.frame(0, i)[0], room.sequences[0][i], intrinsics=K)
    anchor_poses = room.sequences[0][list(anchor_rows)]
    fused, top1, mahalanobis, refused = [], [], [], []
    for i in range(0, FRAMES, QUERY_EVERY):
        gt = room.sequences[1][i]
        dist, angle = _pose_distance(anchor_poses, gt)
        if np.sum((dist <= NEAR_M) & (angle <= NEAR_DEG)) < NEAR_COUNT:
            continue
        r = shipped.localize(room.frame(1, i)[0], K)
        if not r.localized:
            refused.append(r.reason)
            continue
        assert len(r.anchor_ids) == 3
        fused.append(_errors(r.world_from_cam, gt))
        mahalanobis.append(_mahalanobis(r.world_from_cam, r.covariance, gt))
        # candidates are in retrieval order: row 0 is the most similar anchor's
        top1.append(_errors(r.candidates[0], gt))
    return fused, top1, mahalanobis, refused


@pytest.fixture(scope="module")
def top3_vs_top1(room: Room, shipped: Localizer) -> dict[str, np.ndarray]:
    """Errors (position m, rotation deg) of the fused k = 3 pose and of the top-1 anchor's
    candidate for every query with overlapping anchors, over all fusion rooms."""
    fused, top1, mahalanobis, refused = [], [], [], []
    for r in (room, *(_render_room(seed) for seed in MORE_SEEDS)):
        f, t, m, no = _fuse_in_room(r, shipped)
        fa, ta = np.array(f).reshape(-1, 2), np.array(t).reshape(-1, 2)
        print(
            f"\nroom {r.seed}: {len(f)} queries fused ({len(no)} refused); median fused k=3 "
            f"{np.median(fa[:, 0]):.3f} m / {np.median(fa[:, 1]):.2f}°, top-1 anchor "
            f"{np.median(ta[:, 0]):.3f} m / {np.median(ta[:, 1]):.2f}°"
        )
        assert len(f) >= 10 and len(f) >= 2 * len(no), (r.seed, no)
        fused += f
        top1 += t
        mahalanobis += m
        refused += no
    fused_a, top1_a = np.array(fused), np.array(top1)
    print(
        f"all rooms: {len(fused)} queries fused ({len(refused)} refused); median fused k=3 "
        f"{np.median(fused_a[:, 0]):.3f} m / {np.median(fused_a[:, 1]):.2f}°, top-1 anchor "
        f"{np.median(top1_a[:, 0]):.3f} m / {np.median(top1_a[:, 1]):.2f}°"
    )
    return {"fused": fused_a, "top1": top1_a, "mahalanobis": np.array(mahalanobis)}


FUSION_XFAIL = (
    "shipped model d819dc1f2a6c (symmetric, calibrated translation shrink, robust-mean fusion): "
    "over the 5 rooms' 120 fused queries the k = 3 pose measured 0.573 m / 10.88° against the "
    "top-1 anchor's candidate 0.528 m / 10.64° (without the shrink 0.542 m / 10.54° vs 0.509 m / "
    "10.53°; the previous model a4f0646e4bef: 0.559 m / 11.96° vs 0.587 m / 12.18°); "
    "in 8 rooms whose query pass revisits the mapping passes (the demo's geometry) this model's "
    "unshrunk fused pose beat top-1 (0.384 m vs 0.390 m, 6.62° both; docs/results.md)"
)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=FUSION_XFAIL)
def test_fusing_three_anchors_beats_the_best_anchor_in_position(top3_vs_top1):
    fused, top1 = top3_vs_top1["fused"][:, 0], top3_vs_top1["top1"][:, 0]
    assert np.median(fused) < np.median(top1)


@pytest.mark.slow
# not strict: 0.01° apart, a CPU without bf16 (fp32 branches) may land on either side
@pytest.mark.xfail(strict=False, reason=FUSION_XFAIL)
def test_fusing_three_anchors_beats_the_best_anchor_in_rotation(top3_vs_top1):
    fused, top1 = top3_vs_top1["fused"][:, 1], top3_vs_top1["top1"][:, 1]
    assert np.median(fused) < np.median(top1)


CHI2_3DOF_95 = 7.815  # 95 % of a 3-D Gaussian lies within this squared Mahalanobis distance


@pytest.mark.slow
def test_the_reported_covariance_contains_the_true_pose_on_most_frames(top3_vs_top1, shipped):
    """Honest covariance (from the model's calibration in the checkpoint + candidate spread):
    the true pose lies inside the reported 95 % ellipsoid on at least 80 % of the frames, in
    position and in rotation, so a filter fed with it is not over-confident."""
    assert shipped.calibration is not None, "the shipped model carries its calibration"
    d2 = top3_vs_top1["mahalanobis"]
    inside = np.mean(d2 <= CHI2_3DOF_95, axis=0)
    print(f"\ninside the 95 % ellipsoid: position {inside[0]:.0%}, rotation {inside[1]:.0%}")
    assert inside[0] >= 0.8 and inside[1] >= 0.8


def _surrounding_anchors(room: Room, i: int) -> tuple[np.ndarray, list] | None:
    """Query frame ``i`` of sequence 2 and four anchor poses around it (front, back, left,
    right at ``RING_M``) looking at its centre-pixel point, or None when the ground truth says
    the ring does not fit (an anchor too close to a surface, the point too near, or too little
    overlap)."""
    query = room.sequences[1][i]
    rgb, depth = room.frame(1, i)
    h, w = depth.shape
    d = float(depth[h // 2, w // 2])
    if d < MIN_TARGET_M:
        return None
    forward = query[:3, 2]
    target = query[:3, 3] + d * forward
    ahead = np.array([forward[0], forward[1], 0.0])
    ahead /= np.linalg.norm(ahead)
    left = np.array([-ahead[1], ahead[0], 0.0])
    positions = query[:3, 3] + RING_M * np.stack([ahead, -ahead, left, -left])
    if np.any(room.scene.clearance(positions) < CLEARANCE_M):
        return None
    K = room.cfg.intrinsics()
    anchors = []
    for j, p in enumerate(positions):
        pose = look_at(p, target - p)
        a_rgb, a_depth = room.view(pose, 10 * i + j)
        if depth_overlap(depth, K, query, a_depth, K, pose) < MIN_OVERLAP:
            return None
        anchors.append((a_rgb, pose))
    return rgb, anchors


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="shipped model d819dc1f2a6c (symmetric, calibrated translation shrink): median "
    "position error with ray intersection 0.338 m vs composition 0.127 m over 8 surrounded "
    "queries (rays better in 1/8; without the shrink 0.346 vs 0.125 m; the previous model "
    "a4f0646e4bef: 0.353 vs 0.133 m); rays need the predicted translation "
    "directions, which are far off (a median 65° on unseen pairs, docs/results.md)",
)
def test_ray_intersection_beats_composition_when_anchors_surround_the_query(room, shipped):
    """Both position methods fuse the same four predictions (the robust rotation is shared);
    every frame is fused (min_inlier_fraction 0, any ray conditioning): this compares
    positions, not refusals."""
    K = room.cfg.intrinsics()
    errors: dict[str, list[float]] = {"mean": [], "rays": []}
    chosen = []
    for i in range(0, FRAMES, RING_EVERY):
        ring = _surrounding_anchors(room, i)
        if ring is None:
            continue
        rgb, anchors = ring
        shipped.clear_anchors()
        for a_rgb, pose in anchors:
            shipped.add_anchor(a_rgb, pose, intrinsics=K)
        gt = room.sequences[1][i]
        for mode in errors:
            # any conditioning accepted: the comparison is of positions, not of refusals
            fusion = FusionConfig(mode=mode, min_inlier_fraction=0.0, max_ray_condition=1e12)
            shipped.cfg = dataclasses.replace(shipped.cfg, top_k=4, fusion=fusion)
            r = shipped.localize(rgb, K)
            assert r.localized and r.position_method == mode, getattr(r, "reason", "")
            errors[mode].append(_errors(r.world_from_cam, gt)[0])
        chosen.append(i)
        if len(chosen) == RINGS:
            break
    mean, rays = np.array(errors["mean"]), np.array(errors["rays"])
    print(
        f"\nqueries {chosen}: median position error rays {np.median(rays):.3f} m, composition "
        f"{np.median(mean):.3f} m; rays better in {int(np.sum(rays < mean))}/{len(rays)}"
    )
    assert len(chosen) == RINGS
    assert np.median(rays) < np.median(mean)
