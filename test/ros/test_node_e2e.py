"""relformer_localizer end to end: the node as a process, anchors via its service, query passes.

One node process serves the whole module (starting one costs seconds). A tiny synthetic scene
(seed 2101, never seen in training) is rendered: one hand-held sequence whose even frames are
the mapping pass (added with add_anchor) and odd frames the query pass, so every query lies
0.1 s of camera motion from an anchor. The query pass reaches the node twice: published by the
test frame by frame, and written into a rosbag2 bag (mcap, 30 Hz stamps) that the bag player
replays through the node while recording its poses, as a user replays a recording.

Here the nearest anchor is already within about 1 degree and 4 cm of each query, closer than
the shipped model's relative pose gets (about 3 degrees and 0.1 m on this scene; its gain is in
rotation when anchors are farther away, relformer_ros/weights/README.md), so the errors are held
to absolute bounds and printed next to the nearest-anchor baselines.
"""

from __future__ import annotations

import re
import signal
import threading
import time

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from localizer_harness import Client, NodeProcess, module_ros_env, render_room
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from relformer_interfaces.srv import AddAnchor, Localize, RemoveAnchor, SaveAnchors
from sensor_msgs.msg import Image
from tf2_msgs.msg import TFMessage

from relformer_ros.bags import layout, messages
from relformer_ros.bags.baseline import retrieval_baseline
from relformer_ros.bags.evaluation import evaluate_bag
from relformer_ros.bags.odometry import OdometryDrift
from relformer_ros.bags.trajectory import iter_messages, read_trajectory
from relformer_ros.bags.trajectory_metrics import evaluate_trajectories
from relformer_ros.bags.writer import (
    BagTopics,
    SequenceSource,
    write_posed_bag,
    write_raw_messages,
)
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.geometry.pose_covariance import attached_body_covariance
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.persistence import read_anchor_file
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.bag_player import Player, PlayOptions
from relformer_ros.ros.diagnostics import METHODS
from relformer_ros.weights import default_model_path

