"""ROS message conversions: every image encoding, camera info, poses at the quaternion edge."""

import math
import zlib

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.message_edge import QUAT_NORM_TOL
from relformer_ros.geometry import poses, rotations
from relformer_ros.ros import conversions as cv

RNG = np.random.default_rng(7)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
STAMP_NS = 1_767_225_600_123_456_789


def _image(encoding, pixels, pad=0, bigendian=0):
    h, w = pixels.shape[:2]
    rows = np.ascontiguousarray(pixels).reshape(h, -1).view(np.uint8)
    padded = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=bigendian)
    msg.step = padded.shape[1]
    msg.data = padded.tobytes()
    return msg


def _gray3(gray8):
    return np.repeat(gray8[:, :, None], 3, axis=2)


@pytest.mark.parametrize("pad", [0, 3])
@pytest.mark.parametrize(
    "encoding, pixels",
    [
        ("rgb8", RGB),
        ("bgr8", RGB[:, :, ::-1]),
        ("8UC3", RGB[:, :, ::-1]),
        ("rgba8", np.dstack([RGB, np.full(RGB.shape[:2], 9, np.uint8)])),
        ("bgra8", np.dstack([RGB[:, :, ::-1], np.full(RGB.shape[:2], 9, np.uint8)])),
        ("8UC4", np.dstack([RGB[:, :, ::-1], np.full(RGB.shape[:2], 9, np.uint8)])),
    ],
)
def test_colour_encodings_give_rgb_with_padded_step(encoding, pixels, pad):
    out = cv.image_to_rgb(_image(encoding, pixels, pad))
    assert out.dtype == np.uint8 and out.shape == (5, 7, 3) and out.flags.c_contiguous
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize("encoding", ["mono8", "8UC1"])
@pytest.mark.parametrize("pad", [0, 1])
def test_mono8_is_replicated_to_three_channels(encoding, pad):
    gray = RGB[:, :, 0]
    np.testing.assert_array_equal(cv.image_to_rgb(_image(encoding, gray, pad)), _gray3(gray))


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
@pytest.mark.parametrize("bigendian", [0, 1])
@pytest.mark.parametrize("pad", [0, 2, 3])
def test_mono16_both_endiannesses_scaled_full_range(encoding, bigendian, pad):
    gray = RGB[:, :, 1]
    values = gray.astype(np.uint16) * 257  # mono8 stored as 16 bit comes back exactly
    pixels = values.astype(">u2" if bigendian else "<u2")
    out = cv.image_to_rgb(_image(encoding, pixels, pad, bigendian))
    np.testing.assert_array_equal(out, _gray3(gray))


