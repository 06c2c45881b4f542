"""A real learning signal: the transformer variant learns relative poses of rendered views.

Views: a pinhole camera inside a textured box room (ray cast in numpy, exact poses; walls at
different depths give parallax, so rotation and translation are separable). Frozen pretrained
Lite0 backbone at 96×96, features computed once per image; only the two branches train, on
random pairs of training images. Validation pairs use images never seen in training.
"""

import cv2
import numpy as np
import pytest
import torch

from relformer_ros.config import from_dict
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.geometry.poses import make_pose, relative_pose
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.model import ModelConfig, PoseLoss, build_model

SIZE = 96
ROOM_HALF = np.array([1.5, 1.2, 2.5])  # x, y, z half extents; the camera looks along +z
MEAN, STD = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])


def _texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    img = cv2.resize(rng.integers(0, 256, (16, 16, 3), dtype=np.uint8), (size, size))
    for _ in range(40):
        colour = tuple(int(v) for v in rng.integers(0, 256, 3))
        x, y = (int(v) for v in rng.integers(0, size, 2))
        r = int(rng.integers(4, size // 6))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, colour, -1)
        else:
            cv2.rectangle(img, (x, y), (x + r, y + r), colour, -1)
    return img


def render(world_from_cam: np.ndarray, textures: list[np.ndarray], size: int = SIZE) -> np.ndarray:
    """(size, size, 3) float RGB in [0, 1] seen by an optical-frame camera (x right, y down)."""
    f = 0.5 * size / np.tan(np.deg2rad(30.0))  # 60° field of view
    v, u = np.mgrid[0:size, 0:size] + 0.5
    rays = np.stack([(u - size / 2) / f, (v - size / 2) / f, np.ones_like(u)], -1)
    rays = rays @ world_from_cam[:3, :3].T
    origin = world_from_cam[:3, 3]
    depth = np.full((size, size), np.inf)
    image = np.zeros((size, size, 3), np.float32)
    faces = [(axis, sign) for axis in range(3) for sign in (-1, 1)]
    for (axis, sign), tex in zip(faces, textures, strict=True):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (sign * ROOM_HALF[axis] - origin[axis]) / rays[..., axis]
        t = np.where(t > 0, t, np.inf)
        hit = np.nan_to_num(origin + t[..., None] * rays, posinf=0.0, neginf=0.0)
        a, b = (k for k in range(3) if k != axis)
        scale = (tex.shape[0] - 1) / 2
        map_u = ((hit[..., a] / ROOM_HALF[a] + 1) * scale).astype(np.float32)
        map_v = ((hit[..., b] / ROOM_HALF[b] + 1) * scale).astype(np.float32)
        colour = cv2.remap(tex, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        nearer = t < depth
        depth[nearer] = t[nearer]
        image[nearer] = colour[nearer] / 255.0
    return image


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 4) world_from_cam: ±15° about each axis, ±0.4 m around the room centre."""
    R = axis_angle_to_matrix(np.deg2rad(rng.uniform(-15, 15, (n, 3))))
    return make_pose(R, rng.uniform(-0.4, 0.4, (n, 3)))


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


@pytest.mark.slow
def test_training_beats_the_identity_prediction_on_held_out_pairs():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    n_train, n_val, steps, batch = 384, 48, 500, 64
    textures = [_texture(rng) for _ in range(6)]
    poses = random_poses(rng, n_train + n_val)
    images = np.stack([render(p, textures) for p in poses])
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
    # Reached about 0.45x both on this machine; identity is ~18° and ~0.5 m.
    assert rot_err < 0.7 * rot_identity
    assert pos_err < 0.75 * pos_identity