MAP = "test_map"
FRAMES = 48
STREAM_S = 3.0
PERIOD_S = 1 / 30
SERVICE_MEDIAN_S = 0.025
SERVICE_MAX_S = 2.0
AGE_BOUND_S = 1.0
ROTATION_BOUND_DEG = 10.0
POSITION_BOUND_M = 0.5
"""Bounds on the median errors (the shipped model: about 3 degrees, 0.1 m on this scene)."""
BAG_PASSES = 4
"""The query frames are written this many times into the bag (new stamps each time): 3.2 s."""
LOCALIZED_SHARE = 0.9
"""Of the frames the node processed (not dropped), at least this share must be localized."""
MIN_BAG_POSES = 8
"""Poses from the bag: one frame per inference, a third to a half of the frames here (~65 ms)."""


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(images, world_from_cam poses, intrinsics) of one 160x120 sequence at 10 Hz."""
    return render_room(tmp_path_factory.mktemp("scene"), FRAMES)


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("node")
    params = {
        "threads": 1,
        "map_frame": MAP,
        "anchor_file": str(tmp / "anchors.pt"),
        "anchor_directory": str(tmp),
        "save_on_shutdown": True,
    }
    with module_ros_env(tmp) as env:
        node = NodeProcess(params, env, tmp / "node.log")
        client = Client()
        try:
            client.wait_for_services(node)
            yield node, client, tmp / "anchors.pt"
        finally:
            client.close()
            node.stop()


@pytest.fixture(scope="module")
def mapped(running, scene):
    """The mapping pass added through add_anchor; (responses, seconds per call)."""
    _, client, _ = running
    images, poses, intr = scene
    # camera_info first, as from a camera driver: anchors then share the query frames' camera
    for _ in range(50):
        client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, 1, "cam"))
        if client.diagnostics.get("intrinsics", "").startswith("160x120"):
            break
        time.sleep(0.1)
    responses, seconds = [], []
    for i in range(0, FRAMES, 2):
        t0 = time.perf_counter()
        responses.append(client.add_anchor(images[i], poses[i], MAP, stamp_ns=1000 + i))
        seconds.append(time.perf_counter() - t0)
    return responses, seconds


def test_add_anchor_builds_the_map_from_the_mapping_pass(running, scene, mapped):
    _, client, _ = running
    responses, seconds = mapped
    n = FRAMES // 2
    assert all(r.success for r in responses), [r.message for r in responses if not r.success]
    assert [r.anchor_id for r in responses] == list(range(1, n + 1))
    assert [r.num_anchors for r in responses] == list(range(1, n + 1))
    assert "intrinsics 160x120" in responses[0].message, responses[0].message
    print(f"\nadd_anchor: median {np.median(seconds) * 1e3:.0f} ms per call")
    shown = client.wait_for_markers(n)
    assert sorted(shown) == list(range(1, n + 1))
    for anchor_id, pose in shown.items():
        np.testing.assert_allclose(pose, scene[1][2 * (anchor_id - 1)], atol=1e-6)


def _publish_and_wait(client, image, intr, timeout=3.0):
    stamp = time.time_ns()
    client.publish_frame(image, stamp, intr)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if stamp in client.pose_stamps():
            return stamp
        time.sleep(0.005)
    return stamp


def test_query_pass_is_localized_in_the_map_frame_at_the_input_stamps(running, scene, mapped):
    _, client, _ = running
    images, poses, intr = scene
    sent = {}
    for i in range(1, FRAMES, 2):
        sent[_publish_and_wait(client, images[i], intr)] = i
    time.sleep(0.2)
    with client._lock:
        got = [m for _, m in client.poses if conversions.time_to_ns(m.header.stamp) in sent]
        got_cov = list(client.poses_cov)
    share = len(got) / len(sent)
    assert share >= 0.8, f"only {len(got)}/{len(sent)} query frames localized"
    assert all(m.header.frame_id == MAP for m in got)
    assert all(m.header.frame_id == MAP for m in got_cov)
    stamps = [conversions.time_to_ns(m.header.stamp) for m in got]
    assert set(stamps) <= set(sent) and len(set(stamps)) == len(stamps)
    # every processed frame is reported on localization_info, a pose with the method that made
    # it; a frame without a pose says why
    client.wait_until(lambda: set(sent) <= set(client.infos), 2.0, "every frame's info")
    with client._lock:
        infos = {s: client.infos[s] for s in sent}
    assert {s for s, i in infos.items() if i.localized} == set(stamps)
    assert all(i.method in METHODS for s, i in infos.items() if s in stamps)
    assert all(not i.method and i.reason for i in infos.values() if not i.localized)
    assert all(i.header.frame_id == MAP and len(i.anchor_ids) > 0 for i in infos.values())
    methods = {m: sum(i.method == m for i in infos.values()) for m in METHODS}
    cov_stamps = {conversions.time_to_ns(m.header.stamp) for m in got_cov}
    assert set(stamps) <= cov_stamps
    for m in got_cov:
        cov = np.asarray(m.pose.covariance).reshape(6, 6)
        assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)

    anchors = np.stack(poses[0::2])
    pos_err, rot_err, base_pos, base_rot = [], [], [], []
    for m in got:
        gt = poses[sent[conversions.time_to_ns(m.header.stamp)]]
        est, _, _ = conversions.pose_stamped_to_matrix(m, expected_frame=MAP)
        pos_err.append(np.linalg.norm(est[:3, 3] - gt[:3, 3]))
        rot_err.append(float(rotation_error_deg(est[:3, :3], gt[:3, :3])))
        nearest = anchors[np.argmin(np.linalg.norm(anchors[:, :3, 3] - gt[:3, 3], axis=1))]
        base_pos.append(np.linalg.norm(nearest[:3, 3] - gt[:3, 3]))
        base_rot.append(float(rotation_error_deg(nearest[:3, :3], gt[:3, :3])))
    print(
        f"\nlocalized {len(got)}/{len(sent)} ({methods}); median position "
        f"{np.median(pos_err):.3f} m, "
        f"rotation {np.median(rot_err):.2f} deg; nearest anchor (oracle) "
        f"{np.median(base_pos):.3f} m, {np.median(base_rot):.2f} deg"
    )
    assert np.median(rot_err) < ROTATION_BOUND_DEG
    assert np.median(pos_err) < POSITION_BOUND_M


def test_localize_answers_while_the_stream_runs(running, scene, mapped):
    _, client, _ = running
    images, poses, intr = scene
    streaming = threading.Event()
    streaming.set()

    def stream():
        k = 0
        while streaming.is_set():
            client.publish_frame(images[1 + 2 * (k % (FRAMES // 2))], time.time_ns(), intr)
            k += 1
            time.sleep(PERIOD_S)

    before = client.wait_for_diagnostics(lambda d: True)
    streamer = threading.Thread(target=stream)
    streamer.start()
    answers = []
    try:
        for i in range(1, FRAMES, 6):
            req = Localize.Request()
            req.image = conversions.rgb_to_image(images[i], 1000 + i, "cam")
            req.camera_info = conversions.intrinsics_to_camera_info(intr, 1000 + i, "cam")
            answers.append((i, client.call("localize", req)[0]))
        latest, _ = client.call("localize", Localize.Request())
        wrong = Localize.Request()
        wrong.image = conversions.rgb_to_image(images[1], 7, "cam")
        wrong.camera_info = conversions.intrinsics_to_camera_info(intr.scaled(320, 240), 7, "cam")
        refused, _ = client.call("localize", wrong)
    finally:
        streaming.clear()
        streamer.join()
    after = client.wait_for_diagnostics(_idle, newer_than=time.monotonic())
    ok = [(i, r) for i, r in answers if r.success]
    print(f"\nlocalize: {len(ok)}/{len(answers)} localized; latest: {latest.message}")
    assert len(ok) >= 0.8 * len(answers), [r.message for _, r in answers]
    for i, r in ok:
        assert r.method in METHODS and r.message.startswith(f"localized ({r.method}) the request")
        assert (
            r.pose.header.frame_id == MAP
            and conversions.time_to_ns(r.pose.header.stamp) == 1000 + i
        )
        est = conversions.pose_to_matrix(r.pose.pose.pose)
        assert np.linalg.norm(est[:3, 3] - poses[i][:3, 3]) < POSITION_BOUND_M
        assert rotation_error_deg(est[:3, :3], poses[i][:3, :3]) < ROTATION_BOUND_DEG
        cov = np.asarray(r.pose.pose.covariance).reshape(6, 6)
        assert np.all(np.diag(cov) > 0) and len(r.anchor_ids) == len(r.similarities) > 0
    assert latest.success and "the latest image" in latest.message, latest.message
    assert not refused.success and "request camera_info is 320x240, the image 160x120" in (
        refused.message
    )
    # the stream went on meanwhile, and localize answers were not published as the stream's
    assert int(after["frames_localized"]) > int(before["frames_localized"])
    with client._lock:
        published = {conversions.time_to_ns(m.header.stamp) for _, m in client.poses}
    assert not published & {1000 + i for i, _ in answers}


LENS = "plumb_bob", [-0.25, 0.06, 0.0, 0.0, 0.0]
"""A barrel-distorting lens (k1, k2) whose raw images the node gets with camera_info's D."""


