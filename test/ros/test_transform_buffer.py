"""The node's TF buffer (no ROS graph): chains, interpolation by stamp, no extrapolation."""

import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.geometry.interpolation import interpolate_pose, slerp
from relformer_ros.ros.transform_buffer import (
    JUMP_SAMPLES,
    TransformBuffer,
    TransformLookupError,
)

S = 1_000_000_000


def _pose(yaw_deg: float, t) -> np.ndarray:
    a = np.deg2rad(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = t
    return T


def test_slerp_halves_the_angle_and_takes_the_short_way():
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    q1 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # 90 deg about z
    mid = slerp(q0, -q1, 0.5)  # -q1 is the same rotation
    assert np.allclose(np.abs(mid), [np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)])
    mid_pose = interpolate_pose(_pose(0, [0, 0, 0]), _pose(90, [2, 0, 0]), 0.5)
    assert np.allclose(mid_pose, _pose(45, [1, 0, 0]))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        interpolate_pose(np.eye(4), np.eye(4), 1.5)


def test_lookup_chains_static_and_dynamic_edges_through_the_common_ancestor():
    tf = TransformBuffer()
    odom_from_base = {1 * S: _pose(0, [0, 0, 0]), 2 * S: _pose(40, [1, 2, 0])}
    for stamp, pose in odom_from_base.items():
        tf.set_transform("odom", "base_link", stamp, pose, static=False)
    base_from_cam = _pose(-90, [0.2, 0, 0.5])
    tf.set_transform("base_link", "camera", 0, base_from_cam, static=True)
    tf.set_transform("odom", "wheel", 0, _pose(10, [0, 1, 0]), static=True)

    got = tf.lookup("odom", "camera", int(1.5 * S))
    want = interpolate_pose(odom_from_base[1 * S], odom_from_base[2 * S], 0.5) @ base_from_cam
    assert np.allclose(got, want)
    assert np.allclose(
        tf.lookup("camera", "odom", 2 * S), np.linalg.inv(odom_from_base[2 * S] @ base_from_cam)
    )
    # across branches: wheel <- odom -> base_link -> camera
    wheel_from_cam = np.linalg.inv(_pose(10, [0, 1, 0])) @ odom_from_base[2 * S] @ base_from_cam
    assert np.allclose(tf.lookup("wheel", "camera", 2 * S), wheel_from_cam)
    assert np.allclose(tf.lookup("odom", "camera", 0), odom_from_base[2 * S] @ base_from_cam)
    assert tf.frames() == {"odom", "base_link", "camera", "wheel"}


def test_no_extrapolation_and_unknown_frames_say_why():
    tf = TransformBuffer()
    tf.set_transform("odom", "base_link", 1 * S, np.eye(4), static=False)
    tf.set_transform("odom", "base_link", 2 * S, np.eye(4), static=False)
    with pytest.raises(TransformLookupError, match=r"after the latest sample .*no extrapolation"):
        tf.lookup("odom", "base_link", 3 * S)
    with pytest.raises(TransformLookupError, match="before the oldest"):
        tf.lookup("odom", "base_link", 0 * S + 1)
    with pytest.raises(
        TransformLookupError, match=r"not connected .*known frames: base_link, odom"
    ):
        tf.lookup("map", "base_link", 1 * S)
    with pytest.raises(ValueError, match="two distinct frames"):
        tf.set_transform("odom", "odom", 1, np.eye(4), static=False)
    with pytest.raises(ValueError, match="finite"):
        tf.set_transform("odom", "x", 1, np.full((4, 4), np.nan), static=False)


