"""A real learning signal: the transformer variant learns relative poses of rendered views.

Views come from the project's own renderer (`relformer_ros.data.synthetic`): a procedural room
(textured walls, furniture, posters, lights), seen from random poses around its most open
point, ±15° about each camera axis and ±0.4 m, with exact poses. Frozen pretrained Lite0
backbone at 96×96, features computed once per image; only the two branches train, on random
pairs of training images. Validation pairs use images never seen in training.
"""

import numpy as np
import pytest
import torch

from relformer_ros.config import from_dict
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import generate_scene
from relformer_ros.data.synthetic.trajectory import look_at
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.geometry.poses import make_pose, relative_pose
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.model import ModelConfig, PoseLoss, build_model

SIZE = 96
SCENE_SEED = 0
MEAN, STD = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])

CFG = {
    "preset": "learning-test",
    "input_size": [SIZE, SIZE],
    "backbone": {"pretrained": True, "freeze": True},
    "trans": {
        "endpoint": "reduction_4",
        "transformer": {"d_model": 64, "layers": 1, "heads": 4, "ff": 128, "dropout": 0.0},
    },
    "rot": {
        "endpoint": "reduction_3",
        "pool": 2,
        "transformer": {"d_model": 64, "layers": 1, "heads": 4, "ff": 128, "dropout": 0.0},
    },
}


def open_viewpoint(scene) -> tuple[np.ndarray, float]:
    """The grid point at 1.5 m height farthest from every surface, looking at the far wall."""
    lo, hi = scene.room_lo, scene.room_hi
    xs, ys = (np.linspace(lo[i] + 0.5, hi[i] - 0.5, 25) for i in range(2))
    grid = np.stack(np.meshgrid(xs, ys, [1.5]), -1).reshape(-1, 3)
    clearance = scene.clearance(grid)
    centre = grid[np.argmax(clearance)]
    forward = np.array([1.0 if hi[0] - centre[0] > centre[0] - lo[0] else -1.0, 0.0, 0.0])
    return look_at(centre, forward), float(clearance.max())


def random_poses(base: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 4) world_from_cam: ``base`` turned ±15° about each camera axis, moved ±0.4 m."""
    R = axis_angle_to_matrix(np.deg2rad(rng.uniform(-15, 15, (n, 3))))
    return base @ make_pose(R, rng.uniform(-0.4, 0.4, (n, 3)))


@pytest.mark.slow
def test_training_beats_the_identity_prediction_on_held_out_pairs():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    n_train, n_val, steps, batch = 320, 48, 400, 64
    scene = generate_scene(SCENE_SEED)
    base, clearance = open_viewpoint(scene)
    # Every camera centre stays inside free space: at most 0.4·√3 m from the viewpoint.
    assert clearance > 0.4 * np.sqrt(3) + 0.1
    f = 0.5 * SIZE / np.tan(np.deg2rad(30.0))  # 60° field of view
    renderer = Renderer(scene, Intrinsics(SIZE, SIZE, f, f, SIZE / 2, SIZE / 2), noise_std=1.0)
    poses = random_poses(base, rng, n_train + n_val)
    images = np.stack([renderer.render(p, rng)[0] for p in poses]).astype(np.float32) / 255.0
    x = torch.from_numpy(((images - MEAN) / STD).transpose(0, 3, 1, 2)).float()

    model = build_model(from_dict(ModelConfig, CFG))
    with torch.no_grad():
        feats = model.eval().extract(x)
    model.train()  # the frozen backbone stays in eval mode
    poses_t = torch.from_numpy(poses).float()
    frame = model.cfg.translation_frame
    loss_fn = PoseLoss(model.cfg.rotation_repr)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam([*trainable, *loss_fn.parameters()], lr=1e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(steps):
        ref, query = torch.randint(0, n_train, (2, batch), generator=g)
        R_gt, t_gt = relative_pose(poses_t[ref], poses_t[query], frame=frame)
        out = model.relative_pose(feats.take(query), feats.take(ref))
        loss = loss_fn(out, t_gt, R_gt)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    ref = torch.arange(n_train, n_train + n_val)
    query = torch.roll(ref, 1)
    R_gt, t_gt = relative_pose(poses_t[ref], poses_t[query], frame=frame)
    model.eval()
    with torch.no_grad():
        out = model.relative_pose(feats.take(query), feats.take(ref))
    rot_err = rotation_error_deg(out["R"], R_gt).median().item()
    pos_err = position_error(out["t"], t_gt).median().item()
    rot_identity = rotation_error_deg(torch.eye(3).expand_as(R_gt), R_gt).median().item()
    pos_identity = position_error(torch.zeros_like(t_gt), t_gt).median().item()
    print(
        f"median rot {rot_err:.2f}° vs identity {rot_identity:.2f}°, "
        f"pos {pos_err:.3f} m vs zero motion {pos_identity:.3f} m"
    )
    # Measured here: identity 20.29° / 0.457 m, trained 5.47° / 0.281 m (0.27x and 0.61x).
    assert rot_err < 0.7 * rot_identity
    assert pos_err < 0.75 * pos_identity