def _raw_image(rgb: np.ndarray, intr) -> np.ndarray:
    """``rgb`` (a pinhole image of ``intr``) as the distorted ``LENS`` with K = ``intr`` sees it."""
    k = intr.K.copy()
    k[:2, 2] -= 0.5  # OpenCV's pixel centres
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    raw_uv = np.stack([u.ravel(), v.ravel()], axis=1)[:, None]
    pinhole_uv = cv2.undistortPoints(raw_uv, k, np.asarray(LENS[1]), P=k).reshape((*u.shape, 2))
    maps = pinhole_uv.astype(np.float32)
    return cv2.remap(rgb, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR)


def _raw_info(intr, stamp_ns: int):
    msg = conversions.intrinsics_to_camera_info(intr, stamp_ns, "camera_optical_frame")
    msg.distortion_model, msg.d = LENS[0], list(LENS[1])
    return msg


def _error(pose_msg, truth) -> tuple[float, float]:
    est = conversions.pose_to_matrix(pose_msg)
    position = float(np.linalg.norm(est[:3, 3] - truth[:3, 3]))
    return position, float(rotation_error_deg(est[:3, :3], truth[:3, :3]))


def test_raw_images_of_a_distorted_lens_are_undistorted_with_camera_info(running, scene, mapped):
    """Raw frames of a lens with distortion D (what image_raw carries) localize as well as the
    pinhole frames of the same views: through the localize service with the request's
    camera_info, and on the image topic with D in camera_info; a pinhole camera_info restores
    the plain camera."""
    _, client, _ = running
    images, poses, intr = scene
    queries = list(range(1, FRAMES, 4))
    errors = {"pinhole": [], "raw": []}
    for i in queries:
        for kind, rgb, info in (
            ("pinhole", images[i], conversions.intrinsics_to_camera_info(intr, 1, "cam")),
            ("raw", _raw_image(images[i], intr), _raw_info(intr, 1)),
        ):
            req = Localize.Request(image=conversions.rgb_to_image(rgb, 5000 + i, "cam"))
            req.camera_info = info
            res, _ = client.call("localize", req)
            assert res.success or kind == "pinhole" or "not localized" in res.message, res.message
            if res.success:
                errors[kind].append(_error(res.pose.pose.pose, poses[i]))
    pinhole, raw = (np.median(np.array(errors[k]), axis=0) for k in ("pinhole", "raw"))
    print(
        f"\nlocalize, {len(queries)} views: pinhole {len(errors['pinhole'])} localized, median "
        f"{pinhole[0]:.3f} m {pinhole[1]:.2f} deg; raw {LENS[0]} {len(errors['raw'])}, "
        f"{raw[0]:.3f} m {raw[1]:.2f} deg"
    )
    assert len(errors["raw"]) >= len(errors["pinhole"]) - 1
    # raw frames taken as pinhole ones (D ignored) come out about 3.5x the pinhole error here
    assert raw[0] < 2 * pinhole[0] + 0.01 and raw[1] < 2 * pinhole[1] + 0.2

    # the stream: camera_info with D, then raw frames
    client.info_pub.publish(_raw_info(intr, 1))
    diag = client.wait_for_diagnostics(lambda d: "undistorted from plumb_bob" in d["intrinsics"])
    sent = {}
    for i in queries:
        stamp = time.time_ns()
        client.info_pub.publish(_raw_info(intr, stamp))
        client.image_pub.publish(
            conversions.rgb_to_image(_raw_image(images[i], intr), stamp, "cam")
        )
        sent[stamp] = i
        client.wait_until(lambda s=stamp: s in client.infos, 3.0, "the frame's info")
    with client._lock:
        got = {conversions.time_to_ns(m.header.stamp): m for _, m in client.poses}
    stream = [_error(got[s].pose, poses[i]) for s, i in sent.items() if s in got]
    assert len(stream) >= len(errors["pinhole"]) - 1, diag
    assert np.median(np.array(stream)[:, 0]) < 2 * pinhole[0] + 0.01

    # an anchor of a raw frame with a depth image at half its size (same aspect, as RGB-D
    # cameras give): the depth is undistorted at its own size
    req = AddAnchor.Request(image=conversions.rgb_to_image(_raw_image(images[3], intr), 7, "cam"))
    req.pose = conversions.matrix_to_pose_stamped(poses[3], MAP, 7)
    half = np.full((intr.height // 2, intr.width // 2), 2.5, np.float32)
    req.depth = conversions.metres_to_depth(half, 7, "cam")
    added, _ = client.call("add_anchor", req)
    assert added.success and "undistorted from plumb_bob" in added.message, added.message
    assert "depth request (80x60 16UC1)" in added.message, added.message
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=added.anchor_id))
    assert removed.success, removed.message
    client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, 1, "cam"))
    client.wait_for_diagnostics(
        lambda d: d["intrinsics"] == f"160x120 fx={intr.fx:.1f} fy={intr.fy:.1f}"
    )