def test_old_samples_leave_the_cache_and_a_reparented_frame_starts_over():
    tf = TransformBuffer(cache_s=1.0)
    for k in range(30):
        tf.set_transform("odom", "base_link", k * S // 10, _pose(k, [k, 0, 0]), static=False)
    with pytest.raises(TransformLookupError, match="before the oldest"):
        tf.lookup("odom", "base_link", S)
    assert np.allclose(tf.lookup("odom", "base_link", 25 * S // 10), _pose(25, [25, 0, 0]))
    tf.set_transform("map", "base_link", 5 * S, np.eye(4), static=False)
    with pytest.raises(TransformLookupError, match="not connected"):
        tf.lookup("odom", "base_link", 5 * S)


def test_lookup_waits_a_bounded_time_for_the_transform_of_its_stamp():
    tf = TransformBuffer()
    tf.set_transform("odom", "base_link", 1 * S, np.eye(4), static=False)

    def later():
        time.sleep(0.1)
        tf.set_transform("odom", "base_link", 3 * S, _pose(30, [2, 0, 0]), static=False)

    threading.Thread(target=later).start()
    got = tf.lookup("odom", "base_link", 2 * S, wait_s=2.0)
    assert rotation_error_deg(got[:3, :3], _pose(15, [0, 0, 0])[:3, :3]) < 1e-6
    start = time.monotonic()
    with pytest.raises(TransformLookupError):
        tf.lookup("odom", "base_link", 9 * S, wait_s=0.2)
    assert time.monotonic() - start < 2.0


def test_frames_that_are_not_connected_fail_at_once_whatever_the_wait():
    tf = TransformBuffer()
    tf.set_transform("odom", "base_link", 1 * S, np.eye(4), static=False)
    start = time.monotonic()
    with pytest.raises(TransformLookupError, match="not connected"):
        tf.lookup("odom", "camera", 1 * S, wait_s=5.0)
    with pytest.raises(TransformLookupError, match="before the oldest"):
        tf.lookup("odom", "base_link", 1, wait_s=5.0)
    assert time.monotonic() - start < 1.0


def test_an_edge_whose_samples_stopped_long_ago_is_not_waited_for():
    tf = TransformBuffer()
    tf.set_transform("odom", "base_link", 1 * S, np.eye(4), static=False)
    start = time.monotonic()
    with pytest.raises(TransformLookupError, match="after the latest sample"):
        tf.lookup("odom", "base_link", 100 * S, wait_s=5.0)
    assert time.monotonic() - start < 1.0


def test_a_jump_back_in_time_starts_the_edge_over_and_a_stray_old_sample_does_not():
    """A bag replayed in a loop without /clock: odometry's stamps jump back by the bag's
    length. Without starting over, every sample of the new pass fell out of the old pass's
    10 s window and no lookup of it ever succeeded again (the map -> odom correction froze).
    A single sample older than the window (stamp 0, another clock) is dropped, as before."""
    buf = TransformBuffer(cache_s=10.0)
    s = 1_000_000_000
    for k in range(30):  # the first pass, 1000-1029 s
        buf.set_transform("odom", "base", (1000 + k) * s, _pose(k, [k, 0, 0]), static=False)
    buf.set_transform("odom", "base", 0, np.eye(4), static=False)  # a stray: dropped
    buf.set_transform("odom", "base", 1030 * s, _pose(30, [30, 0, 0]), static=False)
    assert buf.lookup("odom", "base", 1025 * s + s // 2)[0, 3] == pytest.approx(25.5)
    for k in range(JUMP_SAMPLES):  # the second pass, from 100 s
        buf.set_transform("odom", "base", (100 + k) * s, _pose(k, [k, 0, 0]), static=False)
    assert buf.lookup("odom", "base", 101 * s + s // 2)[0, 3] == pytest.approx(1.5)
    with pytest.raises(TransformLookupError, match="after the latest"):
        buf.lookup("odom", "base", 1025 * s)  # the old pass is gone


def test_clear_dynamic_forgets_odometry_and_keeps_static_edges():
    """What the node does when its ROS clock jumps back (a jump shorter than the window)."""
    buf = TransformBuffer(cache_s=10.0)
    s = 1_000_000_000
    buf.set_transform("base", "camera", 0, _pose(0, [0, 0, 0.5]), static=True)
    for k in range(5):
        buf.set_transform("odom", "base", (100 + k) * s, _pose(0, [k, 0, 0]), static=False)
    buf.clear_dynamic()
    assert buf.lookup("base", "camera", 0)[2, 3] == pytest.approx(0.5)
    with pytest.raises(TransformLookupError, match="not connected"):
        buf.lookup("odom", "base", 102 * s)
    buf.set_transform("odom", "base", 101 * s, _pose(0, [7, 0, 0]), static=False)  # pass 2
    assert buf.lookup("odom", "base", 101 * s)[0, 3] == pytest.approx(7.0)


def test_samples_given_as_position_and_quaternion_look_up_as_the_same_poses():
    """/tf samples are stored as their numbers, checked on arrival, made poses when looked up."""
    from relformer_ros.data.message_edge import pose_to_xyzw

    matrices, numbers = TransformBuffer(), TransformBuffer()
    for k in range(5):
        pose = _pose(10.0 * k, [0.1 * k, -0.2, 0.05 * k])
        t, q = pose_to_xyzw(pose)
        matrices.set_transform("odom", "base_link", k * S, pose, static=False)
        numbers.set_xyzw("odom", "base_link", k * S, t, q, static=False)
    numbers.set_xyzw("base_link", "cam", 0, (0.2, 0.0, 0.5), (0.5, -0.5, 0.5, -0.5), static=True)
    mount = np.eye(4)  # the same mount, its matrix made independently (scipy: x, y, z, w)
    mount[:3, :3] = Rotation.from_quat([0.5, -0.5, 0.5, -0.5]).as_matrix()
    mount[:3, 3] = 0.2, 0.0, 0.5
    matrices.set_transform("base_link", "cam", 0, mount, static=True)
    for stamp in (0, 2 * S, int(2.5 * S), 4 * S):
        np.testing.assert_allclose(
            numbers.lookup("odom", "cam", stamp), matrices.lookup("odom", "cam", stamp), atol=1e-12
        )
    with pytest.raises(ValueError, match=r"odom -> base_link: orientation is not a unit quat"):
        numbers.set_xyzw("odom", "base_link", 6 * S, (0, 0, 0), (0, 0, 0, 2.0), static=False)
    with pytest.raises(ValueError, match=r"odom -> base_link: position is not finite"):
        numbers.set_xyzw("odom", "base_link", 6 * S, (np.nan, 0, 0), (0, 0, 0, 1), static=False)
    with pytest.raises(TransformLookupError):  # the refused samples left nothing behind
        numbers.lookup("odom", "base_link", 6 * S)
