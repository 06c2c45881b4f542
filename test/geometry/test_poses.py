"""Properties of poses and relative poses: structure, inverse, round trips, frame invariances."""

import numpy as np
import pytest
import torch

from relformer_ros.geometry import (
    apply_relative_pose,
    compose,
    invert,
    make_pose,
    matrix_to_quat,
    pose_from_quat_translation,
    pose_rotation,
    pose_to_quat_translation,
    pose_translation,
    quat_to_matrix,
    relative_pose,
)

FRAMES = ["reference", "world"]


def _poses(rng, n):
    return make_pose(quat_to_matrix(rng.normal(size=(n, 4))), rng.normal(size=(n, 3)))


def _apply(T, p):
    return (T[..., :3, :3] @ p[..., None])[..., 0] + T[..., :3, 3]


def test_make_pose_layout_and_accessors():
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T = make_pose(R, [1.0, 2.0, 3.0])
    expected = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(T, expected)
    np.testing.assert_array_equal(pose_rotation(T), R)
    np.testing.assert_array_equal(pose_translation(T), [1, 2, 3])


def test_make_pose_broadcasts_batch_dims():
    t = np.random.default_rng(0).normal(size=(5, 3))
    T = make_pose(np.eye(3), t)
    assert T.shape == (5, 4, 4)
    np.testing.assert_array_equal(T[:, :3, 3], t)
    np.testing.assert_array_equal(T[:, :3, :3], np.broadcast_to(np.eye(3), (5, 3, 3)))


def test_camera_centre_is_the_translation_of_world_from_cam():
    T = _poses(np.random.default_rng(1), 4)
    np.testing.assert_allclose(_apply(T, np.zeros(3)), T[:, :3, 3], atol=1e-15)


def test_invert_is_the_rigid_inverse():
    T = _poses(np.random.default_rng(2), 20)
    np.testing.assert_allclose(invert(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(
        compose(T, invert(T)), np.broadcast_to(np.eye(4), T.shape), atol=1e-12
    )
    np.testing.assert_allclose(invert(invert(T)), T, atol=1e-12)
    np.testing.assert_array_equal(invert(T)[:, 3], np.broadcast_to([0, 0, 0, 1.0], (20, 4)))


def test_compose_chains_frames():
    rng = np.random.default_rng(3)
    a_from_b, b_from_c = _poses(rng, 10), _poses(rng, 10)
    p_c = rng.normal(size=(10, 3))
    np.testing.assert_allclose(
        _apply(compose(a_from_b, b_from_c), p_c),
        _apply(a_from_b, _apply(b_from_c, p_c)),
        atol=1e-12,
    )


@pytest.mark.parametrize("frame", FRAMES)
def test_relative_pose_round_trip(frame):
    rng = np.random.default_rng(4)
    world_from_ref, world_from_query = _poses(rng, 30), _poses(rng, 30)
    R_rel, t_rel = relative_pose(world_from_ref, world_from_query, frame=frame)
    back = apply_relative_pose(world_from_ref, R_rel, t_rel, frame=frame)
    np.testing.assert_allclose(back, world_from_query, atol=1e-12)
    # and the other way: relative pose of an applied relative pose
    R2, t2 = relative_pose(world_from_ref, back, frame=frame)
    np.testing.assert_allclose(R2, R_rel, atol=1e-12)
    np.testing.assert_allclose(t2, t_rel, atol=1e-12)


def test_relative_pose_definitions():
    rng = np.random.default_rng(5)
    world_from_ref, world_from_query = _poses(rng, 10), _poses(rng, 10)
    ref_from_query = compose(invert(world_from_ref), world_from_query)
    R_rel, t_ref = relative_pose(world_from_ref, world_from_query)  # "reference" is the default
    np.testing.assert_allclose(R_rel, ref_from_query[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(t_ref, ref_from_query[:, :3, 3], atol=1e-12)
    R_w, t_w = relative_pose(world_from_ref, world_from_query, frame="world")
    np.testing.assert_array_equal(R_w, R_rel)
    np.testing.assert_allclose(t_w, world_from_query[:, :3, 3] - world_from_ref[:, :3, 3])


def test_apply_relative_pose_matches_the_paper_equation():
    # x2 = x1 + Δx, R2 = R1 ΔR
    rng = np.random.default_rng(6)
    world_from_ref = _poses(rng, 1)[0]
    dR, dx = quat_to_matrix(rng.normal(size=4)), rng.normal(size=3)
    out = apply_relative_pose(world_from_ref, dR, dx, frame="world")
    np.testing.assert_allclose(out[:3, 3], world_from_ref[:3, 3] + dx, atol=1e-15)
    np.testing.assert_allclose(out[:3, :3], world_from_ref[:3, :3] @ dR, atol=1e-15)


def test_reference_frame_is_invariant_to_the_world_frame_and_world_frame_is_not():
    rng = np.random.default_rng(7)
    world_from_ref, world_from_query = _poses(rng, 10), _poses(rng, 10)
    other_from_world = _poses(rng, 1)[0]
    moved_ref = compose(other_from_world, world_from_ref)
    moved_query = compose(other_from_world, world_from_query)
    for frame in FRAMES:
        R_a, t_a = relative_pose(world_from_ref, world_from_query, frame=frame)
        R_b, t_b = relative_pose(moved_ref, moved_query, frame=frame)
        np.testing.assert_allclose(R_b, R_a, atol=1e-12)
        if frame == "reference":
            np.testing.assert_allclose(t_b, t_a, atol=1e-12)
        else:
            # world-frame Δx rotates with the world and differs from the original
            np.testing.assert_allclose(t_b, t_a @ other_from_world[:3, :3].T, atol=1e-12)
            assert not np.allclose(t_b, t_a, atol=1e-3)


def test_relative_pose_of_a_pose_with_itself_is_identity():
    T = _poses(np.random.default_rng(8), 5)
    for frame in FRAMES:
        R_rel, t_rel = relative_pose(T, T, frame=frame)
        np.testing.assert_allclose(R_rel, np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
        np.testing.assert_allclose(t_rel, 0, atol=1e-15)


@pytest.mark.parametrize("frame", ["camera", "Reference", "", "query"])
def test_bad_frame_raises(frame):
    T = np.eye(4)
    with pytest.raises(ValueError, match="frame must be one of"):
        relative_pose(T, T, frame=frame)
    with pytest.raises(ValueError, match="frame must be one of"):
        apply_relative_pose(T, np.eye(3), np.zeros(3), frame=frame)


def test_quat_translation_round_trip():
    rng = np.random.default_rng(9)
    q = rng.normal(size=(10, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    t = rng.normal(size=(10, 3))
    T = pose_from_quat_translation(q, t)
    q2, t2 = pose_to_quat_translation(T)
    np.testing.assert_allclose(q2, q, atol=1e-12)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(q2, matrix_to_quat(T[:, :3, :3]))


def test_gradcheck_relative_and_applied_pose():
    rng = np.random.default_rng(10)
    ref = torch.tensor(_poses(rng, 2), requires_grad=True)
    query = torch.tensor(_poses(rng, 2), requires_grad=True)
    for frame in FRAMES:
        assert torch.autograd.gradcheck(
            lambda a, b, f=frame: relative_pose(a, b, frame=f), (ref, query)
        )
    R_rel = torch.tensor(quat_to_matrix(rng.normal(size=(2, 4))), requires_grad=True)
    t_rel = torch.tensor(rng.normal(size=(2, 3)), requires_grad=True)
    assert torch.autograd.gradcheck(apply_relative_pose, (ref, R_rel, t_rel))