def _camera_message(rgb: np.ndarray, encoding: str, stamp_ns: int):
    """``rgb`` as a Bayer (RG over GB) or a YUV 4:2:2 (Y0 U Y1 V) camera sends it."""
    if encoding == "rgb8":
        samples = rgb
    elif encoding == "bayer_rggb8":
        samples = rgb[:, :, 1].copy()
        samples[0::2, 0::2], samples[1::2, 1::2] = rgb[0::2, 0::2, 0], rgb[1::2, 1::2, 2]
    else:  # yuv422_yuy2: BT.601 limited range, chroma of each pixel pair from its first pixel
        ycrcb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb).astype(np.float64)
        y = 16 + ycrcb[:, :, 0] * 219 / 255
        cb, cr = (128 + (ycrcb[:, 0::2, c] - 128) * 224 / 255 for c in (2, 1))
        chroma = np.empty_like(y)
        chroma[:, 0::2], chroma[:, 1::2] = cb, cr
        samples = np.round(np.stack([y, chroma], axis=2)).astype(np.uint8)
    msg = Image(height=rgb.shape[0], width=rgb.shape[1], encoding=encoding)
    msg.header = conversions.rgb_to_image(rgb, stamp_ns, "camera_optical_frame").header
    msg.step, msg.data = samples[0].size, samples.tobytes()
    return msg


def test_a_binned_camera_info_of_the_full_sensor_gives_the_frames_camera(running, scene, mapped):
    """A driver binning 2x2 publishes the full sensor's K with binning 2: the node takes the
    camera of the 160x120 images it sends (it used to refuse any binning)."""
    _, client, _ = running
    _, _, intr = scene
    sensor = conversions.intrinsics_to_camera_info(intr.scaled(320, 240), 1, "cam")
    sensor.binning_x = sensor.binning_y = 2
    plain = f"160x120 fx={intr.fx:.1f} fy={intr.fy:.1f}"
    client.info_pub.publish(conversions.intrinsics_to_camera_info(intr.scaled(80, 60), 1, "cam"))
    client.wait_for_diagnostics(lambda d: d["intrinsics"].startswith("80x60"))
    client.wait_until(
        lambda: client.info_pub.publish(sensor) or client.diagnostics["intrinsics"] == plain,
        5.0,
        "the binned camera in /diagnostics",
    )
    diag = client.wait_for_diagnostics(lambda d: True)
    assert "binning" not in diag["last_input_error"], diag["last_input_error"]
    client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, 1, "cam"))


def _stream_errors(client, scene, encoding: str) -> np.ndarray:
    """(position m, rotation deg) of the localized query views published in ``encoding``."""
    images, poses, intr = scene
    sent = {}
    for i in range(1, FRAMES, 4):
        stamp = time.time_ns()
        client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, stamp, "cam"))
        client.image_pub.publish(_camera_message(images[i], encoding, stamp))
        sent[stamp] = i
        client.wait_until(lambda s=stamp: s in client.infos, 3.0, f"the {encoding} frame's info")
    with client._lock:
        got = {conversions.time_to_ns(m.header.stamp): m for _, m in client.poses}
    errors = np.array([_error(got[s].pose, poses[i]) for s, i in sent.items() if s in got])
    assert len(errors) >= len(sent) - 1, f"{encoding}: {len(errors)}/{len(sent)} localized"
    return errors


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "yuv422_yuy2"])
def test_frames_of_bayer_and_yuv_cameras_are_localized(running, scene, mapped, encoding):
    """What machine-vision (Bayer) and USB (YUV 4:2:2) camera drivers publish is localized
    as the rgb8 frames of the same views are."""
    _, client, _ = running
    rgb = np.median(_stream_errors(client, scene, "rgb8"), axis=0)
    camera = np.median(_stream_errors(client, scene, encoding), axis=0)
    print(
        f"\nmedian rgb8 {rgb[0]:.3f} m {rgb[1]:.2f} deg, {encoding} {camera[0]:.3f} m "
        f"{camera[1]:.2f} deg"
    )
    assert camera[0] < 1.5 * rgb[0] + 0.01 and camera[1] < 1.5 * rgb[1] + 0.2