def test_mono16_scaling_known_values():
    v = np.array([0, 128, 129, 257, 32896, 65535], dtype=np.uint16)
    np.testing.assert_array_equal(cv.mono16_to_mono8(v), [0, 0, 1, 1, 128, 255])
    every = np.arange(65536, dtype=np.uint16)
    np.testing.assert_array_equal(
        cv.mono16_to_mono8(every), ((every.astype(np.int64) + 128) // 257).astype(np.uint8)
    )


def test_big_endian_flag_matters_for_mono16():
    pixels = np.full((2, 2), 0x00FF, dtype=">u2")  # big-endian bytes 00 FF
    assert cv.image_to_rgb(_image("mono16", pixels, bigendian=1))[0, 0, 0] == 1
    assert cv.image_to_rgb(_image("mono16", pixels, bigendian=0))[0, 0, 0] == 254  # 0xFF00


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_rgb_to_image_round_trip_colour(encoding):
    msg = cv.rgb_to_image(RGB, STAMP_NS, "camera_optical_frame", encoding)
    assert (msg.encoding, msg.width, msg.height) == (encoding, 7, 5)
    assert msg.step == 7 * (4 if "a" in encoding else 3)
    assert msg.header.frame_id == "camera_optical_frame"
    assert cv.time_to_ns(msg.header.stamp) == STAMP_NS
    np.testing.assert_array_equal(cv.image_to_rgb(msg), RGB)


@pytest.mark.parametrize("encoding", ["mono8", "mono16"])
def test_rgb_to_image_round_trip_grey(encoding):
    gray = cv2.cvtColor(RGB, cv2.COLOR_RGB2GRAY)
    msg = cv.rgb_to_image(RGB, Time(sec=3, nanosec=4), "cam", encoding)
    assert msg.header.stamp == Time(sec=3, nanosec=4)
    np.testing.assert_array_equal(cv.image_to_rgb(msg), _gray3(gray))


def test_unsupported_encoding_is_named():
    with pytest.raises(cv.ConversionError, match="unsupported image encoding 'nv21'"):
        cv.image_to_rgb(_image("nv21", RGB))
    with pytest.raises(cv.ConversionError, match="cannot write image encoding 'rgb16'"):
        cv.rgb_to_image(RGB, 0, "cam", "rgb16")


def test_step_smaller_than_a_row():
    msg = _image("rgb8", RGB)
    msg.step = 20
    msg.data = bytes(20 * 5)
    with pytest.raises(cv.ConversionError, match=r"step 20 is smaller than one row.*= 21 B"):
        cv.image_to_rgb(msg)


def test_data_size_not_step_times_height():
    msg = _image("rgb8", RGB, pad=1)
    msg.data = bytes(len(msg.data) - 1)
    with pytest.raises(cv.ConversionError, match=r"109 bytes, expected step\*height = 22\*5 = 110"):
        cv.image_to_rgb(msg)


def test_zero_size_image():
    with pytest.raises(cv.ConversionError, match="zero-size image: 0x0"):
        cv.image_to_rgb(Image(encoding="rgb8"))
    with pytest.raises(cv.ConversionError, match="zero-size"):
        cv.rgb_to_image(np.zeros((0, 4, 3), np.uint8), 0, "cam")


def test_rgb_to_image_rejects_wrong_array():
    with pytest.raises(cv.ConversionError, match=r"\(H, W, 3\) uint8"):
        cv.rgb_to_image(RGB.astype(np.float32), 0, "cam")


def _compressed(fmt, data):
    msg = CompressedImage(format=fmt)
    msg.data = bytes(data)
    return msg


@pytest.mark.parametrize("fmt", ["png", "rgb8; png compressed bgr8", "bgr8; compressed png"])
def test_png_is_lossless(fmt):
    ok, data = cv2.imencode(".png", RGB[:, :, ::-1])
    assert ok
    np.testing.assert_array_equal(cv.compressed_to_rgb(_compressed(fmt, data)), RGB)


def test_compressed_from_rgb8_keeps_channel_order():
    ok, data = cv2.imencode(".png", RGB)  # the payload is in RGB order, as the format says
    assert ok
    out = cv.compressed_to_rgb(_compressed("rgb8; png compressed rgb8", data))
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize("fmt", ["jpeg", "jpg", "rgb8; jpeg compressed bgr8"])
def test_jpeg_decodes_close(fmt):
    smooth = np.zeros((16, 16, 3), np.uint8)
    smooth[..., 0] = 200
    smooth[..., 2] = 40
    ok, data = cv2.imencode(".jpg", smooth[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    out = cv.compressed_to_rgb(_compressed(fmt, data))
    assert out.shape == (16, 16, 3) and np.abs(out.astype(int) - smooth).max() <= 4


def test_compressed_grey_and_16_bit_png():
    gray = RGB[:, :, 2]
    _, data = cv2.imencode(".png", gray)
    np.testing.assert_array_equal(
        cv.compressed_to_rgb(_compressed("mono8; png", data)), _gray3(gray)
    )
    _, data = cv2.imencode(".png", gray.astype(np.uint16) * 257)
    np.testing.assert_array_equal(cv.compressed_to_rgb(_compressed("png", data)), _gray3(gray))


def test_corrupt_and_empty_compressed_data():
    with pytest.raises(cv.ConversionError, match=r"corrupt compressed image.*'jpeg'"):
        cv.compressed_to_rgb(_compressed("jpeg", b"\xff\xd8 this is not a jpeg"))
    with pytest.raises(cv.ConversionError, match="has no data"):
        cv.compressed_to_rgb(_compressed("png", b""))


def test_compressed_header_claiming_a_huge_image_is_a_conversion_error():
    # a 40000 x 40000 PNG header in a few hundred bytes: OpenCV raises cv2.error (it refuses
    # more than 2^30 pixels), which must not escape as anything but a ConversionError
    _, data = cv2.imencode(".png", RGB)
    png = bytearray(data.tobytes())
    png[16:24] = (40000).to_bytes(4, "big") * 2
    png[29:33] = zlib.crc32(bytes(png[12:29])).to_bytes(4, "big")
    with pytest.raises(cv.ConversionError, match=r"refused by OpenCV.*pixels"):
        cv.compressed_to_rgb(_compressed("png", bytes(png)))


@pytest.mark.parametrize("fmt", ["tiff", "16UC1; compressedDepth png", ""])
def test_unsupported_compressed_format(fmt):
    with pytest.raises(cv.ConversionError, match="unsupported compressed image format"):
        cv.compressed_to_rgb(_compressed(fmt, b"\x00"))


INTR = Intrinsics(640, 480, 585.0, 586.0, 320.0, 240.0)


def test_camera_info_round_trip_and_half_pixel_convention():
    msg = cv.intrinsics_to_camera_info(INTR, STAMP_NS, "camera_optical_frame")
    assert (msg.width, msg.height, msg.distortion_model) == (640, 480, "plumb_bob")
    k = np.asarray(msg.k).reshape(3, 3)
    # ROS puts pixel centres on integers, Intrinsics on half-integers
    np.testing.assert_allclose(k, [[585, 0, 319.5], [0, 586, 239.5], [0, 0, 1]])
    np.testing.assert_allclose(np.asarray(msg.p).reshape(3, 4)[:, :3], k)
    np.testing.assert_allclose(np.asarray(msg.r), np.eye(3).reshape(-1))
    assert list(msg.d) == [0.0] * 5
    assert cv.time_to_ns(msg.header.stamp) == STAMP_NS
    assert cv.camera_info_to_intrinsics(msg) == INTR


def test_camera_info_distortion_rejected_unless_allowed():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.d = [0.1, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(cv.ConversionError, match=r"distortion.*plumb_bob.*0\.1"):
        cv.camera_info_to_intrinsics(msg)
    assert cv.camera_info_to_intrinsics(msg, allow_distortion=True) == INTR


def test_camera_of_raw_images_is_the_undistorted_one():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    assert cv.camera_info_to_camera(msg, "undistort") == (INTR, None)  # D = 0: nothing to do
    msg.d = [-0.3, 0.1, 0.0, 0.0, 0.0]
    camera, undistortion = cv.camera_info_to_camera(msg, "undistort")
    assert undistortion is not None and undistortion.raw == INTR
    assert camera == undistortion.target and camera.fx < INTR.fx  # cropped: no black border
    _, same = cv.camera_info_to_camera(msg, "undistort")
    assert same is undistortion  # computed once per calibration (camera_info comes each frame)


def test_a_fisheye_with_zero_coefficients_is_undistorted():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.distortion_model, msg.d = "equidistant", [0.0] * 4  # r = f * theta: no pinhole
    camera, undistortion = cv.camera_info_to_camera(msg, "undistort")
    assert undistortion is not None and camera == undistortion.target != INTR


def test_a_lens_whose_view_leaves_the_raw_image_is_refused_by_its_share():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.d = [0.0, 0.0, 0.5, 0.5, 0.0]  # tangential terms of another camera
    match = r"plumb_bob \[0.0, 0.0, 0.5, 0.5, 0.0\]: 30 % of the undistorted view lies outside"
    with pytest.raises(cv.ConversionError, match=match):
        cv.camera_info_to_camera(msg, "undistort")


def test_hostile_calibrations_are_refused_before_any_work():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.d = [0.0] * 15
    with pytest.raises(cv.ConversionError, match=r"D has 15 coefficients \(at most 14\)"):
        cv.camera_info_to_camera(msg, "undistort")
    wide = Intrinsics(33_000, 64, 16_000.0, 64.0, 16_500.0, 32.0)  # within 2.1 M px
    msg = cv.intrinsics_to_camera_info(wide, 0, "cam")
    msg.d = [-0.1, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(cv.ConversionError, match=r"33000x64: sides must be <= 8192 px"):
        cv.camera_info_to_camera(msg, "undistort", 4_000_000)


def test_camera_of_rectified_images_is_p():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.d = [-0.3, 0.1, 0.0, 0.0, 0.0]  # the raw lens, which rectified images no longer have
    p = np.asarray(msg.p).reshape(3, 4)
    p[0, 0], p[1, 1], p[0, 2] = 500.0, 501.0, 300.0
    msg.p = p.reshape(-1)
    camera, undistortion = cv.camera_info_to_camera(msg, "rectified")
    assert undistortion is None
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (500.0, 501.0, 300.5, INTR.cy)
    msg.p = [0.0] * 12  # an uncalibrated driver: K's camera
    assert cv.camera_info_to_camera(msg, "rectified") == (INTR, None)
    msg.p = [1e9, 0, 320, 0, 0, 1e9, 240, 0, 0, 0, 1, 0]
    with pytest.raises(cv.ConversionError, match="horizontal field of view"):
        cv.camera_info_to_camera(msg, "rectified")


@pytest.mark.parametrize(
    ("model", "d", "match"),
    [
        ("fov", [0.1], "distortion model 'fov' is not supported"),
        ("plumb_bob", [0.1, 0.0], r"plumb_bob takes 4 or 5 finite coefficients .*got \[0.1, 0.0\]"),
        ("equidistant", [0.1, 0.0, 0.0, 0.0, 0.1], "equidistant takes 4"),
        ("plumb_bob", [-1e6, 0, 0, 0, 0], "% of the undistorted view lies outside the raw image"),
    ],
)
def test_raw_images_of_a_lens_that_cannot_be_undistorted_are_refused(model, d, match):
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.distortion_model, msg.d = model, d
    with pytest.raises(cv.ConversionError, match=match):
        cv.camera_info_to_camera(msg, "undistort")


def test_binned_and_windowed_images_get_their_own_camera():
    """K is of the full sensor; the images are its ROI, binned (REP 104, image_geometry)."""
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.binning_x = msg.binning_y = 2
    assert cv.camera_info_to_intrinsics(msg) == INTR.scaled(320, 240)
    msg.binning_x = msg.binning_y = 0
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = 160, 120, 320, 240
    centre = cv.camera_info_to_intrinsics(msg)
    assert (centre.width, centre.height, centre.fx, centre.fy) == (320, 240, INTR.fx, INTR.fy)
    assert (centre.cx, centre.cy) == (INTR.cx - 160, INTR.cy - 120)
    msg.binning_x = msg.binning_y = 2  # the ROI, binned: pixel corners stay aligned
    binned = cv.camera_info_to_intrinsics(msg)
    assert binned == Intrinsics(160, 120, INTR.fx / 2, INTR.fy / 2, centre.cx / 2, centre.cy / 2)
    msg.d = [-0.2, 0.05, 0.0, 0.0, 0.0]  # D is of normalized coordinates: the same lens
    camera, undistortion = cv.camera_info_to_camera(msg, "undistort")
    assert undistortion.raw == binned and camera.width == 160
    full = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    full.roi.width, full.roi.height = 640, 480  # the whole sensor spelled out
    assert cv.camera_info_to_intrinsics(full) == INTR


@pytest.mark.parametrize("images", ["undistort", "rectified"])
def test_the_bag_tools_read_a_windowed_camera_info_as_the_node_does(images):
    """The same CameraInfo bytes, read by rosbags (bag baseline, eval) and by the node."""
    from rclpy.serialization import serialize_message

    from relformer_ros.bags import messages

    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = 100, 60, 480, 360
    msg.binning_x = msg.binning_y = 2
    msg.d = [-0.2, 0.05, 0.0, 0.0, 0.0]
    msg.p[0] = msg.p[5] = 0.8 * INTR.fx  # a rectified camera of its own
    node_camera, node_lens = cv.camera_info_to_camera(msg, images)
    bag_msg = messages.deserialize(serialize_message(msg), messages.CAMERA_INFO)
    bag_camera, bag_lens = messages.camera_from_camera_info_message(bag_msg, images)
    assert (bag_camera.width, bag_camera.height) == (240, 180)
    assert bag_camera == node_camera
    assert (bag_lens is None) == (node_lens is None) == (images == "rectified")
    if bag_lens is not None:
        assert bag_lens.raw == node_lens.raw


def test_camera_info_errors():
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    bad_k = CameraInfo(width=640, height=480)
    with pytest.raises(cv.ConversionError, match="focal lengths must be positive"):
        cv.camera_info_to_intrinsics(bad_k)
    msg.width = 0
    with pytest.raises(cv.ConversionError, match="size must be positive"):
        cv.camera_info_to_intrinsics(msg)
    msg.width = 640
    msg.roi.width, msg.roi.height = 100, 100  # a corner of the sensor: K's centre is not in it
    with pytest.raises(cv.ConversionError, match=r"cx = 319.5 \(K with ROI 100x100\+0\+0, binn"):
        cv.camera_info_to_intrinsics(msg)
    msg.roi.x_offset = 600
    with pytest.raises(cv.ConversionError, match=r"ROI 100x100\+600\+0 of the 640x480 sensor is"):
        cv.camera_info_to_intrinsics(msg)
    msg.roi.width, msg.roi.height, msg.roi.x_offset = 0, 0, 0
    msg.binning_x = 1000
    with pytest.raises(cv.ConversionError, match="binning 1000x1 leaves no pixel"):
        cv.camera_info_to_intrinsics(msg)
    msg.binning_x = 0
    k = np.asarray(msg.k).copy()
    k[1] = 2.0  # skew
    msg.k = k
    with pytest.raises(cv.ConversionError, match="must be"):
        cv.camera_info_to_intrinsics(msg)


def _random_pose(rng):
    q = rng.normal(size=4)
    return poses.pose_from_quat_translation(q / np.linalg.norm(q), rng.normal(size=3))


def test_pose_round_trip_random():
    rng = np.random.default_rng(0)
    for _ in range(20):
        world_from_cam = _random_pose(rng)
        msg = cv.matrix_to_pose_stamped(world_from_cam, "map", STAMP_NS)
        assert msg.pose.orientation.w >= 0
        back, frame, stamp = cv.pose_stamped_to_matrix(msg, expected_frame="map")
        np.testing.assert_allclose(back, world_from_cam, atol=1e-12)
        assert (frame, stamp) == ("map", STAMP_NS)


def test_quaternion_order_at_the_edge_is_xyzw():
    s = math.sqrt(0.5)
    yaw90 = poses.make_pose(rotations.quat_to_matrix(np.array([s, 0, 0, s])), np.array([1, 2, 3]))
    msg = cv.matrix_to_pose_stamped(yaw90, "map", 0)
    o = msg.pose.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], [0, 0, s, s], atol=1e-12)
    assert (msg.pose.position.x, msg.pose.position.y, msg.pose.position.z) == (1, 2, 3)
    incoming = PoseStamped()
    incoming.header.frame_id = "map"
    incoming.pose.orientation.z, incoming.pose.orientation.w = s, s  # 90 deg about z
    R = cv.pose_stamped_to_matrix(incoming)[0][:3, :3]
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def _pose_msg(x=0.0, qw=1.0, qx=0.0, frame="map"):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x = x
    msg.pose.orientation.w, msg.pose.orientation.x = qw, qx
    return msg


def test_a_leading_slash_of_a_pose_frame_is_ignored_as_for_images():
    """``/map`` (ROS 1 tools, bridges) was refused as "in frame '/map', expected 'map'" while
    an image's ``/camera`` matched ``camera``."""
    _, frame, _ = cv.pose_stamped_to_matrix(_pose_msg(frame="/map"), expected_frame="map")
    assert frame == "map"
    with pytest.raises(cv.ConversionError, match="has an empty frame_id"):
        cv.pose_stamped_to_matrix(_pose_msg(frame="/"), expected_frame="map")


def test_near_unit_quaternion_is_normalised_within_tolerance():
    T, _, _ = cv.pose_stamped_to_matrix(_pose_msg(qw=1.0 + 0.5 * QUAT_NORM_TOL))
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"qw": 2.0}, r"not a unit quaternion.*norm 2 \(tolerance 0.001\)"),
        ({"qw": 0.0}, "not a unit quaternion"),
        ({"qw": 1.0 + 2 * QUAT_NORM_TOL}, "not a unit quaternion"),
        ({"qw": float("nan")}, "orientation is not finite"),
        ({"x": float("inf")}, "position is not finite"),
        ({"frame": "odom"}, "PoseStamped is in frame 'odom', expected 'map'"),
        ({"frame": ""}, "empty frame_id"),
    ],
)
def test_bad_poses_are_rejected_with_the_reason(kwargs, match):
    with pytest.raises(cv.ConversionError, match=match):
        cv.pose_stamped_to_matrix(_pose_msg(**kwargs), expected_frame="map")


