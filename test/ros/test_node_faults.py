"""relformer_localizer under bad input and crashes: a clear log line or service message, the node
keeps running and answering, the anchor buffer is unchanged; SIGKILL after save_anchors loses
nothing. add_anchor with a depth image (16UC1, 32FC1) works, a malformed one is refused.

One node process serves the module (it is replaced once, by the restart after SIGKILL).
"""

from __future__ import annotations

import math
import re
import signal
import threading
import time
import zlib

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from localizer_harness import Client, NodeProcess, module_ros_env
from relformer_interfaces.srv import AddAnchor, LoadAnchors, Localize, RemoveAnchor, SaveAnchors
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.persistence import read_anchor_file
from relformer_ros.ros import conversions

CAMERA = "camera_optical_frame"
RNG = np.random.default_rng(7)
GOOD = [RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(3)]
INTR = Intrinsics(80, 60, 70.0, 70.0, 40.0, 30.0)
TEXTURED = RNG.integers(0, 256, (120, 160, 3), dtype=np.uint8)
"""Big enough for ORB keypoints (it keeps 31 px from the border: none in 80x60)."""


def _pose(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, 0.5, 1.2)
    return pose


@pytest.fixture(scope="module")
def env_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    with module_ros_env(tmp) as env:
        yield env, tmp


def _params(tmp):
    return {
        "threads": 1,
        "anchor_file": str(tmp / "anchors.pt"),
        "anchor_directory": str(tmp),
        "camera_frame": CAMERA,
        "max_image_age_s": 10.0,
        "max_future_s": 1.0,
        "use_compressed": True,
    }


@pytest.fixture(scope="module")
def running(env_dir):
    """{"node": NodeProcess, "client": Client} (the node may be replaced by a test)."""
    env, tmp = env_dir
    state = {"node": NodeProcess(_params(tmp), env, tmp / "node-1.log"), "client": Client()}
    try:
        state["client"].wait_for_services(state["node"])
        yield state
    finally:
        state["client"].close()
        state["node"].stop()


def test_add_anchor_before_any_image_is_refused(running):
    client = running["client"]
    res = client.add_anchor(None, _pose(0.0), "map")
    assert not res.success and res.anchor_id == 0 and res.num_anchors == 0
    assert "no image in the request and none received yet on /image" in res.message
    assert client.ping() == 0


@pytest.fixture(scope="module")
def two_anchors(running):
    client = running["client"]
    for i in range(2):
        res = client.add_anchor(GOOD[i], _pose(float(i)), "map")
        assert res.success, res.message
    assert client.ping() == 2
    return client.wait_for_markers(2)


def _image(width=20, height=20, encoding="rgb8", step=None, data=None, frame=CAMERA, stamp=None):
    msg = Image(width=width, height=height, encoding=encoding)
    msg.step = 3 * width if step is None else step
    msg.data = bytes(msg.step * height) if data is None else data
    msg.header.frame_id = frame
    msg.header.stamp = conversions.ns_to_time(time.time_ns() if stamp is None else stamp)
    return msg


def _valid(frame=CAMERA, stamp=None):
    return conversions.rgb_to_image(GOOD[2], time.time_ns() if stamp is None else stamp, frame)


def _compressed(data: bytes, fmt: str = "jpeg") -> CompressedImage:
    msg = CompressedImage(format=fmt, data=data)
    msg.header.frame_id = CAMERA
    msg.header.stamp = conversions.ns_to_time(time.time_ns())
    return msg


def _huge_png_header() -> CompressedImage:
    """A few hundred bytes of PNG whose header claims 40000 x 40000 pixels (refused from the
    header, before OpenCV sees it)."""
    _, data = cv2.imencode(".png", GOOD[2][:8, :8])
    png = bytearray(data.tobytes())
    png[16:24] = (40000).to_bytes(4, "big") * 2
    png[29:33] = zlib.crc32(bytes(png[12:29])).to_bytes(4, "big")
    return _compressed(bytes(png), "png")


def _before_the_epoch() -> Image:
    msg = _valid()
    msg.header.stamp = Time(sec=-1, nanosec=0)
    return msg


