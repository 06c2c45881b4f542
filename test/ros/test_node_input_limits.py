"""relformer_localizer's sanity limits on its input, the node as a process: a pixel budget
(``max_image_pixels``: checked from the PNG header before decoding, for depth_topic images on
arrival), zero dimensions that are named, poses beyond ``max_coordinate_m``, implausible
camera_info. A refused frame never becomes the latest frame, a refused camera_info leaves the
previous good one in force; each refusal is a clear log line and shows on /diagnostics or in the
service response; peak RSS stays bounded.

One node process serves the module, with a small pixel budget (``BUDGET``) so that images above
it are small enough for best-effort delivery.
"""

from __future__ import annotations

import math
import pathlib
import time
import zlib

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from localizer_harness import Client, NodeProcess, module_ros_env
from relformer_interfaces.srv import AddAnchor, RemoveAnchor
from sensor_msgs.msg import CompressedImage, Image

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.ros import conversions, qos

CAMERA = "camera_optical_frame"
BUDGET = 40_000
"""The node's max_image_pixels here: 200 x 200."""
RNG = np.random.default_rng(21)
GOOD = RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8)
INTR = Intrinsics(80, 60, 70.0, 70.0, 40.0, 30.0)
BOMB_SIDE = 20_000
PEAK_RSS_RATIO = 1.2
"""Peak RSS while refusing the 20000 x 20000 PNG, as a multiple of the idle RSS (issue 21)."""


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("limits")
    params = {
        "threads": 1,
        "camera_frame": CAMERA,
        "max_image_age_s": 10.0,
        "use_compressed": True,
        "max_image_pixels": BUDGET,
        "max_coordinate_m": 1e5,
        "depth_topic": "depth",
    }
    with module_ros_env(tmp) as env:
        node, client = NodeProcess(params, env, tmp / "node.log"), Client()
        try:
            client.wait_for_services(node)
            yield node, client
        finally:
            client.close()
            node.stop()


def _stamped(msg, stamp_ns=None):
    msg.header.frame_id = CAMERA
    msg.header.stamp = conversions.ns_to_time(time.time_ns() if stamp_ns is None else stamp_ns)
    return msg


def _good_frame() -> Image:
    return conversions.rgb_to_image(GOOD, time.time_ns(), CAMERA)


def _publish_until_logged(node, publish, expected: str, timeout: float = 10.0) -> str:
    """Publish (best effort) until ``expected`` is in the node's new log; that log."""
    start = len(node.log())
    deadline = time.monotonic() + timeout
    while expected not in node.log()[start:]:
        assert time.monotonic() < deadline, f"{expected!r} never logged:\n{node.log()[start:]}"
        publish()
        time.sleep(0.1)
    return node.log()[start:]


def _latest_frame_size(client) -> str | None:
    """The size of the node's latest frame as add_anchor without an image reports it (the
    anchor is removed again); None when there is none."""
    res = client.add_anchor(None, np.eye(4), "map")
    if not res.success:
        return None
    removed, _ = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=res.anchor_id))
    assert removed.success
    return res.message.split("latest image ", 1)[1].split(",", 1)[0]


def _make_good_frame_latest(node, client) -> None:
    deadline = time.monotonic() + 10.0
    client.image_pub.publish(_good_frame())
    while _latest_frame_size(client) != "80x60":
        assert time.monotonic() < deadline, f"no good frame arrived:\n{node.log_tail()}"
        client.image_pub.publish(_good_frame())
        time.sleep(0.1)


def _bomb_png(side: int = BOMB_SIDE) -> bytes:
    """A real, decodable grey PNG of ``side`` x ``side`` black pixels (~0.4 MB at 20000)."""
    return _png_chunks(side, _zeros_zlib(side + 1, side))  # each row: filter byte 0, pixels