def test_matrix_to_pose_rejects_non_rigid():
    with pytest.raises(cv.ConversionError, match="not orthonormal"):
        cv.matrix_to_pose_stamped(np.diag([2.0, 1, 1, 1]), "map", 0)
    with pytest.raises(cv.ConversionError, match=r"\(4, 4\)"):
        cv.matrix_to_pose_stamped(np.eye(3), "map", 0)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(cv.ConversionError, match="NaN or inf"):
        cv.matrix_to_pose_stamped(bad, "map", 0)


def test_covariance_layout_is_row_major_ros_order():
    a = np.arange(36, dtype=np.float64).reshape(6, 6)
    cov = a + a.T  # symmetric, distinct off-diagonal pairs
    world_from_cam = _random_pose(np.random.default_rng(1))
    msg = cv.matrix_to_pose_with_covariance(world_from_cam, cov, "map", STAMP_NS)
    flat = np.asarray(msg.pose.covariance)
    assert flat.shape == (36,)
    for i in range(6):
        for j in range(6):
            assert flat[6 * i + j] == cov[i, j]
    assert flat[0] == cov[0, 0] and flat[35] == cov[5, 5]  # var(x), var(rotZ)
    assert flat[3] == cov[0, 3]  # cov(x, rotX)
    back, frame, stamp = cv.pose_stamped_to_matrix(msg, "map")
    np.testing.assert_allclose(back, world_from_cam, atol=1e-12)
    assert (frame, stamp) == ("map", STAMP_NS)