def _anchor_pose(frame="map", w=1.0, x=0.0):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp = conversions.ns_to_time(time.time_ns())
    msg.pose.orientation.w, msg.pose.position.x = w, x
    return msg


def _distorted_info():
    msg = conversions.intrinsics_to_camera_info(INTR, time.time_ns(), CAMERA)
    msg.distortion_model = "fov"  # not a model ROS names, nor one the node can undistort
    msg.d = [0.1]
    return msg


def _huge_distorted_info():
    """A plausible camera of 100000 x 100000 px with a lens: its maps would take 80 GB."""
    huge = Intrinsics(100_000, 100_000, 50_000.0, 50_000.0, 50_000.0, 50_000.0)
    msg = conversions.intrinsics_to_camera_info(huge, time.time_ns(), CAMERA)
    msg.d = [-0.1, 0.0, 0.0, 0.0, 0.0]
    return msg


# (Client publisher, message factory, expected log text)
TOPIC_FAULTS = [
    pytest.param(
        "image_pub",
        lambda: _image(encoding="nv21", step=40),
        "unsupported image encoding 'nv21'",
        id="unsupported encoding",
    ),
    pytest.param(
        "image_pub",
        lambda: _image(step=30),
        "image dropped: step 30 is smaller than one row",
        id="step smaller than a row",
    ),
    pytest.param(
        "image_pub",
        lambda: _image(data=bytes(100)),
        "image dropped: data has 100 bytes, expected step*height",
        id="data size not step*height",
    ),
    pytest.param(
        "image_pub",
        lambda: _image(width=0, height=0, data=b""),
        "zero-size image: 0x0",
        id="zero-size image",
    ),
    pytest.param("image_pub", lambda: _image(width=8, height=8), "too small", id="image too small"),
    pytest.param(
        "image_pub",
        lambda: _valid(frame="other_frame"),
        "frame_id 'other_frame' is not the camera frame",
        id="wrong image frame id",
    ),
    pytest.param(
        "image_pub",
        lambda: _valid(stamp=time.time_ns() - 60 * 10**9),
        "stale stamp",
        id="stale stamp",
    ),
    pytest.param(
        "image_pub",
        lambda: _valid(stamp=time.time_ns() + 60 * 10**9),
        "stamp from the future",
        id="future stamp",
    ),
    pytest.param(
        "compressed_pub",
        lambda: _compressed(b"\xff\xd8 not a jpeg"),
        "corrupt compressed image",
        id="corrupt compressed data",
    ),
    pytest.param(
        "compressed_pub",
        _huge_png_header,
        "compressed png image 40000x40000 = 1600000000 px is above the pixel budget",
        id="huge compressed header",
    ),
    pytest.param("image_pub", _before_the_epoch, "before the epoch", id="stamp before 1970"),
    pytest.param("image_pub", lambda: _valid(stamp=0), "no stamp", id="zero stamp"),
    pytest.param(
        "compressed_pub",
        lambda: _compressed(b"x", "16UC1; compressedDepth"),
        "unsupported compressed image format",
        id="compressed depth format",
    ),
    pytest.param(
        "anchor_pose_pub",
        lambda: _anchor_pose(x=math.nan),
        "anchor_pose ignored: PoseStamped: position is not finite",
        id="NaN anchor_pose",
    ),
    pytest.param(
        "anchor_pose_pub",
        lambda: _anchor_pose(frame="odom"),
        "anchor_pose ignored: PoseStamped is in frame 'odom'",
        id="anchor_pose in another frame",
    ),
    pytest.param(
        "info_pub",
        _distorted_info,
        "camera_info ignored: distortion model 'fov' is not supported",
        id="unsupported distortion",
    ),
    pytest.param(
        "info_pub",
        _huge_distorted_info,
        "camera_info ignored: distorted camera_info 100000x100000 = 10000000000 px is above the "
        "pixel budget",
        id="distorted camera_info above the pixel budget",
    ),
]


@pytest.mark.parametrize(("attr", "make", "expected"), TOPIC_FAULTS)
def test_bad_topic_input_is_logged_and_dropped(running, two_anchors, attr, make, expected):
    node, client = running["node"], running["client"]
    start = len(node.log())
    deadline = time.monotonic() + 5.0
    while expected not in node.log()[start:]:  # best effort: republish until it arrives
        assert time.monotonic() < deadline, f"{expected!r} never logged:\n{node.log()[start:]}"
        getattr(client, attr).publish(make())
        time.sleep(0.1)
    assert node.alive()
    assert client.ping() == 2
    assert client.anchor_poses().keys() == two_anchors.keys()


