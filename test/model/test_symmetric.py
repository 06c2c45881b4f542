"""Symmetric inference: the swapped pair's inverse, and the combination of both orders."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relformer_ros.geometry.poses import make_pose, relative_pose
from relformer_ros.geometry.rotations import quat_to_matrix
from relformer_ros.model.config import preset
from relformer_ros.model.inference import InferenceModel
from relformer_ros.model.relformer import build_model
from relformer_ros.model.symmetric import combine_directions, invert_relative


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    return make_pose(quat_to_matrix(rng.normal(size=(n, 4))), rng.normal(size=(n, 3)))


@pytest.mark.parametrize("frame", ["reference", "world"])
def test_invert_relative_gives_the_pose_of_the_swapped_pair(frame):
    world_from_ref, world_from_query = _poses(20, 0), _poses(20, 1)
    R_qr, t_qr = relative_pose(world_from_query, world_from_ref, frame=frame)  # query_from_ref
    R_rq, t_rq = relative_pose(world_from_ref, world_from_query, frame=frame)  # ref_from_query
    R, t = invert_relative(torch.from_numpy(R_qr), torch.from_numpy(t_qr), frame)
    np.testing.assert_allclose(R.numpy(), R_rq, atol=1e-12)
    np.testing.assert_allclose(t.numpy(), t_rq, atol=1e-12)


def test_invert_relative_rejects_an_unknown_frame():
    with pytest.raises(ValueError, match="unknown translation frame 'camera'"):
        invert_relative(torch.eye(3)[None], torch.zeros(1, 3), "camera")


def _out(R, t):
    return {"R": torch.as_tensor(R), "t": torch.as_tensor(t)}


def test_consistent_directions_combine_to_the_same_pose():
    world_from_ref, world_from_query = _poses(10, 2), _poses(10, 3)
    fwd = _out(*relative_pose(world_from_ref, world_from_query))
    back = _out(*relative_pose(world_from_query, world_from_ref))
    out = combine_directions(fwd, back, "reference")
    np.testing.assert_allclose(out["R"].numpy(), fwd["R"].numpy(), atol=1e-9)
    np.testing.assert_allclose(out["t"].numpy(), fwd["t"].numpy(), atol=1e-9)
    assert out["R_forward"] is fwd["R"] and out["t_forward"] is fwd["t"]


def test_opposite_errors_of_the_two_directions_cancel():
    # forward 6 degrees too far about z, backward (once inverted) 6 degrees short: the truth
    world_from_ref, world_from_query = _poses(1, 4), _poses(1, 5)
    R_true, t_true = relative_pose(world_from_ref, world_from_query)
    c, s = np.cos(np.radians(6)), np.sin(np.radians(6))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    dt = np.array([0.1, 0.0, 0.0])
    fwd = _out(R_true @ Rz, t_true + dt)
    R_b_inv, t_b_inv = R_true @ Rz.T, t_true - dt
    back = _out(
        R_b_inv.transpose(0, 2, 1), -(R_b_inv.transpose(0, 2, 1) @ t_b_inv[..., None])[..., 0]
    )
    out = combine_directions(fwd, back, "reference")
    np.testing.assert_allclose(out["R"].numpy(), R_true, atol=1e-9)
    np.testing.assert_allclose(out["t"].numpy(), t_true, atol=1e-9)


def test_inference_model_symmetric_pass_equals_both_orders_combined():
    torch.manual_seed(0)
    model = build_model(preset("tiny")).eval()
    engine = InferenceModel(model, "fp32")
    x = torch.randn(4, 3, *model.cfg.input_size)
    feats = engine.extract(x, with_global=False)
    query, refs = feats.take(0), feats.take(slice(1, 4))
    with torch.no_grad():
        fwd = model.relative_pose(query, refs)
        back = model.relative_pose(refs, query)
    expect = combine_directions(fwd, back, model.cfg.translation_frame)
    for ref_projected in (None, engine.project_reference(refs)):
        out = engine.symmetric_relative_pose(query, refs, ref_projected)
        assert out["R"].shape == (3, 3, 3) and out["t"].shape == (3, 3)
        torch.testing.assert_close(out["R"], expect["R"], atol=1e-5, rtol=0)
        torch.testing.assert_close(out["t"], expect["t"], atol=1e-5, rtol=0)
    # the two orders really differ for a network that is not antisymmetric
    assert not torch.allclose(expect["R"], fwd["R"], atol=1e-4)


def test_a_translation_shrink_scales_by_how_much_the_two_orders_disagree():
    from relformer_ros.model.calibration import TranslationShrink

    world_from_ref, world_from_query = _poses(2, 6), _poses(2, 7)
    R_true, t_true = relative_pose(world_from_ref, world_from_query)
    fwd = _out(R_true, t_true + np.array([[0.0, 0, 0], [0.3, 0, 0]]))
    R_inv = R_true.transpose(0, 2, 1)
    t_b = t_true - np.array([[0.0, 0, 0], [0.3, 0, 0]])  # the backward pass, once inverted
    back = _out(R_inv, -(R_inv @ t_b[..., None])[..., 0])
    plain = combine_directions(fwd, back, "reference")
    np.testing.assert_allclose(plain["disagreement"].numpy(), [0.0, 0.6], atol=1e-9)
    shrunk = combine_directions(fwd, back, "reference", TranslationShrink(0.8, 0.6))
    # agreeing orders keep `scale` of the mean translation, disagreeing by d0 half of that
    np.testing.assert_allclose(shrunk["t"].numpy(), plain["t"].numpy() * [[0.8], [0.4]])
    np.testing.assert_allclose(shrunk["R"].numpy(), plain["R"].numpy())
    flat = combine_directions(fwd, back, "reference", TranslationShrink(0.5, None))
    np.testing.assert_allclose(flat["t"].numpy(), 0.5 * plain["t"].numpy())


def test_an_invalid_translation_shrink_is_refused():
    from relformer_ros.model.calibration import TranslationShrink

    for scale, d0, match in ((float("nan"), None, "finite"), (-0.1, None, r"\[0, 2\]"),
                             (1.0, 0.0, "positive"), (1.0, float("inf"), "positive")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            TranslationShrink(scale, d0)