@pytest.mark.parametrize(
    "cov, match",
    [
        (np.eye(3), r"\(6, 6\)"),
        (np.full((6, 6), np.nan), "non-finite"),
        (np.triu(np.ones((6, 6))), "not symmetric"),
        (-np.eye(6), "negative variances"),
    ],
)
def test_bad_covariance(cov, match):
    with pytest.raises(cv.ConversionError, match=match):
        cv.matrix_to_pose_with_covariance(np.eye(4), cov, "map", 0)


def test_stamp_helpers():
    t = cv.ns_to_time(STAMP_NS)
    assert (t.sec, t.nanosec) == (1_767_225_600, 123_456_789)
    assert cv.time_to_ns(t) == STAMP_NS
    assert cv.time_to_ns(cv.ns_to_time(0)) == 0
    with pytest.raises(cv.ConversionError, match="non-negative"):
        cv.ns_to_time(-1)
    with pytest.raises(cv.ConversionError, match="int32"):
        cv.ns_to_time(2**31 * 10**9)
    # an image stamped before the epoch is bad input, not a pose to publish later
    with pytest.raises(cv.ConversionError, match="before the epoch"):
        cv.time_to_ns(Time(sec=-1, nanosec=500))


DEPTH_M = np.array([[0.5, 1.25, 0.0], [np.nan, 3.0, 65.0]], dtype=np.float32)
"""Depth in metres with no readings (0, NaN) and a far one (beyond 16UC1's 65.534 m)."""