def test_an_image_whose_frame_id_has_a_leading_slash_is_of_the_camera_frame(running, two_anchors):
    """tf2 ignores a leading slash (an older or bridged driver's "/camera_optical_frame"); the
    camera_frame check does too (camera_frame itself is written without one)."""
    node, client = running["node"], running["client"]
    start = len(node.log())
    deadline = time.monotonic() + 10.0
    while True:  # best effort: until a frame has been processed
        msg = _valid(frame="/" + CAMERA)
        client.image_pub.publish(msg)
        time.sleep(0.2)
        with client._lock:
            if conversions.time_to_ns(msg.header.stamp) in client.infos:
                break
        assert time.monotonic() < deadline, f"never processed:\n{node.log()}"
    assert "is not the camera frame" not in node.log()[start:]


def _process_once(node, client, msg, timeout=10.0) -> None:
    """Publish ``msg`` (best effort: again until it was processed)."""
    stamp = conversions.time_to_ns(msg.header.stamp)
    deadline = time.monotonic() + timeout
    while True:
        client.image_pub.publish(msg)
        time.sleep(0.2)
        with client._lock:
            if stamp in client.infos:
                return
        assert time.monotonic() < deadline, f"{stamp} never processed:\n{node.log()}"


def test_a_repeated_stamp_is_not_localized_twice_and_stamps_going_back_are_said(
    running, two_anchors
):
    """The same stamp again (a stream on image and image/compressed, which use_compressed
    subscribes both): dropped, counted, named; it was localized and published twice. Stamps
    that go back are taken and said once (their poses come out of order). A twin is dropped
    before it is decoded (a 40000x40000 PNG header of the frame's stamp: not read), and so is
    one that lags frames behind."""
    node, client = running["node"], running["client"]
    start = len(node.log())
    first = _valid()
    _process_once(node, client, first)
    before = client.wait_for_diagnostics(lambda d: True, newer_than=time.monotonic())
    repeat = "image dropped: the stamp of a frame taken already (one stream on image and image/"
    deadline = time.monotonic() + 10.0
    while repeat not in node.log()[start:]:
        client.image_pub.publish(first)  # the same frame again
        time.sleep(0.1)
        assert time.monotonic() < deadline, node.log()[start:]
    after = client.wait_for_diagnostics(
        lambda d: int(d["frames_rejected"]) > int(before["frames_rejected"])
    )
    assert after["last_input_error"].startswith("image: the stamp of a frame taken already"), after
    twin = _huge_png_header()  # the twin on image/compressed is dropped before it is decoded
    twin.header.stamp = first.header.stamp
    deadline = time.monotonic() + 10.0
    while f"compressed {repeat}" not in node.log()[start:]:
        client.compressed_pub.publish(twin)
        time.sleep(0.1)
        assert time.monotonic() < deadline, node.log()[start:]
    assert "pixel budget" not in node.log()[start:]
    with client._lock:
        published = [m for _, m in client.poses if m.header.stamp == first.header.stamp]
    assert len(published) <= 1
    earlier = _valid(stamp=conversions.time_to_ns(first.header.stamp) - 500_000_000)
    _process_once(node, client, earlier)
    node.wait_for_log("image stamps went back 0.500 s", start=start)
    # a compressed twin lagging frames behind (raw first, raw earlier, raw latest, then the
    # compressed first): dropped too; it was taken as stamps going back and localized again
    _process_once(node, client, _valid())
    stamp = conversions.time_to_ns(first.header.stamp)
    with client._lock:
        client.infos.pop(stamp, None)
    lagging = _compressed(cv2.imencode(".jpg", GOOD[2][:, :, ::-1])[1].tobytes())
    lagging.header.stamp = first.header.stamp
    before = client.wait_for_diagnostics(lambda d: True, newer_than=time.monotonic())
    client.wait_until(
        lambda: (
            client.compressed_pub.publish(lagging)
            or int(client.diagnostics.get("frames_rejected", 0)) > int(before["frames_rejected"])
        ),
        10.0,
        "the lagging compressed twin rejected",
    )
    assert client.diagnostics["last_input_error"].startswith(
        "compressed image: the stamp of a frame taken already"
    ), client.diagnostics
    time.sleep(1.0)
    with client._lock:
        assert stamp not in client.infos, "the lagging twin was localized again"