def test_a_bag_with_drifting_odometry_gets_map_to_odom_that_undoes_the_drift(
    running, scene, mapped, tmp_path
):
    """A replayed bag with ``odom -> base_link`` on /tf (the truth seen through a known drift)
    and a static ``base_link -> camera``: the node's map -> odom, composed with the odometry and
    the extrinsic, is its camera pose to 1e-6 and undoes the drift; the base pose is the fix
    carried to base_link, with its covariance along the lever arm."""
    _, client, _ = running
    images, poses, intr = scene
    drift = OdometryDrift(yaw_deg_per_s=6.0, velocity_m_per_s=(1.0, -0.5, 0.0))
    queries = [(images[i], poses[i]) for i in range(1, FRAMES, 2)]
    bag = tmp_path / "odometry_bag"
    write_posed_bag(
        bag,
        [SequenceSource("query", "query", queries, len(queries))],
        intr,
        rate_hz=10.0,
        topics=BagTopics(map_frame=MAP),
        odometry=drift,
    )
    truth = read_trajectory(bag, layout.GROUND_TRUTH_TOPIC, expected_frame=MAP)
    start_ns = int(truth.stamps_ns[0])
    received: list[tuple[int, TFMessage]] = []  # (wall-clock ns at arrival, message)
    base_poses: dict[int, PoseWithCovarianceStamped] = {}
    subs = [
        client.node.create_subscription(
            TFMessage, "/tf", lambda m: received.append((time.time_ns(), m)), qos.TF_QOS
        ),
        client.node.create_subscription(
            PoseWithCovarianceStamped,
            "base_pose_with_covariance",
            lambda m: base_poses.__setitem__(conversions.time_to_ns(m.header.stamp), m),
            qos.POSE_QOS,
        ),
    ]
    options = PlayOptions(
        topics=(layout.IMAGE_TOPIC, layout.CAMERA_INFO_TOPIC, "/tf", "/tf_static"),
        remaps={layout.IMAGE_TOPIC: "/image", layout.CAMERA_INFO_TOPIC: "/camera_info"},
        wait_for_subscribers_s=10.0,
        delay_s=0.5,
        record_topic="/pose",
    )
    player = Player(client.node, bag, options)
    try:
        replay = player.run()
        player.flush()
        time.sleep(1.5)  # the correction's republishing goes on after the last fix
    finally:
        player.close()
        for sub in subs:
            client.node.destroy_subscription(sub)
    recorded = [messages.deserialize(raw, messages.POSE_STAMPED) for _, raw in replay.recorded]
    assert recorded, "no pose from the bag"
    last = max(recorded, key=messages.stamp_ns_of)
    est, _, last_stamp = messages.pose_from_message(last)
    mine = [
        (t, tr)
        for t, m in received
        for tr in m.transforms
        if (tr.header.frame_id, tr.child_frame_id) == (MAP, "odom")
    ]
    assert mine, "no map -> odom on /tf"
    t_s = (last_stamp - start_ns) / 1e9
    odom_from_base = drift.odom_from_base(
        truth.world_from_cam[truth.stamps_ns == last_stamp][0], t_s
    )
    map_from_odom = conversions.transform_to_matrix(mine[-1][1])
    composed = map_from_odom @ odom_from_base @ drift.base_from_cam
    assert np.allclose(composed, est, atol=1e-6), composed - est
    # the drift undone: odometry alone is off by the drift, corrected it is the localizer's fix
    gt = truth.world_from_cam[truth.stamps_ns == last_stamp][0]
    raw = odom_from_base @ drift.base_from_cam
    raw_m, fixed_m = (np.linalg.norm(T[:3, 3] - gt[:3, 3]) for T in (raw, composed))
    print(f"\nmap -> odom: odometry alone {raw_m:.2f} m off, corrected {fixed_m:.3f} m")
    assert raw_m > 0.5 and fixed_m < min(POSITION_BOUND_M, raw_m / 4)
    assert rotation_error_deg(composed[:3, :3], gt[:3, :3]) < ROTATION_BOUND_DEG
    assert rotation_error_deg(raw[:3, :3], gt[:3, :3]) > ROTATION_BOUND_DEG
    # future-dated by transform_tolerance_s (0.1 s), republished at tf_broadcast_rate_hz (20)
    # each message's stamp against the wall time it arrived (not the time of this check, which a
    # stall of the test process moves): ahead by at most the tolerance, and not stale
    ahead_s = np.array([conversions.time_to_ns(tr.header.stamp) - t for t, tr in mine]) / 1e9
    assert np.all(ahead_s <= 0.1 + 1e-3) and float(np.median(ahead_s)) > -0.5, ahead_s[-10:]
    # counted by the node's own stamps (each republish is stamped anew), over the last second:
    # 20 nominal; a stall of either process under load must not fail it, no republishing would
    stamps = sorted({conversions.time_to_ns(tr.header.stamp) for _, tr in mine})
    assert len([t for t in stamps if t > stamps[-1] - 1_000_000_000]) >= 5, stamps[-12:]
    diag = client.wait_for_diagnostics(lambda d: str(last_stamp) in d["tf"])
    assert diag["tf"].startswith(f"{MAP} -> odom from the fix at {last_stamp}")

    base = base_poses[last_stamp]
    assert base.header.frame_id == MAP
    map_from_base = conversions.pose_to_matrix(base.pose.pose)
    assert np.allclose(map_from_base, map_from_odom @ odom_from_base, atol=1e-6)
    with client._lock:
        cam_cov = next(
            m for m in client.poses_cov if conversions.time_to_ns(m.header.stamp) == last_stamp
        )
    want = attached_body_covariance(
        np.asarray(cam_cov.pose.covariance).reshape(6, 6), est, np.linalg.inv(drift.base_from_cam)
    )
    got = np.asarray(base.pose.covariance).reshape(6, 6)
    assert np.allclose(got, want, rtol=1e-6, atol=1e-12)
    assert diag["base_pose"].startswith("base_link: published for the fix at")
    # a subscriber that starts late with amcl_pose's QoS (nav2_simple_commander's: transient
    # local, reliable, depth 1) gets the latest base pose
    late: list[PoseWithCovarianceStamped] = []
    amcl_pose_qos = QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
    )
    sub = client.node.create_subscription(
        PoseWithCovarianceStamped, "base_pose_with_covariance", late.append, amcl_pose_qos
    )
    try:
        client.wait_until(lambda: late, 5.0, "the latest base pose for a late subscriber")
    finally:
        client.node.destroy_subscription(sub)
    assert conversions.time_to_ns(late[0].header.stamp) == max(base_poses)