@pytest.mark.parametrize("pad", [0, 2])
@pytest.mark.parametrize("bigendian", [0, 1])
def test_16uc1_depth_is_millimetres_with_zero_as_no_reading(pad, bigendian):
    mm = np.array([[500, 1250, 0], [0, 3000, 65535]], dtype=">u2" if bigendian else "<u2")
    out = cv.depth_to_metres(_image("16UC1", mm, pad, bigendian))
    assert out.dtype == np.float32 and out.shape == (2, 3)
    np.testing.assert_allclose(out, [[0.5, 1.25, 0.0], [0.0, 3.0, 65.535]], rtol=1e-6)


@pytest.mark.parametrize("pad", [0, 4])
@pytest.mark.parametrize("bigendian", [0, 1])
def test_32fc1_depth_is_metres_with_nan_inf_and_negative_as_no_reading(pad, bigendian):
    m = np.array([[0.5, np.nan, -1.0], [np.inf, 3.0, 0.0]], dtype=">f4" if bigendian else "<f4")
    out = cv.depth_to_metres(_image("32FC1", m, pad, bigendian))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[0.5, 0.0, 0.0], [0.0, 3.0, 0.0]])


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_metres_to_depth_round_trip(encoding):
    msg = cv.metres_to_depth(DEPTH_M, STAMP_NS, "cam", encoding)
    assert (msg.width, msg.height, msg.encoding, msg.header.frame_id) == (3, 2, encoding, "cam")
    assert cv.time_to_ns(msg.header.stamp) == STAMP_NS
    out = cv.depth_to_metres(msg)
    expected = np.where(np.isfinite(DEPTH_M), DEPTH_M, 0.0)
    if encoding == "16UC1":  # millimetres; 65 m fits (65000 mm)
        np.testing.assert_allclose(out, expected, atol=5e-4)
    else:
        np.testing.assert_array_equal(out, expected)
    with pytest.raises(cv.ConversionError, match="use 16UC1 or 32FC1"):
        cv.metres_to_depth(DEPTH_M, STAMP_NS, "cam", "mono16")