def _zeros_zlib(row_bytes: int, rows: int) -> bytes:
    """A zlib stream of ``rows * row_bytes`` zeros, made fast: one block of rows is compressed
    once and repeated (a full flush makes each copy independent of the bytes before it)."""
    per_block = math.gcd(rows, 1000)
    chunk = bytes(row_bytes * per_block)
    deflate = zlib.compressobj(9)
    first = deflate.compress(chunk) + deflate.flush(zlib.Z_FULL_FLUSH)
    header, block = first[:2], first[2:]
    adler = 1
    for _ in range(rows // per_block):
        adler = zlib.adler32(chunk, adler)
    # an empty final block (fixed Huffman), then the checksum of all the data
    return header + block * (rows // per_block) + b"\x03\x00" + adler.to_bytes(4, "big")


def _png_chunks(side: int, idat: bytes) -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body).to_bytes(4, "big")
        return len(body).to_bytes(4, "big") + kind + body + crc

    ihdr = side.to_bytes(4, "big") * 2 + bytes([8, 0, 0, 0, 0])  # 8-bit grey
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _memory_kb(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (peak RSS) of ``pid``, kB."""
    status = pathlib.Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {key: int(fields[key].split()[0]) for key in ("VmRSS", "VmHWM")}


def test_a_20000_px_png_is_refused_from_its_header_with_bounded_memory(running):
    node, client = running
    png = _bomb_png()
    assert len(png) < 1_000_000
    _make_good_frame_latest(node, client)
    time.sleep(1.0)  # let the frames in flight settle
    idle = _memory_kb(node.pid)
    # reset the peak to the current RSS (Linux clear_refs), so that VmHWM is the peak from now
    pathlib.Path(f"/proc/{node.pid}/clear_refs").write_text("5")
    msg = _stamped(CompressedImage(format="png", data=png))
    expected = (
        f"compressed image dropped: compressed png image {BOMB_SIDE}x{BOMB_SIDE} = "
        f"{BOMB_SIDE**2} px is above the pixel budget of {BUDGET} px (max_image_pixels)"
    )
    _publish_until_logged(node, lambda: client.compressed_pub.publish(_stamped(msg)), expected)
    time.sleep(0.5)
    after = _memory_kb(node.pid)
    figures = (
        f"idle RSS {idle['VmRSS'] / 1024:.0f} MB (peak since start {idle['VmHWM'] / 1024:.0f} "
        f"MB); while refusing a {len(png) / 1e6:.2f} MB {BOMB_SIDE}x{BOMB_SIDE} PNG: peak "
        f"{after['VmHWM'] / 1024:.0f} MB ({after['VmHWM'] / idle['VmRSS']:.3f}x idle), RSS "
        f"{after['VmRSS'] / 1024:.0f} MB"
    )
    print(figures)
    assert after["VmHWM"] <= PEAK_RSS_RATIO * idle["VmRSS"], figures
    assert node.alive()
    assert _latest_frame_size(client) == "80x60"  # the good frame before it is still the latest
    diag = client.wait_for_diagnostics(lambda d: "pixel budget" in d["last_input_error"])
    assert diag["last_input_error"].startswith("compressed image: compressed png image 20000x")


def _raw(width: int, height: int, encoding: str = "rgb8", data: bytes | None = None) -> Image:
    msg = Image(width=width, height=height, encoding=encoding, step=3 * width)
    msg.data = bytes(3 * width * height) if data is None else data
    return _stamped(msg)


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (
            lambda: _raw(250, 200),
            "image dropped: 250x200 = 50000 px is above the pixel budget of 40000 px",
        ),
        (
            lambda: _raw(0, 240, data=bytes(230_400)),
            "image dropped: zero-size image: 0x240 (rgb8): width is 0 but data has 230400 bytes",
        ),
        (lambda: _raw(8, 8), "image dropped: 8x8 is too small"),
    ],
    ids=["above the pixel budget", "zero width with data", "too small for the model"],
)
def test_a_refused_frame_never_becomes_the_latest_frame(running, make, expected):
    node, client = running
    _make_good_frame_latest(node, client)
    _publish_until_logged(node, lambda: client.image_pub.publish(make()), expected)
    assert _latest_frame_size(client) == "80x60"
    assert node.alive()


def _pose_msg(x: float = 0.0) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "map"
    msg.pose.orientation.w, msg.pose.position.x = 1.0, x
    return msg


def _depth(width: int, height: int) -> Image:
    msg = Image(width=width, height=height, encoding="16UC1", step=2 * width)
    msg.data = np.full((height, width), 2000, "<u2").tobytes()
    return _stamped(msg)


@pytest.mark.parametrize(
    ("request_fields", "expected"),
    [
        (
            lambda: {"image": _raw(250, 200), "pose": _pose_msg()},
            "request image: image 250x200 = 50000 px is above the pixel budget of 40000 px "
            "(max_image_pixels)",
        ),
        (
            lambda: {"image": _raw(0, 240, data=bytes(230_400)), "pose": _pose_msg()},
            "request image: zero-size image: 0x240 (rgb8): width is 0 but data has 230400 bytes",
        ),
        (
            lambda: {"image": _good_frame(), "pose": _pose_msg(x=1e12)},
            "request pose: PoseStamped: position x = 1e+12 m is beyond max_coordinate_m 100000 m",
        ),
        (
            lambda: {"image": _good_frame(), "pose": _pose_msg(), "depth": _depth(400, 300)},
            "request depth: depth image 400x300 = 120000 px is above the pixel budget of 40000 px "
            "(max_image_pixels)",
        ),
    ],
    ids=["image above the budget", "zero width with data", "pose 1e12 m away", "depth above"],
)
def test_add_anchor_refuses_input_beyond_the_limits(running, request_fields, expected):
    node, client = running
    _make_good_frame_latest(node, client)  # a latest frame that a zero width must not fall to
    before = client.ping()
    res, _ = client.call("add_anchor", AddAnchor.Request(**request_fields()))
    assert not res.success and res.message == expected, res.message
    assert res.num_anchors == before and client.ping() == before
    node.wait_for_log(f"add_anchor refused: {expected}")


def _info(**k_values: float):
    msg = conversions.intrinsics_to_camera_info(INTR, time.time_ns(), CAMERA)
    k = dict(zip(("fx", "cx", "fy", "cy"), (msg.k[0], msg.k[2], msg.k[4], msg.k[5]), strict=True))
    k.update(k_values)
    msg.k = [k["fx"], 0.0, k["cx"], 0.0, k["fy"], k["cy"], 0.0, 0.0, 1.0]
    return msg


GOOD_INTRINSICS = "80x60 fx=70.0 fy=70.0"


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (
            lambda: _info(fx=1e9),
            "camera_info ignored: horizontal field of view 4.584e-06 deg (K: fx = 1e+09 px over "
            "80 px) is outside [1, 179] deg",
        ),
        (
            lambda: _info(fy=1e-6),
            "camera_info ignored: vertical field of view 180 deg (K: fy = 1e-06 px",
        ),
        (
            lambda: _info(cx=-5000.0),
            "camera_info ignored: principal point cx = -5000 (K) lies outside the 80x60 image",
        ),
        (lambda: _info(fx=math.nan), "camera_info ignored: K has non-finite values"),
        (lambda: _info(fy=0.0), "camera_info ignored: K focal lengths must be positive"),
    ],
    ids=["fx 1e9", "fy 1e-6", "cx -5000", "fx NaN", "fy 0"],
)
def test_an_implausible_camera_info_is_refused_and_the_good_one_kept(running, make, expected):
    node, client = running
    deadline = time.monotonic() + 10.0
    while True:  # the good camera_info in force first (best effort: republished until it is)
        client.info_pub.publish(_info())
        try:
            diag = client.wait_for_diagnostics(
                lambda d: d["intrinsics"] == GOOD_INTRINSICS, timeout=1.5
            )
            break
        except AssertionError:
            assert time.monotonic() < deadline, node.log_tail()
    refused = int(diag["inputs_refused"])
    _publish_until_logged(node, lambda: client.info_pub.publish(make()), expected)
    since = time.monotonic()
    diag = client.wait_for_diagnostics(
        lambda d: int(d["inputs_refused"]) > refused, newer_than=since
    )
    said = expected.removeprefix("camera_info ignored: ")  # not "camera_info: camera_info ..."
    assert diag["last_input_error"].startswith(f"camera_info: {said}"), diag["last_input_error"]
    assert diag["intrinsics"] == GOOD_INTRINSICS
    assert node.alive()


def test_an_anchor_pose_beyond_max_coordinate_is_refused(running):
    node, client = running
    msg = _pose_msg(x=-2e5)
    msg.header.stamp = conversions.ns_to_time(time.time_ns())
    expected = "anchor_pose ignored: PoseStamped: position x = -200000 m is beyond max_coordinate_m"
    _publish_until_logged(node, lambda: client.anchor_pose_pub.publish(msg), expected)
    diag = client.wait_for_diagnostics(lambda d: d["last_input_error"].startswith("anchor_pose"))
    assert "beyond max_coordinate_m" in diag["last_input_error"]
    assert node.alive()


def test_a_depth_image_above_the_budget_is_refused_on_arrival(running):
    node, client = running
    publisher = client.node.create_publisher(Image, "depth", qos.SENSOR_QOS)
    expected = f"depth image ignored: 400x300 = 120000 px is above the pixel budget of {BUDGET} px"
    _publish_until_logged(node, lambda: publisher.publish(_depth(400, 300)), expected)
    diag = client.wait_for_diagnostics(lambda d: d["last_input_error"].startswith("depth image"))
    assert diag["depth"].startswith("/depth: 0 images received"), diag["depth"]
    assert node.alive()


def test_the_bomb_png_is_a_real_png():
    """The PNG above is what OpenCV would decode, its zlib stream exact: checked at small sizes."""
    decoded = cv2.imdecode(np.frombuffer(_bomb_png(300), np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.shape == (300, 300) and not decoded.any()
    assert zlib.decompress(_zeros_zlib(2001, 2000)) == bytes(2001 * 2000)


def _publish_camera_info_until_known(client) -> None:
    client.info_pub.publish(_info())
    deadline = time.monotonic() + 10.0
    while client.diagnostics.get("intrinsics") != GOOD_INTRINSICS:
        assert time.monotonic() < deadline, client.diagnostics.get("intrinsics")
        client.info_pub.publish(_info())
        time.sleep(0.1)


def test_add_anchor_refuses_an_image_of_another_size_than_camera_infos(running):
    """Before: success with "intrinsics none (resize + centre crop)": the anchor took the
    7-Scenes camera for good (a real 1536x1024 set: 0.209 m off instead of 0.014 m, 3 of 4
    poses beyond 5σ)."""
    _node, client = running
    _publish_camera_info_until_known(client)
    before = client.ping()
    square = RNG.integers(0, 256, (40, 40, 3), dtype=np.uint8)
    res = client.add_anchor(square, np.eye(4), "map")
    assert not res.success and res.num_anchors == before, res.message
    assert res.message == (
        "the image is 40x40 but camera_info's camera is 80x60, another aspect ratio: its "
        "intrinsics are unknown; send an image of camera_info's camera (at its size or scaled)"
    )
    res = client.add_anchor(RNG.integers(0, 256, (30, 40, 3), dtype=np.uint8), np.eye(4), "map")
    assert res.success and "intrinsics 40x30 fx=35.0 fy=35.0" in res.message, res.message
    assert client.add_anchor(GOOD, np.eye(4), "map").success  # camera_info's size is taken


def test_a_frame_of_another_aspect_than_camera_infos_is_rejected_on_arrival(running):
    """Before: with no anchors such frames were processed as "no anchors" without a word, and
    became the latest frame; only once anchors existed did the localizer refuse them."""
    node, client = running
    _publish_camera_info_until_known(client)
    _make_good_frame_latest(node, client)
    square = conversions.rgb_to_image(GOOD[:, :60].copy(), time.time_ns(), CAMERA)
    expected = "image dropped: 60x60 is not of camera_info's camera 80x60 (another aspect ratio)"
    _publish_until_logged(node, lambda: client.image_pub.publish(square), expected)
    diag = client.wait_for_diagnostics(lambda d: "another aspect" in d["last_input_error"])
    assert diag["last_input_error"] == expected.replace(" dropped", "")
    assert _latest_frame_size(client) == "80x60"
    half = conversions.rgb_to_image(GOOD[::2, ::2].copy(), time.time_ns(), CAMERA)
    client.image_pub.publish(half)  # the same camera scaled (40x30) is still taken
    deadline = time.monotonic() + 10.0
    while _latest_frame_size(client) != "40x30":
        assert time.monotonic() < deadline, node.log_tail()
        client.image_pub.publish(
            conversions.rgb_to_image(GOOD[::2, ::2].copy(), time.time_ns(), CAMERA)
        )
        time.sleep(0.1)
    assert node.alive()