def test_frames_all_rejected_after_a_fix_turn_the_status_warn_at_once(running, two_anchors):
    """A driver whose clock jumped 20 s back: every frame is rejected as stale. /diagnostics
    says so within REJECTING_S (about a second); before, it said "localized" until
    lost_timeout_s (5 s) had passed without a fix."""
    node, client = running["node"], running["client"]
    _process_once(node, client, _valid())
    client.wait_for_diagnostics(lambda d: d.get("localized") == "true")
    start = time.monotonic()
    frozen = time.time_ns() - 20 * 10**9
    for i in range(90):  # 3 s at 30 Hz
        client.image_pub.publish(_valid(stamp=frozen + i * 33_000_000))
        time.sleep(1 / 30)
    with client._lock:
        said = [(t - start, m) for t, m in client.status_log if t > start]
    rejected = [t for t, m in said if m.startswith("every frame rejected for ")]
    assert rejected and rejected[0] < 3.0, said
    assert "stale stamp" in dict(said)[rejected[0]], said
    _process_once(node, client, _valid())  # a good frame: localized again
    client.wait_for_diagnostics(
        lambda d: d.get("localized") == "true", newer_than=time.monotonic() + 0.1
    )
    with client._lock:
        assert not client.diagnostic_message.startswith("every frame rejected"), client.status_log


def test_one_bad_frame_on_both_topics_is_one_rejection_not_every_frame(running, two_anchors):
    """A 1 Hz camera on image and image/compressed whose one frame comes stale on both: one
    rejection (its compressed copy is its twin), so /diagnostics never says "every frame
    rejected"; it did, the copy counted as a second frame."""
    node, client = running["node"], running["client"]
    jpeg = cv2.imencode(".jpg", GOOD[2][:, :, ::-1])[1].tobytes()

    def pair(stamp):
        raw = _valid(stamp=stamp)
        packed = _compressed(jpeg)
        packed.header.stamp = raw.header.stamp
        client.image_pub.publish(raw)
        client.compressed_pub.publish(packed)

    _process_once(node, client, _valid())
    start = time.monotonic()
    for i in range(4):  # frames 0, 2, 3 fresh, frame 1 stale (a driver's hiccup)
        pair(time.time_ns() - (20 * 10**9 if i == 1 else 0))
        time.sleep(1.0)
    with client._lock:
        said = [(t - start, m) for t, m in client.status_log if t > start]
    assert len(said) >= 3, said
    assert not [m for _, m in said if m.startswith("every frame rejected")], said


def _pose_msg(frame="map", w=1.0, position=(0.0, 0.0, 0.0)):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.orientation.w = w
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    return msg


def _add(image, pose, depth=None):
    request = AddAnchor.Request(image=image, pose=pose)
    if depth is not None:
        request.depth = depth
    return "add_anchor", request


def _depth(width=80, height=60, encoding="16UC1", data=None):
    """A 2-byte depth image for GOOD[2] (80x60): 2000 everywhere unless ``data`` is given."""
    msg = Image(width=width, height=height, encoding=encoding, step=2 * width)
    msg.data = np.full((height, width), 2000, "<u2").tobytes() if data is None else data
    msg.header.frame_id = CAMERA
    return msg