@pytest.mark.parametrize(
    ("msg", "size", "match"),
    [
        (
            _image("mono16", np.zeros((2, 3), "<u2")),
            None,
            r"unsupported depth encoding 'mono16'; supported: 16UC1 \(millimetres\), 32FC1",
        ),
        (_image("rgb8", RGB), None, "unsupported depth encoding 'rgb8'"),
        (Image(width=3, height=0, encoding="16UC1", step=6), None, "zero-size depth image: 3x0"),
        (
            Image(width=3, height=2, encoding="16UC1", step=6, data=bytes(10)),
            None,
            r"depth image data has 10 bytes, expected step\*height = 6\*2 = 12",
        ),
        (
            Image(width=3, height=2, encoding="32FC1", step=6, data=bytes(12)),
            None,
            "depth image step 6 is smaller than one row: 3 px x 1 ch x 4 B = 12 B",
        ),
        (
            _image("16UC1", np.zeros((64, 64), "<u2")),
            (640, 480),
            r"depth image is 64x64 \(aspect 1.000\), the colour image 640x480 \(1.333\): not "
            "aligned",
        ),
    ],
)
def test_bad_depth_images_are_named(msg, size, match):
    with pytest.raises(cv.ConversionError, match=match):
        cv.depth_to_metres(msg, size)


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_a_depth_image_rescaled_to_whole_pixels_is_aligned_and_a_crop_is_not(encoding):
    """One rule with the colour frames' (``intrinsics.same_view``): a pixel of rounding per
    side. Before, 1e-3 of the width / height ratio refused a 640x427 depth for a 1536x1024
    colour image (the height rounded), which the same camera's colour frames were taken at."""
    for (w, h), colour in (((640, 427), (1536, 1024)), ((1280, 720), (1920, 1080))):
        out = cv.depth_to_metres(cv.metres_to_depth(np.ones((h, w)), 0, "d", encoding), colour)
        assert out.shape == (h, w)
    for (w, h), colour in (((640, 476), (640, 480)), ((1920, 1088), (1920, 1080))):
        msg = cv.metres_to_depth(np.ones((h, w)), 0, "d", encoding)
        with pytest.raises(cv.ConversionError, match=rf"depth image is {w}x{h} .*not aligned"):
            cv.depth_to_metres(msg, colour)
    tiny = cv.metres_to_depth(np.ones((4, 4)), 0, "d", encoding)  # "a view" within a pixel
    with pytest.raises(cv.ConversionError, match=r"depth image 4x4 is too small \(sides must"):
        cv.depth_to_metres(tiny, (640, 480))


