"""Turned virtual views: the warp equals rendering the turned camera; the sampler's bounds."""

import pathlib

import numpy as np
import pytest

from relformer_ros.config import ConfigError, from_dict, load_yaml
from relformer_ros.data.synthetic.generate import RenderConfig, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import generate_scene
from relformer_ros.data.view_rotation import (
    ViewRotationConfig,
    crop_corners,
    fits,
    rotate_view,
    sample_view_rotation,
)
from relformer_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

ROOT = pathlib.Path(__file__).resolve().parents[2]
CROP = 224 / 256


@pytest.fixture(scope="module")
def room():
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    data.update(num_sequences=1, frames_per_sequence=20, test_sequences=0, revisit="none")
    cfg = from_dict(RenderConfig, data)
    scene = generate_scene(4242, cfg.scene)
    renderer = Renderer(scene, cfg.intrinsics(), noise_std=0.0)
    return renderer, sequence_poses(scene, cfg, 4242)[0]


def _crop(image, intr):
    (x0, y0), _, (x1, y1), _ = np.round(crop_corners(intr.width, intr.height, CROP)).astype(int)
    return image[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64)


@pytest.mark.parametrize(
    "axis_angle_deg", [(0.0, 8.0, 0.0), (1.0, -5.0, 0.0), (0.0, 0.0, 3.0), (0.8, 6.0, -1.0)]
)
def test_the_warp_is_the_turned_camera_rendered(room, axis_angle_deg):
    renderer, poses = room
    intr = renderer.intrinsics
    world_from_cam = poses[10]
    R = axis_angle_to_matrix(np.radians(axis_angle_deg))
    assert fits(intr, R, CROP)
    image, _ = renderer.render(world_from_cam)
    turned_pose = world_from_cam.copy()
    turned_pose[:3, :3] = world_from_cam[:3, :3] @ R  # world_from_virtual = world_from_cam · R
    truth, _ = renderer.render(turned_pose)
    warped = rotate_view(image, intr, R)
    err = np.abs(_crop(warped, intr) - _crop(truth, intr))
    # the same view up to resampling (texture edges): the untouched image is far further off
    base = np.abs(_crop(image, intr) - _crop(truth, intr))
    assert np.median(err) < 3.0 and err.mean() < 0.35 * base.mean()
    # the opposite turn is clearly worse, so the direction convention is pinned down
    wrong = np.abs(_crop(rotate_view(image, intr, R.T), intr) - _crop(truth, intr))
    assert err.mean() < 0.5 * wrong.mean()


def test_sampled_turns_stay_within_bounds_and_inside_the_image(room):
    renderer, _ = room
    intr = renderer.intrinsics
    cfg = ViewRotationConfig(max_yaw_deg=8.0, max_pitch_deg=2.0, max_roll_deg=2.0)
    rng = np.random.default_rng(0)
    angles = []
    for _ in range(200):
        R = sample_view_rotation(cfg, intr, CROP, rng)
        assert fits(intr, R, CROP)
        angles.append(np.degrees(np.linalg.norm(matrix_to_axis_angle(R))))
    angles = np.array(angles)
    assert angles.max() <= np.sqrt(8.0**2 + 2.0**2 + 2.0**2) + 1e-6
    assert np.median(angles) > 2.0  # turns actually happen
    # a turn larger than the crop margin does not fit; the sampler then falls back to identity
    assert not fits(intr, axis_angle_to_matrix(np.radians([0.0, 20.0, 0.0])), CROP)
    too_far = ViewRotationConfig(max_pitch_deg=40.0, tries=1)
    hits = [sample_view_rotation(too_far, intr, CROP, np.random.default_rng(i)) for i in range(20)]
    assert any(np.array_equal(R, np.eye(3)) for R in hits)
    assert np.array_equal(sample_view_rotation(ViewRotationConfig(), intr, CROP, rng), np.eye(3))


def test_bad_configs_and_images_are_refused(room):
    renderer, _ = room
    with pytest.raises(ConfigError, match="max_yaw_deg"):
        ViewRotationConfig(max_yaw_deg=50.0)
    with pytest.raises(ConfigError, match="tries"):
        ViewRotationConfig(tries=0)
    with pytest.raises(ValueError, match="intrinsics are for"):
        rotate_view(np.zeros((10, 10, 3), np.uint8), renderer.intrinsics, np.eye(3))