# (request factory -> (service, request), expected text of the response message)
SERVICE_FAULTS = [
    pytest.param(
        lambda: _add(_image(encoding="32FC1", step=80), _pose_msg()),
        "request image: unsupported image encoding '32FC1'",
        id="unsupported encoding",
    ),
    pytest.param(
        lambda: _add(_image(data=bytes(7)), _pose_msg()),
        "image data has 7 bytes",
        id="step/size mismatch",
    ),
    pytest.param(
        lambda: _add(_image(width=10, height=10), _pose_msg()), "too small", id="image too small"
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(w=math.nan)),
        "orientation is not finite",
        id="NaN quaternion",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(w=2.0)), "not a unit quaternion", id="non-unit quaternion"
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(position=(0.0, math.nan, 0.0))),
        "position is not finite",
        id="NaN position",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(frame="odom")),
        "PoseStamped is in frame 'odom', expected 'map'",
        id="wrong pose frame",
    ),
    pytest.param(
        lambda: _add(_valid(), PoseStamped()),
        "no pose in the request (empty frame_id) and no anchor_pose",
        id="no pose and no anchor_pose",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(), _depth(encoding="mono16")),
        "request depth: unsupported depth encoding 'mono16'; supported: 16UC1 (millimetres), "
        "32FC1 (metres)",
        id="depth: unsupported encoding",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(), _depth(data=bytes(100))),
        "request depth: depth image data has 100 bytes, expected step*height = 160*60 = 9600",
        id="depth: data size mismatch",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(), _depth(width=80, height=0, data=b"")),
        "request depth: zero-size depth image: 80x0 (16UC1)",
        id="depth: zero size",
    ),
    pytest.param(
        lambda: _add(_valid(), _pose_msg(), _depth(width=60, height=60)),
        "request depth: depth image is 60x60 (aspect 1.000), the colour image 80x60 (1.333): "
        "not aligned with it",
        id="depth: other aspect ratio",
    ),
    pytest.param(
        lambda: ("remove_anchor", RemoveAnchor.Request(anchor_id=99)),
        "no anchor with id 99",
        id="unknown anchor id",
    ),
    pytest.param(
        lambda: ("load_anchors", LoadAnchors.Request(path="nonexistent.pt")),
        "no such anchor file",
        id="missing anchor file",
    ),
    pytest.param(
        lambda: ("save_anchors", SaveAnchors.Request(path="no/such/folder/a.pt")),
        "its folder does not exist (folders are never created)",
        id="anchor path in a missing folder",
    ),
]


@pytest.mark.parametrize(("make", "expected"), SERVICE_FAULTS)
def test_bad_service_calls_are_refused_with_a_reason(running, two_anchors, make, expected):
    node, client = running["node"], running["client"]
    name, request = make()
    start = len(node.log())
    res, _ = client.call(name, request)
    assert not res.success and expected in res.message, res.message
    assert res.num_anchors == 2
    node.wait_for_log(f"{name} refused: ", start=start)
    assert node.alive() and client.ping() == 2
    assert client.anchor_poses().keys() == two_anchors.keys()


@pytest.mark.parametrize(
    ("encoding", "size"),
    [("16UC1", (160, 120)), ("32FC1", (160, 120)), ("32FC1", (80, 60))],
    ids=["16UC1", "32FC1", "32FC1 at half size"],
)
def test_add_anchor_with_a_depth_image_gives_its_keypoints_points(
    running, two_anchors, encoding, size
):
    """A wall 2 m away, half of it without readings (0 mm / NaN): the response says how many
    keypoints took a point from the depth, a share near the valid half."""
    client = running["client"]
    w, h = size
    metres = np.full((h, w), 2.0)
    metres[:, : w // 2] = 0.0 if encoding == "16UC1" else np.nan
    depth = conversions.metres_to_depth(metres, 0, CAMERA, encoding)
    image = conversions.rgb_to_image(TEXTURED, time.time_ns(), CAMERA)
    res, _ = client.call(*_add(image, _pose_msg(position=(4.0, 0.0, 0.0)), depth))
    assert res.success and res.num_anchors == 3, res.message
    found = re.search(rf"depth request \({w}x{h} {encoding}\): (\d+)/(\d+) keypoints", res.message)
    assert found, res.message
    with_depth, keypoints = int(found.group(1)), int(found.group(2))
    assert keypoints >= 20 and 0.3 * keypoints < with_depth < 0.7 * keypoints, res.message
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=res.anchor_id))
    assert removed.success and removed.num_anchors == 2
    assert client.ping() == 2 and running["node"].alive()