def test_only_a_default_image_is_empty():
    assert cv.is_empty(Image())
    assert not cv.is_empty(Image(width=0, height=4))
    assert not cv.is_empty(Image(data=b"\x00"))
    assert not cv.is_empty(cv.metres_to_depth(DEPTH_M, 0, "cam"))


# -- sanity limits: pixel budget, zero sizes, implausible cameras, far poses ----------------------
BUDGET = 9_123_840  # the node's default max_image_pixels


def _png_claiming(width, height):
    _, data = cv2.imencode(".png", RGB)
    png = bytearray(data.tobytes())
    png[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    png[29:33] = zlib.crc32(bytes(png[12:29])).to_bytes(4, "big")
    return bytes(png)


def test_a_raw_image_above_the_budget_is_refused_before_its_data_is_read():
    # the size alone decides: the (short) data is not looked at
    msg = Image(width=20000, height=20000, encoding="rgb8", step=60000, data=bytes(16))
    with pytest.raises(
        cv.ConversionError,
        match=r"image 20000x20000 = 400000000 px is above the pixel budget of 9123840 px "
        r"\(max_image_pixels\)",
    ):
        cv.image_to_rgb(msg, BUDGET)
    small = _image("rgb8", RGB)
    np.testing.assert_array_equal(cv.image_to_rgb(small, 35), RGB)  # 7x5 = 35: at the budget
    with pytest.raises(cv.ConversionError, match="7x5 = 35 px is above the pixel budget of 34"):
        cv.image_to_rgb(small, 34)


def test_a_compressed_image_above_the_budget_is_refused_from_its_header():
    msg = _compressed("png", _png_claiming(20000, 20000))
    with pytest.raises(
        cv.ConversionError, match=r"compressed png image 20000x20000 = 400000000 px is above"
    ):
        cv.compressed_to_rgb(msg, BUDGET)
    _, jpeg = cv2.imencode(".jpg", RGB)
    with pytest.raises(cv.ConversionError, match="compressed jpeg image 7x5 = 35 px is above"):
        cv.compressed_to_rgb(_compressed("jpeg", jpeg), 34)
    assert cv.compressed_to_rgb(_compressed("jpeg", jpeg), 35).shape == (5, 7, 3)


def test_a_compressed_payload_must_be_png_or_jpeg_whatever_the_format_says():
    _, bmp = cv2.imencode(".bmp", RGB)  # OpenCV would decode it (and any size it claims)
    with pytest.raises(cv.ConversionError, match=r"corrupt compressed image.*not a PNG or JPEG"):
        cv.compressed_to_rgb(_compressed("jpeg", bmp))


@pytest.mark.parametrize(
    ("width", "height", "data", "match"),
    [
        (0, 240, bytes(230_400), r"zero-size image: 0x240 \(rgb8\): width is 0 but data has "),
        (320, 0, bytes(9), r"zero-size image: 320x0 \(rgb8\): height is 0 but data has 9 bytes"),
        (0, 0, b"", r"zero-size image: 0x0 \(rgb8\): width and height are 0$"),
    ],
)
def test_a_zero_dimension_is_named(width, height, data, match):
    msg = Image(width=width, height=height, encoding="rgb8", step=3 * width, data=data)
    with pytest.raises(cv.ConversionError, match=match):
        cv.image_to_rgb(msg, BUDGET)


def test_a_depth_image_above_the_budget_is_refused():
    msg = Image(width=4000, height=3000, encoding="16UC1", step=8000, data=b"")
    with pytest.raises(cv.ConversionError, match="depth image 4000x3000 = 12000000 px is above"):
        cv.depth_to_metres(msg, (640, 480), BUDGET)


def _info(fx=585.0, fy=586.0, cx=319.5, cy=239.5, width=640, height=480):
    msg = cv.intrinsics_to_camera_info(INTR, 0, "cam")
    msg.width, msg.height = width, height
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    return msg


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"fx": 1e9},
            r"horizontal field of view 3.667e-05 deg \(K: fx = 1e\+09 px over 640 px\) is ",
        ),
        (
            {"fy": 1e-6},
            r"vertical field of view 180 deg \(K: fy = 1e-06 px over 480 px\) is outside",
        ),
        ({"fx": 1.0}, r"horizontal field of view 179.6 deg .* is outside \[1, 179\] deg"),
        ({"cx": -5000.0}, r"principal point cx = -5000 \(K\) lies outside the 640x480 image"),
        ({"cy": 480.0}, r"principal point cy = 480 \(K\) lies outside"),
        ({"fx": 0.0}, "focal lengths must be positive"),
        ({"fy": -585.0}, "focal lengths must be positive"),
        ({"fx": math.inf}, "non-finite"),
        ({"cy": math.nan}, "non-finite"),
    ],
)
def test_an_implausible_camera_info_is_refused(kwargs, match):
    with pytest.raises(cv.ConversionError, match=match):
        cv.camera_info_to_intrinsics(_info(**kwargs))