def test_a_pause_keeps_what_diagnostics_say_of_the_latched_base_pose(running, mapped):
    """A deactivation keeps the base pose publishers and their latched pose (the previous
    test's last fix); /diagnostics said "no base_link pose yet" after the activation."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    node, client, _ = running
    before = client.wait_for_diagnostics(lambda d: True)["base_pose"]
    assert before.startswith("base_link: published for the fix at"), before
    change = client.node.create_client(ChangeState, "/relformer_localizer/change_state")
    client.clients["change_state"] = change
    assert change.wait_for_service(timeout_sec=10)
    for transition in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE):
        req = ChangeState.Request()
        req.transition.id = transition
        assert client.call("change_state", req, timeout=60.0)[0].success
    resumed = time.monotonic()
    client.wait_for_services(node)
    after = client.wait_for_diagnostics(lambda d: True, newer_than=resumed)["base_pose"]
    assert after == before


def _initial_pose(position, variance_m2: float, frame_id: str = MAP):
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = conversions.ns_to_time(time.time_ns())
    msg.pose.pose = conversions.matrix_to_pose(np.eye(4))
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(
        float, position
    )
    msg.pose.covariance = (np.diag([variance_m2] * 3 + [0.07] * 3)).reshape(36)
    return msg


def test_initialpose_restricts_the_anchors_searched_until_a_geometric_fix(running, scene, mapped):
    _, client, _ = running
    images, poses, intr = scene
    pub = client.node.create_publisher(PoseWithCovarianceStamped, "initialpose", qos.POSE_QOS)
    client.wait_until(lambda: pub.get_subscription_count() > 0, 5.0, "the initialpose sub")
    n = len(poses[0::2])

    pub.publish(_initial_pose([0, 0, 0], 0.1, frame_id="odom"))  # not the map frame: refused
    diag = client.wait_for_diagnostics(lambda d: "initialpose" in d["last_input_error"])
    assert "expected 'test_map'" in diag["last_input_error"] and diag["prior"] == "none"

    far = _initial_pose(np.stack(poses).max(0)[:3, 3] + 100.0, 0.25)
    pub.publish(far)
    at = f"(stamp {conversions.time_to_ns(far.header.stamp)}): "
    diag = client.wait_for_diagnostics(lambda d: at in d["prior"])
    assert diag["prior"].endswith(f"{at}0 of {n} anchors within it"), diag["prior"]
    stamp = _publish_and_wait(client, images[5], intr, timeout=1.0)
    client.wait_until(lambda: stamp in client.infos, 5.0, "the frame's info")
    info = client.infos[stamp]
    assert not info.localized and "no anchor within the initial pose prior" in info.reason
    assert stamp not in client.pose_stamps()

    near = _initial_pose(poses[5][:3, 3], 0.01)
    pub.publish(near)
    at = f"(stamp {conversions.time_to_ns(near.header.stamp)}): "
    diag = client.wait_for_diagnostics(lambda d: at in d["prior"])
    admitted = int(diag["prior"].split(at)[1].split(" of ")[0])
    assert 0 < admitted <= n
    stamp = _publish_and_wait(client, images[5], intr)
    client.wait_until(lambda: stamp in client.infos, 5.0, "the frame's info")
    assert client.infos[stamp].method == "absolute", client.infos[stamp].reason
    diag = client.wait_for_diagnostics(lambda d: d["prior"].startswith("released by the absolute"))
    assert str(stamp) in diag["prior"]


def test_a_30hz_stream_never_queues_and_services_are_not_blocked_by_inference(
    running, scene, mapped
):
    node, client, _ = running
    images, _, intr = scene
    queries = images[1::2]
    published: dict[int, float] = {}
    rtts: list[float] = []
    streaming = threading.Event()
    streaming.set()

    def call_services():
        while streaming.is_set():
            res, rtt = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=0))
            assert not res.success
            rtts.append(rtt)
            time.sleep(0.05)

    caller = threading.Thread(target=call_services)
    start = time.monotonic()
    caller.start()
    try:
        k = 0
        while time.monotonic() - start < STREAM_S:
            stamp = time.time_ns()
            client.publish_frame(queries[k % len(queries)], stamp, intr)
            published[stamp] = time.monotonic()
            k += 1
            time.sleep(max(0.0, start + k * PERIOD_S - time.monotonic()))
    finally:
        streaming.clear()
        caller.join()
    stream_end = time.monotonic()
    # the counters once every frame is accounted for; the input rate as reported while the
    # stream ran (after it the 5 s rate window drains, so a late message would read low)
    diag = client.wait_for_diagnostics(_idle, newer_than=stream_end)
    time.sleep(AGE_BOUND_S)
    rates = [float(d["input_rate_hz"] or 0) for d in client.diagnostics_between(start, stream_end)]
    # how many of the 30 frames a second reach the callback depends on the machine (a slow
    # fp32 CPU saw 8 Hz, faster ones > 10 Hz): the diagnostic must report a real input rate,
    # never more than was sent; that the node drops stale frames is checked below
    assert rates and 0 < max(rates) <= 30 * 1.25, rates

    with client._lock:
        answers = [
            (conversions.time_to_ns(m.header.stamp), t)
            for t, m in client.poses
            if conversions.time_to_ns(m.header.stamp) in published
        ]
    ages = np.array([t - published[s] for s, t in answers])
    stamps = [s for s, _ in answers]
    print(
        f"\n30 Hz stream: {len(published)} frames published, {len(answers)} poses; age median "
        f"{np.median(ages) * 1e3:.0f} ms, max {ages.max() * 1e3:.0f} ms; service round trip "
        f"median {np.median(rtts) * 1e3:.1f} ms, max {max(rtts) * 1e3:.1f} ms over {len(rtts)} "
        f"calls; node diagnostics {diag}"
    )
    assert len(published) >= 0.8 * STREAM_S * 30
    assert len(answers) >= 0.2 * len(published) / 3, "the node hardly localized the stream"
    assert stamps == sorted(stamps), "a pose of an older frame followed a newer one"
    # queueing would make the age grow through the stream; a one-slot mailbox keeps it flat. A
    # stall of the whole machine (seen in CI: one frame at 1.007 s while a service call took
    # 0.68 s) delays the frame in flight, not the ones after it, so one late answer is allowed.
    assert np.sum(ages >= AGE_BOUND_S) <= 1, ages
    # With the one-slot mailbox a frame waits for at most the one in flight, so its age is about
    # two processing times, three when the machine stalls; a queue would instead grow the age
    # through the stream, by the backlog of the frames the node cannot keep up with (~90 % of
    # them here, ~2.7 s over the 3 s stream).
    third = max(1, len(ages) // 3)
    margin = max(0.25, 3 * float(diag["inference_ms_median"]) / 1e3)
    assert np.median(ages[-third:]) < np.median(ages[:third]) + margin, (ages, margin)
    if len(answers) < 0.9 * len(published):
        assert int(diag["frames_dropped"]) > 0, diag
    assert float(diag["latency_ms_median"]) < AGE_BOUND_S * 1e3
    # Services are not serialized behind inference: behind it, a typical call would wait for a
    # frame's inference (~40 ms) at the least; here the median is ~5 ms. The slowest call is
    # bounded loosely: on this shared 2-core VM single calls stalled for 0.3-0.8 s together
    # with the whole process (the pose ages stalled with them), whatever the precision.
    assert len(rtts) >= 10, rtts
    assert np.median(rtts) < SERVICE_MEDIAN_S and max(rtts) < SERVICE_MAX_S, sorted(rtts)[-5:]
    assert node.alive()


COUNTERS = ("received", "dropped", "rejected", "localized", "not_localized")


def _counters(diag: dict[str, str]) -> dict[str, int]:
    return {k: int(diag[f"frames_{k}"]) for k in COUNTERS}


def _idle(diag: dict[str, str]) -> bool:
    """Every received frame is accounted for: none waits in the mailbox or is being processed."""
    c = _counters(diag)
    return c["received"] == c["dropped"] + c["rejected"] + c["localized"] + c["not_localized"]


def test_a_30hz_bag_replayed_through_the_node_is_localized_at_its_stamps(
    running, scene, mapped, tmp_path
):
    _, client, _ = running
    images, poses, intr = scene
    queries = [(images[i], poses[i]) for i in range(1, FRAMES, 2)]
    bag = tmp_path / "query_bag"
    passes = [
        SequenceSource(f"query-{k}", "query", queries, len(queries)) for k in range(BAG_PASSES)
    ]
    write_posed_bag(
        bag, passes, intr, storage="mcap", rate_hz=30.0, gap_s=0.0, topics=BagTopics(map_frame=MAP)
    )
    ground_truth = read_trajectory(bag, layout.GROUND_TRUTH_TOPIC, expected_frame=MAP)
    assert len(ground_truth) == BAG_PASSES * len(queries)
    assert np.all(np.abs(np.diff(ground_truth.stamps_ns) - 1e9 / 30) < 1)  # 30 Hz, to the ns

    before = _counters(client.wait_for_diagnostics(_idle, newer_than=time.monotonic()))
    options = PlayOptions(
        topics=(layout.IMAGE_TOPIC, layout.CAMERA_INFO_TOPIC),
        remaps={layout.IMAGE_TOPIC: "/image", layout.CAMERA_INFO_TOPIC: "/camera_info"},
        wait_for_subscribers_s=10.0,
        delay_s=0.5,  # the node's pose publisher and the recorder finish matching
        record_topic="/pose",
    )
    # the player runs on the test client's node, whose executor spins the recorder, so that it
    # keeps recording until the node has published the pose of the last frame it took
    player = Player(client.node, bag, options)
    try:
        replay = player.run()
        player.flush()
        after = client.wait_for_diagnostics(
            lambda d: _idle(d) and int(d["frames_received"]) > before["received"],
            newer_than=time.monotonic(),
        )
        localized = int(after["frames_localized"]) - before["localized"]
        client.wait_until(lambda: len(replay.recorded) >= localized, 2.0, "the last poses")
    finally:
        player.close()
    node_did = {k: v - before[k] for k, v in _counters(after).items()}
    processed = node_did["localized"] + node_did["not_localized"]
    estimate_bag = tmp_path / "estimate_bag"
    write_raw_messages(estimate_bag, "/pose", messages.POSE_STAMPED, replay.recorded)

    recorded = [
        messages.pose_from_message(msg) for _, _, _, msg in iter_messages(estimate_bag, ("/pose",))
    ]
    stamps = [stamp for _, _, stamp in recorded]
    assert replay.counts["/image"] == len(ground_truth) and not replay.stopped
    # the newest-frame policy drops frames that arrive while the model runs; of the frames the
    # node did process, each got a pose unless the localizer said NotLocalized
    assert node_did["rejected"] == 0, after["last_input_error"]
    assert len(recorded) == node_did["localized"], (node_did, len(recorded))
    assert node_did["localized"] >= LOCALIZED_SHARE * processed, node_did
    assert len(recorded) >= MIN_BAG_POSES, (node_did, len(recorded))
    assert {frame for _, frame, _ in recorded} == {MAP}
    assert set(stamps) <= set(ground_truth.stamps_ns.tolist()), "a pose stamp no image had"
    assert stamps == sorted(set(stamps)), "poses repeated or out of order"

    evaluation = evaluate_bag(
        estimate_bag, tmp_path / "eval", ground_truth_bag=bag, estimate_topic="/pose"
    )
    m = evaluation.metrics
    assert m.num_matched == len(recorded)

    # baselines on the same frames: the pose of the anchor retrieval ranks first (what the
    # model has to beat) and of the anchor nearest to the ground truth (an oracle)
    saved, _ = client.call("save_anchors", SaveAnchors.Request(path="baseline.pt"))
    assert saved.success, saved.message
    localizer = Localizer.from_checkpoint(
        default_model_path(), LocalizerConfig(map_frame=MAP, threads=1)
    )
    localizer.load(saved.path)
    retrieved = retrieval_baseline(localizer, bag, stamps)
    _, top1 = evaluate_trajectories(retrieved, ground_truth)
    assert top1.num_matched == len(recorded)
    gt = ground_truth.world_from_cam[np.searchsorted(ground_truth.stamps_ns, stamps)]
    anchors = np.stack(poses[0::2])
    gaps = np.linalg.norm(anchors[None, :, :3, 3] - gt[:, None, :3, 3], axis=2)
    oracle = anchors[np.argmin(gaps, axis=1)]
    oracle_pos = np.median(np.linalg.norm(oracle[:, :3, 3] - gt[:, :3, 3], axis=1))
    oracle_rot = np.median(rotation_error_deg(oracle[:, :3, :3], gt[:, :3, :3]))
    print(
        f"\nbag at 30 Hz: {len(ground_truth)} frames replayed in {replay.wall_s:.1f} s; the node "
        f"received {node_did['received']}, dropped {node_did['dropped']}, processed "
        f"{processed}, localized {node_did['localized']} ({len(recorded)} poses recorded, "
        f"{m.localized_fraction:.0%} of the bag's frames); latency median "
        f"{m.latency_ms.median:.0f} ms\n"
        f"median position / rotation: node {m.position_m.median:.3f} m / "
        f"{m.rotation_deg.median:.2f} deg; top retrieved anchor {top1.position_m.median:.3f} m / "
        f"{top1.rotation_deg.median:.2f} deg; nearest anchor (oracle) {oracle_pos:.3f} m / "
        f"{oracle_rot:.2f} deg"
    )
    # the nearest anchor beats the model here (module docstring): absolute bounds only
    assert m.rotation_deg.median < ROTATION_BOUND_DEG
    assert m.position_m.median < POSITION_BOUND_M


def test_diagnostics_report_the_state(running, mapped):
    _, client, _ = running
    diag = client.wait_for_diagnostics(lambda d: d["anchors"] == str(FRAMES // 2))
    for key in ("localized", "input_rate_hz", "output_rate_hz", "latency_ms_median"):
        assert key in diag
    assert int(diag["frames_received"]) >= int(diag["frames_localized"]) > 0
    assert int(diag["frames_rejected"]) == 0, diag["last_input_error"]
    # which method made the poses: counts add up to the localized frames, shares to one
    counts = {m: int(diag[f"frames_{m}"]) for m in METHODS}
    assert sum(counts.values()) == int(diag["frames_localized"]), diag
    shares = [float(diag[f"share_{m}"]) for m in (*METHODS, "not_localized")]
    assert sum(shares) == pytest.approx(1.0, abs=0.005), diag
    # the last processed frame's method, inliers and (for a relformer pose) why geometry fell
    # back; the status message names the method while frames arrive (later: "no image for")
    if diag["localized"] == "true":
        assert diag["method"] in METHODS, diag
        if diag["method"] == "relformer":
            assert diag["geometric_reason"], diag
        else:
            assert int(diag["inliers"]) >= 6 and diag["geometric_reason"] == "", diag
    else:
        assert diag["method"] == "" and diag["reason"], diag
    messages = {m for _, m in client.status_log if m.startswith("localized")}
    heads = {m.split("; ", 1)[0] for m in messages}
    assert messages and heads <= {f"localized ({m})" for m in METHODS}, messages
    # the one addition: map -> odom not published yet (no odometry before the drifting bag)
    assert all("; " not in m or f"{MAP} -> odom not published" in m for m in messages), messages
    assert diag["depth"] == "off"
    # Python's collector: the model, the ROS types and the anchors frozen (heap.settle), so a
    # full collection no longer stalls every thread for as long as it takes to visit them
    gc_state = re.match(r"(\d+) objects frozen; (\d+) full collections", diag["gc"])
    assert gc_state and int(gc_state[1]) > 10_000, diag["gc"]


def test_sigterm_shuts_down_cleanly_and_saves_the_anchors(running, mapped):
    node, client, path = running
    client.close()
    assert node.stop(signal.SIGTERM) == 0, node.log()
    payload = read_anchor_file(path)
    assert [a["id"] for a in payload["anchors"]] == list(range(1, FRAMES // 2 + 1))
    assert f"saved {FRAMES // 2} anchors to {path}" in node.log()