@pytest.mark.parametrize(
    ("fill", "warning"),
    [
        (
            2000.0,
            "WARNING: 100% of the depth readings lie outside geometry.depth_range_m [0.1, 20] m "
            "(median 2000 m): millimetres given as metres?",
        ),
        (np.nan, "WARNING: the depth image has no reading (every pixel 0, NaN or inf)"),
    ],
    ids=["millimetres as metres", "no reading"],
)
def test_add_anchor_warns_of_a_depth_that_gives_no_points(running, two_anchors, fill, warning):
    """A 32FC1 wall 2 m away written in millimetres, or all NaN: the anchor is added (its image
    and pose are fine) with no depth point, and the answer says why."""
    client = running["client"]
    depth = conversions.metres_to_depth(np.full((120, 160), fill), 0, CAMERA, "32FC1")
    image = conversions.rgb_to_image(TEXTURED, time.time_ns(), CAMERA)
    res, _ = client.call(*_add(image, _pose_msg(position=(4.0, 0.0, 0.0)), depth))
    assert res.success and res.num_anchors == 3, res.message
    assert ": 0/" in res.message and warning in res.message, res.message
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=res.anchor_id))
    assert removed.success and client.ping() == 2 and running["node"].alive()


def test_add_anchor_without_depth_says_so(running, two_anchors):
    client = running["client"]
    res, _ = client.call(*_add(_valid(), _pose_msg(position=(5.0, 0.0, 0.0))))
    assert res.success and ", depth none; WARNING: no camera_info" in res.message, res.message
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=res.anchor_id))
    assert removed.success and client.ping() == 2


def test_a_corrupt_anchor_file_is_refused_and_the_buffer_kept(running, two_anchors, env_dir):
    client = running["client"]
    bad = env_dir[1] / "corrupt.pt"
    bad.write_bytes(b"PK\x03\x04 this is not an anchor file")
    res, _ = client.call("load_anchors", LoadAnchors.Request(path=str(bad)))
    assert not res.success and "unreadable" in res.message and "unchanged" in res.message
    assert res.num_anchors == 2 and client.ping() == 2


def test_add_anchor_defaults_to_the_latest_frame_and_the_matched_anchor_pose(running, two_anchors):
    client = running["client"]
    stamp = time.time_ns()
    pose = _pose(5.0)
    msg = conversions.matrix_to_pose_stamped(pose, "map", stamp + 20_000_000)  # within 50 ms
    client.anchor_pose_pub.publish(msg)
    ok, png = cv2.imencode(".png", cv2.cvtColor(GOOD[2], cv2.COLOR_RGB2BGR))
    assert ok
    frame = _compressed(png.tobytes(), "png")
    frame.header.stamp = conversions.ns_to_time(stamp)
    deadline = time.monotonic() + 5.0
    while True:  # until the best-effort frame has arrived
        client.compressed_pub.publish(frame)
        res = client.add_anchor(None, None, "")
        if res.success or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert res.success, res.message
    assert "latest image 80x60" in res.message and "pose from anchor_pose" in res.message
    age = re.search(r"latest image 80x60, received (\d+\.\d) s ago,", res.message)
    assert age and float(age[1]) <= 5.0, res.message  # how old the frame it took was
    shown = client.wait_for_markers(3, including=[res.anchor_id])
    np.testing.assert_allclose(shown[res.anchor_id], pose, atol=1e-6)
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=res.anchor_id))
    assert removed.success and removed.num_anchors == 2


def test_sigkill_right_after_save_anchors_then_restart_restores_the_anchors(running, env_dir):
    env, tmp = env_dir
    node, client = running["node"], running["client"]
    before = client.wait_for_markers(2)
    res, _ = client.call("save_anchors", SaveAnchors.Request(path=""))  # the anchor_file
    assert res.success and res.num_anchors == 2, res.message
    assert res.path == str(tmp / "anchors.pt")
    node.proc.send_signal(signal.SIGKILL)
    assert node.wait() == -signal.SIGKILL

    with client._lock:
        client.markers = None
    running["node"] = node = NodeProcess(_params(tmp), env, tmp / "node-2.log")
    client.wait_for_services(node)
    after = client.wait_for_markers(2, timeout=10.0)
    assert after.keys() == before.keys()
    for anchor_id in before:
        np.testing.assert_allclose(after[anchor_id], before[anchor_id], atol=1e-9)
    assert client.ping() == 2
    assert "loaded 2 anchors from" in node.log()
    res = client.add_anchor(GOOD[2], _pose(3.0), "map")  # ids continue, never reused
    assert res.success and res.anchor_id == read_anchor_file(tmp / "anchors.pt")["next_id"]