def test_plausible_camera_infos_at_the_edges():
    assert cv.camera_info_to_intrinsics(_info(cx=-0.5, cy=479.5)).cx == 0.0
    # a 170-degree fisheye-like and a 2-degree telephoto pinhole are fine
    wide = 640 / (2 * math.tan(math.radians(85)))
    assert cv.camera_info_to_intrinsics(_info(fx=wide, fy=wide * 480 / 640 * 1.3))
    assert cv.camera_info_to_intrinsics(_info(fx=18_000.0, fy=13_000.0))


def test_a_pose_beyond_max_coordinate_is_refused():
    msg = PoseStamped()
    msg.header.frame_id = "map"
    msg.pose.orientation.w = 1.0
    msg.pose.position.y = -1e12
    with pytest.raises(
        cv.ConversionError,
        match=r"PoseStamped: position y = -1e\+12 m is beyond max_coordinate_m 100000 m",
    ):
        cv.pose_stamped_to_matrix(msg, "map", 1e5)
    msg.pose.position.y = -1e5  # at the limit
    assert cv.pose_stamped_to_matrix(msg, "map", 1e5)[0][1, 3] == -1e5
    msg.pose.position.y = -1e12
    assert cv.pose_stamped_to_matrix(msg)[0][1, 3] == -1e12  # no limit given
