"""relformer_localizer's ``auto_keyframe``, the node as a process: a processed frame becomes an
anchor at the ``anchor_pose`` matched to its stamp, once a pose at or after its stamp has come
(the nearest then, not the first within the tolerance); a frame near an anchor is not added;
a keyframe that cannot be added is counted on /diagnostics and named in ``last_input_error``.

One node serves the module. The stories run in order: each starts from the anchors and the
camera_info the one before left. The poses are the rendered room's first camera moved along x,
a metre apart, so that only the test decides which frames are far enough from every anchor.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env, render_room

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.ros import conversions

CAMERA = "camera_optical_frame"
TOLERANCE_S = 0.05
KEYFRAME_DISTANCE_M = 0.3


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return render_room(tmp_path_factory.mktemp("keyframe_room"), 8)


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keyframe")
    params = {
        "threads": 1,
        "camera_frame": CAMERA,
        "auto_keyframe": True,
        "keyframe_distance_m": KEYFRAME_DISTANCE_M,
        "keyframe_angle_deg": 30.0,
        "time_tolerance_s": TOLERANCE_S,
        "max_image_age_s": 10.0,
    }
    with module_ros_env(tmp) as env:
        node, client = NodeProcess(params, env, tmp / "node.log"), Client()
        try:
            client.wait_for_services(node)
            client.wait_until(  # an anchor_pose published before is lost
                lambda: client.anchor_pose_pub.get_subscription_count() > 0, 10.0, "anchor_pose"
            )
            yield node, client
        finally:
            client.close()
            node.stop()


def _moved(room, metres: float) -> np.ndarray:
    pose = room[1][0].copy()
    pose[0, 3] += metres
    return pose


def _publish_pose(client, pose: np.ndarray, stamp_ns: int) -> None:
    client.anchor_pose_pub.publish(conversions.matrix_to_pose_stamped(pose, "map", stamp_ns))


def _process(node, client, room, index: int, stamp_ns: int, camera_info: bool = True) -> None:
    """Publish room frame ``index`` at ``stamp_ns`` (best effort: again until it is processed,
    its localization_info received: the keyframe step of the frame before is then done)."""
    images, _, intr = room
    deadline = time.monotonic() + 15.0
    while True:
        if camera_info:
            client.publish_frame(images[index], stamp_ns, intr)
        else:
            client.image_pub.publish(conversions.rgb_to_image(images[index], stamp_ns, CAMERA))
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            with client._lock:
                if stamp_ns in client.infos:
                    return
            time.sleep(0.02)
        assert time.monotonic() < deadline, f"frame {stamp_ns} never processed:\n{node.log()}"


def _until(node, client, room, stamp_ns: int, done, what: str, index: int = 1) -> None:
    """Process frames without a pose, 100 ms apart from ``stamp_ns``, until ``done()``: each
    tries the frames waiting for their pose again (a pose published just before a frame may
    reach the node's executor after the frame has been processed)."""
    for i in range(20):
        _process(node, client, room, index, stamp_ns + i * 100_000_000)
        if done():
            return
    raise AssertionError(f"{what}: not after 20 frames\n{node.log()}")


def test_a_keyframe_camera_info_no_longer_describes_is_not_added_and_is_counted(running, room):
    """A frame of before the first camera_info waits for its pose; meanwhile a camera_info of
    another aspect ratio comes: the frame's camera is unknown, so it is not added, and the
    refusal shows in /diagnostics (it used to be logged only)."""
    node, client = running
    before = client.wait_for_diagnostics(lambda d: "inputs_refused" in d)
    stamp = time.time_ns()
    _publish_pose(client, _moved(room, 0.0), stamp - 30_000_000)
    _process(node, client, room, 0, stamp, camera_info=False)
    square = Intrinsics(100, 100, 90.0, 90.0, 50.0, 50.0)
    client.info_pub.publish(conversions.intrinsics_to_camera_info(square, stamp, CAMERA))
    _publish_pose(client, _moved(room, 0.0), stamp + 10_000_000)
    images, _, _ = room
    square_image = np.ascontiguousarray(images[1][10:110, 30:130])
    refused = (
        "keyframe not added: the image is 160x120 but camera_info's camera is 100x100, another "
        "aspect ratio"
    )
    square_room = ([images[0], square_image], None, square)
    _until(node, client, square_room, stamp + 100_000_000, lambda: refused in node.log(), refused)
    after = client.wait_for_diagnostics(
        lambda d: int(d["inputs_refused"]) > int(before["inputs_refused"])
    )
    assert int(after["inputs_refused"]) == int(before["inputs_refused"]) + 1, after
    assert after["last_input_error"].startswith(refused), after
    assert client.ping() == 0


def test_a_frame_waits_for_a_pose_after_its_stamp_and_takes_the_nearest(running, room):
    """The pose 30 ms before the image is within the tolerance, but the frame waits: a pose
    10 ms after it comes later (a bag or SLAM publishes it after the image), and is nearer."""
    node, client = running
    assert client.ping() == 0
    stamp = time.time_ns()
    _publish_pose(client, _moved(room, 5.0), stamp - 30_000_000)
    _process(node, client, room, 0, stamp)
    assert client.ping() == 0  # waiting for a pose at or after its stamp
    _publish_pose(client, _moved(room, 0.0), stamp + 10_000_000)
    _until(node, client, room, stamp + 100_000_000, lambda: client.ping() == 1, "a keyframe")
    shown = client.wait_for_markers(1)
    (pose,) = shown.values()
    np.testing.assert_allclose(pose, _moved(room, 0.0), atol=1e-6)
    node.wait_for_log("keyframe: anchor")


def test_a_frame_near_an_anchor_is_not_added_and_a_far_one_is(running, room):
    node, client = running
    stamp = time.time_ns()
    _publish_pose(client, _moved(room, KEYFRAME_DISTANCE_M / 2), stamp)  # final at once
    _process(node, client, room, 2, stamp)
    _publish_pose(client, _moved(room, 1.0), stamp + 100_000_000)
    _process(node, client, room, 3, stamp + 100_000_000)
    _until(node, client, room, stamp + 200_000_000, lambda: client.ping() == 2, "a keyframe", 4)
    shown = client.wait_for_markers(2)
    assert sorted(round(p[0, 3] - room[1][0][0, 3], 6) for p in shown.values()) == [0.0, 1.0]