def test_clear_then_load_anchors_from_the_anchor_file(running):
    client = running["client"]
    n = client.ping()
    res, _ = client.call("clear_anchors", Trigger.Request())
    assert res.success and res.message == f"removed {n} anchors"
    assert client.ping() == 0 and client.wait_for_markers(0) == {}
    res, _ = client.call("load_anchors", LoadAnchors.Request(path=""))  # the anchor_file
    assert res.success and res.num_anchors == 2, res.message
    assert sorted(client.wait_for_markers(2)) == [1, 2]


def test_an_unreadable_anchor_file_at_start_up_stops_the_node(env_dir):
    env, tmp = env_dir
    bad = tmp / "truncated.pt"
    bad.write_bytes((tmp / "anchors.pt").read_bytes()[:100])
    node = NodeProcess({**_params(tmp), "anchor_file": str(bad)}, env, tmp / "node-3.log")
    assert node.wait(timeout=60) == 2
    assert f"anchor_file cannot be loaded: {bad}: unreadable" in node.log(), node.log()
    assert "Traceback" not in node.log()
    assert bad.stat().st_size == 100  # left as it was, never saved over


def test_thirty_localize_calls_at_once_are_all_answered(running, two_anchors):
    """Operators' scripts and several clients send bursts: ROS 2's default service queue (10)
    dropped the requests past it unanswered (11 of 30 answered); the node's holds 32."""
    client = running["client"]
    req = Localize.Request(
        image=_valid(), camera_info=conversions.intrinsics_to_camera_info(INTR, 0, CAMERA)
    )
    answered = threading.Semaphore(0)
    futures = [client.clients["localize"].call_async(req) for _ in range(30)]
    for future in futures:
        future.add_done_callback(lambda _: answered.release())
    deadline = time.monotonic() + 60.0
    for _ in futures:
        left = max(deadline - time.monotonic(), 0.0)
        assert answered.acquire(timeout=left), f"{sum(f.done() for f in futures)} of 30 answered"
    assert all(f.result().message for f in futures)
    assert running["node"].alive()


def test_a_frame_of_another_size_than_the_distorted_camera_is_rejected(running):
    """With a lens in camera_info, a frame of another size cannot be undistorted: rejected by
    name (not localized through the wrong maps, no internal error); D = 0 restores the camera."""
    node, client = running["node"], running["client"]
    lens = conversions.intrinsics_to_camera_info(INTR, time.time_ns(), CAMERA)
    lens.d = [-0.2, 0.05, 0.0, 0.0, 0.0]
    client.wait_until(
        lambda: (
            client.info_pub.publish(lens)
            or "undistorted" in client.diagnostics.get("intrinsics", "")
        ),
        5.0,
        "the lens in /diagnostics",
    )
    start = len(node.log())
    expected = "image dropped: 40x30 is not of the calibrated camera 80x60 (camera_info)"
    deadline = time.monotonic() + 5.0
    while expected not in node.log()[start:]:  # best effort: republish until it arrives
        assert time.monotonic() < deadline, node.log()[start:]
        client.image_pub.publish(
            conversions.rgb_to_image(GOOD[2][:30, :40], time.time_ns(), CAMERA)
        )
        time.sleep(0.1)
    assert node.alive() and "internal error" not in node.log()[start:]
    _restore_the_modules_camera(client)


def test_warnings_of_one_kind_are_throttled_whatever_their_numbers(running):
    """A driver whose stamp froze 20 s back (each frame's age another number) and a camera_info
    flipping between two cameras at 30 Hz: a line or two each per LOG_REPEAT_S, with a count.
    Before, every stale frame logged its own line (1800 a minute at 30 Hz: the age differs),
    and every camera_info change an INFO line."""
    node, client = running["node"], running["client"]
    start = len(node.log())
    frozen = time.time_ns() - 20 * 10**9
    for i in range(60):  # 2 s at 30 Hz
        client.image_pub.publish(_valid(stamp=frozen + i * 1000))
        other = INTR if i % 2 else Intrinsics(80, 60, 90.0, 90.0, 40.0, 30.0)
        client.info_pub.publish(
            conversions.intrinsics_to_camera_info(other, time.time_ns(), CAMERA)
        )
        time.sleep(1 / 30)
    node.wait_for_log("the camera changed", start=start)
    log = node.log()[start:]
    assert 1 <= log.count("stale stamp") <= 2, log
    assert log.count("camera intrinsics:") <= 2 and log.count("the camera changed") <= 2, log
    _restore_the_modules_camera(client)


