"""PoseLoss equals the paper's L_p on known values; targets per rotation representation."""

import math

import pytest
import torch

from relformer_ros.config import ConfigError
from relformer_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_quat
from relformer_ros.model.losses import LossConfig, PoseLoss, build_loss
from relformer_ros.model.rotation_params import matrix_to_params

R_GT = torch.eye(3).expand(2, 3, 3)


def pred(t, p):
    return {"t": torch.tensor(t), "rot_params": torch.tensor(p)}


def test_learned_loss_equals_the_formula_on_known_values():
    loss = PoseLoss("6d")  # s_x = 0, s_q = -3
    t_gt = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    out = loss(
        pred([[1.0, -1.0, 0.5], [1.0, 2.0, 3.0]], [[1.0, 0, 0, 0, 1, 0], [1.5, 0, 0, 0, 1, -0.5]]),
        t_gt,
        R_GT,
    )
    l_x = (2.5 + 0.0) / 2  # per-pair L1 norms, batch mean
    l_q = (0.0 + 1.0) / 2
    expected = l_x * math.exp(-0.0) + 0.0 + l_q * math.exp(3.0) - 3.0
    assert out["loss_t"].item() == pytest.approx(l_x)
    assert out["loss_rot"].item() == pytest.approx(l_q)
    assert out["loss"].item() == pytest.approx(expected, rel=1e-6)


def test_learned_weights_are_trainable_and_get_the_right_gradient():
    loss = PoseLoss("6d", s_x=0.5, s_q=-1.0)
    assert {p.requires_grad for p in loss.parameters()} == {True}
    out = loss(pred([[1.0, 0.0, 0.0]], [[1.0, 0, 0, 0, 1, 0]]), torch.zeros(1, 3), R_GT[:1])
    out["loss"].backward()
    assert loss.s_x.grad.item() == pytest.approx(1.0 - 1.0 * math.exp(-0.5))  # d/ds L e^-s + s
    assert loss.s_q.grad.item() == pytest.approx(1.0)  # L_rot = 0


def test_fixed_weight_mode():
    loss = build_loss(LossConfig(learned=False, beta=10.0), "9d")
    assert not any(p.requires_grad for p in loss.parameters())
    eye = torch.eye(3).reshape(1, 9)
    out = loss({"t": torch.ones(1, 3), "rot_params": eye + 0.1}, torch.zeros(1, 3), R_GT[:1])
    assert out["loss"].item() == pytest.approx(3.0 + 10.0 * 0.9)


@pytest.mark.parametrize("repr", ["quat", "6d", "9d"])
def test_exact_prediction_has_zero_rotation_loss(repr):
    R = axis_angle_to_matrix(torch.randn(4, 3, generator=torch.Generator().manual_seed(0)))
    p = matrix_to_params(R, repr)
    out = PoseLoss(repr)({"t": torch.zeros(4, 3), "rot_params": p}, torch.zeros(4, 3), R)
    assert out["loss_rot"].item() == pytest.approx(0.0, abs=1e-6)


def test_quaternion_targets_are_sign_canonical_and_the_loss_sign_invariant():
    R = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 3.0], [0.3, -0.2, 0.1]]))
    q = matrix_to_params(R, "quat")
    assert torch.equal(q, matrix_to_quat(R)) and bool((q[:, 0] >= 0).all())
    loss = PoseLoss("quat")
    same = loss({"t": torch.zeros(2, 3), "rot_params": q}, torch.zeros(2, 3), R)
    flipped = loss({"t": torch.zeros(2, 3), "rot_params": -q}, torch.zeros(2, 3), R)
    assert flipped["loss_rot"].item() == pytest.approx(same["loss_rot"].item(), abs=1e-6)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="shapes"):
        PoseLoss("6d")(pred([[0.0, 0, 0]], [[1.0, 0, 0, 0, 1, 0]]), torch.zeros(2, 3), R_GT)


def test_the_direction_term_is_one_minus_cosine_over_long_enough_pairs():
    t_gt = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.01], [0.0, 2.0, 0.0]])
    # pair 0 at 90° (1 - cos = 1), pair 1 too short to count, pair 2 aligned but short (0)
    p = pred([[0.0, 0.3, 0.0], [0.0, 0.0, -5.0], [0.0, 0.1, 0.0]], [[1.0, 0, 0, 0, 1, 0]] * 3)
    R = torch.eye(3).expand(3, 3, 3)
    plain = PoseLoss("6d")(p, t_gt, R)
    weighted = build_loss(LossConfig(direction_weight=2.0, direction_min_m=0.05), "6d")(p, t_gt, R)
    assert plain["loss_dir"].item() == pytest.approx(0.5)  # (1 + 0) / 2 pairs counted
    assert weighted["loss"].item() == pytest.approx(plain["loss"].item() + 2.0 * 0.5)
    # the term's own gradient (weighted minus plain) turns a short prediction towards +x
    grads = []
    for w in (0.0, 1.0):
        t = torch.tensor([[0.0, 0.01, 0.0]], requires_grad=True)
        out = build_loss(LossConfig(learned=False, direction_weight=w), "6d")(
            {"t": t, "rot_params": torch.tensor([[1.0, 0, 0, 0, 1, 0]])}, t_gt[:1], R[:1]
        )
        out["loss"].backward()
        grads.append(t.grad[0].clone())
    own = grads[1] - grads[0]
    assert own[0].item() < -1.0  # -d(cos)/dx = -1/|t| = -100 here: the length does not damp it
    # no pair long enough: the term is 0 and does not break the graph
    none = PoseLoss("6d", direction_weight=1.0)(p, t_gt * 0.0, R)
    assert none["loss_dir"].item() == 0.0 and torch.isfinite(none["loss"])


@pytest.mark.parametrize("field", ["direction_weight", "direction_min_m"])
def test_direction_settings_must_be_non_negative(field):
    with pytest.raises(ConfigError, match=f"loss.{field} must be >= 0"):
        LossConfig(**{field: -1.0})