def _restore_the_modules_camera(client) -> None:
    """camera_info of INTR (D = 0) again, until /diagnostics shows it."""
    plain = conversions.intrinsics_to_camera_info(INTR, time.time_ns(), CAMERA)
    client.wait_until(
        lambda: (
            client.info_pub.publish(plain)
            or client.diagnostics.get("intrinsics", "").endswith("fy=70.0")
        ),
        5.0,
        "the module's camera in /diagnostics",
    )


def test_service_images_of_another_camera_or_frame_are_refused(running, two_anchors):
    """localize with an image of another aspect ratio than camera_info's camera (a crop, a
    portrait image) and no camera_info in the request: refused, as add_anchor and the image
    topic refuse it; it answered with a pose metres off under the 7-Scenes camera's guess and
    a σ of centimetres. A request image of another frame_id than camera_frame: refused (only
    the topics checked it)."""
    client = running["client"]
    _restore_the_modules_camera(client)
    square = conversions.rgb_to_image(GOOD[2][:, 10:70], time.time_ns(), CAMERA)  # 60x60
    res, _ = client.call("localize", Localize.Request(image=square))
    assert not res.success, res.message
    assert "the image is 60x60 but camera_info's camera is 80x60" in res.message, res.message
    assert "or give its camera_info in the request" in res.message
    with_camera = Localize.Request(
        image=square,
        camera_info=conversions.intrinsics_to_camera_info(
            Intrinsics(60, 60, 70.0, 70.0, 30.0, 30.0), 0, CAMERA
        ),
    )
    res, _ = client.call("localize", with_camera)
    assert "intrinsics are unknown" not in res.message, res.message
    other = _valid(frame="other_frame")
    for name, request in (
        ("localize", Localize.Request(image=other)),
        _add(other, _pose_msg()),
    ):
        res, _ = client.call(name, request)
        assert not res.success, res.message
        expected = "request image: frame_id 'other_frame' is not the camera frame"
        assert expected in res.message, res.message
    assert client.ping() == 2


def test_the_same_view_added_again_far_away_is_taken_with_a_warning(running, two_anchors):
    """An operator's slip (the same image again, its pose typed 5 m off): added, as before,
    but the answer and the log say which anchor shows that view and how far apart they are.
    Near it (a pose refined by 5 cm) there is no warning."""
    node, client = running["node"], running["client"]
    before = client.ping()

    def remove(anchor_id):
        res, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=anchor_id))
        assert res.success, res.message

    first = client.add_anchor(TEXTURED, _pose(0.0), "map")
    assert first.success and "WARNING" not in first.message, first.message
    far = client.add_anchor(TEXTURED, _pose(5.0), "map")
    assert far.success, far.message
    expected = f"WARNING: anchor {first.anchor_id} shows the same view (descriptor similarity 1.00)"
    assert expected in far.message and "5.00 m / 0° away" in far.message, far.message
    node.wait_for_log(expected)
    again = client.add_anchor(TEXTURED, _pose(0.0), "map")  # the first one agrees, far does not
    assert f"WARNING: anchor {far.anchor_id} shows the same view" in again.message, again.message
    remove(far.anchor_id)
    remove(again.anchor_id)
    near = client.add_anchor(TEXTURED, _pose(0.05), "map")
    assert near.success and "WARNING" not in near.message, near.message
    for anchor_id in (first.anchor_id, near.anchor_id):
        remove(anchor_id)
    assert client.ping() == before


def test_sigint_exits_cleanly(running):
    node = running["node"]
    assert node.alive()
    assert node.stop(signal.SIGINT) == 0, node.log()
    assert "shutting down" in node.log()
