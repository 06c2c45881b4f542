"""Property-based tests of the image, compressed image and camera_info conversions.

Arbitrary encodings, sizes, steps and data; valid PNG/JPEG files truncated, with bytes
overwritten or their header's size rewritten; arbitrary K. Each conversion either returns what
its contract says or raises ``ConversionError``: never another exception, never an image above
the pixel budget, and never an allocation above what the budget allows (numpy's and OpenCV's
output buffers are traced by ``tracemalloc``). Deterministic (``derandomize``) and bounded:
a few seconds in all.
"""

from __future__ import annotations

import math
import tracemalloc
import zlib

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from relformer_ros.ros import conversions as cv

BUDGET = 64 * 64
"""A small pixel budget, so that mutated headers easily claim more than it."""
ALLOWED_BYTES = 16 * BUDGET + (1 << 20)
"""Most bytes a conversion may allocate: a 16-bit RGBA decode (8 B/px) and its 8-bit copies, plus
1 MiB for the input's own copies and interpreter noise."""

FUZZ = settings(
    max_examples=150,
    deadline=2000,  # ms; far above the microseconds one example takes, to survive a busy CPU
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

ENCODINGS = st.sampled_from([*cv.ENCODINGS, "nv21", "32FC1", "bayer_rggb32", "", "RGB8"])
SIZES = st.one_of(st.integers(0, 120), st.sampled_from([2**31 - 1, 2**32 - 1, 65536, 100_000]))


def _converted_within_budget(convert):
    """(result or the ConversionError, peak traced bytes); any other exception propagates."""
    tracemalloc.start()
    try:
        result = convert()
    except cv.ConversionError as exc:
        result = exc
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak <= ALLOWED_BYTES, f"{peak} bytes allocated"
    return result


def _check_rgb(out, width=None, height=None):
    assert isinstance(out, np.ndarray) and out.dtype == np.uint8 and out.ndim == 3
    assert out.shape[2] == 3 and out.flags.c_contiguous
    assert 0 < out.shape[0] * out.shape[1] <= BUDGET
    if width is not None:
        assert out.shape[:2] == (height, width)


@st.composite
def consistent_raw_images(draw):
    """Well-formed images of a known encoding, some above the budget (up to 120 x 120)."""
    width, height = draw(st.integers(1, 120)), draw(st.integers(1, 120))
    encoding = draw(st.sampled_from(cv.ENCODINGS))
    step = width * cv.pixel_format(encoding).bytes_per_pixel + draw(st.integers(0, 3))
    msg = Image(width=width, height=height, encoding=encoding, step=step)
    msg.is_bigendian = draw(st.integers(0, 1))
    msg.data = bytes(step * height)
    return msg


@st.composite
def arbitrary_raw_images(draw):
    width, height = draw(SIZES), draw(SIZES)
    encoding = draw(ENCODINGS)
    fmt = cv.pixel_format(encoding)
    row = width * (3 if fmt is None else fmt.bytes_per_pixel)
    step = draw(
        st.one_of(
            st.integers(0, 8).map(lambda pad: row + pad),  # a whole row and some padding
            st.integers(0, min(row, 400) + 8),
            st.just(2**32 - 1),
        )
    )
    consistent = step * height <= 1 << 16 and draw(st.booleans())
    size = step * height if consistent else draw(st.integers(0, 4096))
    msg = Image(width=width, height=height, encoding=encoding, step=step)
    msg.is_bigendian = draw(st.integers(0, 1))
    msg.data = draw(st.binary(min_size=size, max_size=size)) if size < 4096 else bytes(size)
    return msg


def raw_images():
    return st.one_of(arbitrary_raw_images(), consistent_raw_images())


def _should_convert(msg: Image) -> bool:
    fmt = cv.pixel_format(msg.encoding)
    if fmt is None or msg.width == 0 or msg.height == 0:
        return False
    if msg.width * msg.height > BUDGET or (fmt.even_width and msg.width % 2):
        return False
    row = msg.width * fmt.bytes_per_pixel
    return msg.step >= row and len(msg.data) == msg.step * msg.height


@FUZZ
@given(raw_images())
def test_raw_images_convert_or_raise_conversion_error(msg):
    out = _converted_within_budget(lambda: cv.image_to_rgb(msg, BUDGET))
    if _should_convert(msg):
        _check_rgb(out, msg.width, msg.height)
    else:
        assert isinstance(out, cv.ConversionError)


@st.composite
def encoded_images(draw):
    """(bytes of a valid PNG or JPEG, its width, height)."""
    width, height = draw(st.integers(1, 48)), draw(st.integers(1, 48))
    channels = draw(st.sampled_from([1, 3, 4]))
    ext = draw(st.sampled_from([".png", ".jpg"]))
    dtype = np.uint16 if ext == ".png" and draw(st.booleans()) else np.uint8
    seed = draw(st.integers(0, 2**32 - 1))
    shape = (height, width) if channels == 1 else (height, width, channels)
    image = np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, shape, dtype=dtype)
    if ext == ".jpg" and channels == 4:
        image = image[:, :, :3]
    params = [cv2.IMWRITE_JPEG_PROGRESSIVE, int(draw(st.booleans()))] if ext == ".jpg" else []
    ok, data = cv2.imencode(ext, image, params)
    assert ok
    return data.tobytes(), width, height


def _rewrite_size(data: bytes, width: int, height: int, fix_crc: bool) -> bytes:
    """``data`` with its PNG IHDR or first JPEG SOF claiming ``width`` x ``height``."""
    out = bytearray(data)
    if data.startswith(b"\x89PNG"):
        out[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
        if fix_crc:
            out[29:33] = zlib.crc32(bytes(out[12:29])).to_bytes(4, "big")
        return bytes(out)
    sof = next(
        i for i in range(2, len(data) - 1) if data[i] == 0xFF and data[i + 1] in (0xC0, 0xC2)
    )
    out[sof + 5 : sof + 9] = (height % 65536).to_bytes(2, "big") + (width % 65536).to_bytes(
        2, "big"
    )
    return bytes(out)


MUTATIONS = st.sampled_from(["none", "truncate", "overwrite", "insert", "size"])
FORMATS = st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8", "bgr8; png compressed"])


@FUZZ
@given(encoded_images(), MUTATIONS, FORMATS, st.data())
def test_compressed_images_convert_or_raise_conversion_error(encoded, mutation, fmt, data):
    payload, width, height = encoded
    if mutation == "truncate":
        payload = payload[: data.draw(st.integers(0, len(payload) - 1))]
    elif mutation == "overwrite":
        at = data.draw(st.integers(0, len(payload) - 1))
        chunk = data.draw(st.binary(min_size=1, max_size=8))
        payload = payload[:at] + chunk + payload[at + len(chunk) :]
    elif mutation == "insert":
        at = data.draw(st.integers(0, len(payload)))
        payload = payload[:at] + data.draw(st.binary(min_size=1, max_size=64)) + payload[at:]
    elif mutation == "size":
        width = data.draw(st.one_of(st.integers(0, 200), st.integers(0, 2**32 - 1)))
        height = data.draw(st.one_of(st.integers(0, 200), st.integers(0, 2**32 - 1)))
        payload = _rewrite_size(payload, width, height, data.draw(st.booleans()))
    msg = CompressedImage(format=fmt, data=payload)
    out = _converted_within_budget(lambda: cv.compressed_to_rgb(msg, BUDGET))
    if mutation == "none":
        _check_rgb(out, width, height)
    elif not isinstance(out, cv.ConversionError):
        _check_rgb(out)


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2000.0, 2000.0),
    st.sampled_from([0.0, -0.0, 1e-6, 1e9, 320.0, 585.0]),
)


@st.composite
def camera_infos(draw):
    msg = CameraInfo(width=draw(SIZES), height=draw(SIZES))
    msg.k = [
        draw(FLOATS) if draw(st.booleans()) else v for v in (585, 0, 320, 0, 585, 240, 0, 0, 1)
    ]
    if draw(st.booleans()):
        msg.d = draw(st.lists(FLOATS, max_size=8))
    msg.binning_x, msg.binning_y = draw(st.integers(0, 3)), draw(st.integers(0, 3))
    return msg


def _image_size(msg: CameraInfo) -> tuple[int, int]:
    """The size of the images a camera_info describes: its ROI (or sensor), binned."""
    window = cv.sensor_window(msg)
    return (msg.width, msg.height) if window is None else window.image_size


@FUZZ
@given(camera_infos(), st.booleans())
def test_camera_info_gives_plausible_intrinsics_or_conversion_error(msg, allow_distortion):
    try:
        intr = cv.camera_info_to_intrinsics(msg, allow_distortion=allow_distortion)
    except cv.ConversionError:
        return
    assert (intr.width, intr.height) == _image_size(msg) and intr.width > 0
    assert math.isfinite(intr.fx) and math.isfinite(intr.fy) and intr.fx > 0 and intr.fy > 0
    assert 0 <= intr.cx <= intr.width and 0 <= intr.cy <= intr.height
    lo, hi = cv.FOV_RANGE_DEG
    for f, size in ((intr.fx, intr.width), (intr.fy, intr.height)):
        assert lo <= math.degrees(2 * math.atan(size / (2 * f))) <= hi


COEFFICIENTS = st.one_of(
    st.floats(-1.0, 1.0), st.floats(-1e6, 1e6), st.sampled_from([0.0, 1e-9, -0.3, 1e300])
)


@st.composite
def distorted_infos(draw):
    """A camera of a plausible K (within BUDGET), any distortion model, any D."""
    width, height = draw(st.integers(1, 64)), draw(st.integers(1, 64))
    f = draw(st.floats(0.3, 3.0)) * width
    cx, cy = draw(st.floats(0.0, width - 1.0)), draw(st.floats(0.0, height - 1.0))
    msg = CameraInfo(width=width, height=height, k=[f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0])
    model = draw(st.sampled_from(["plumb_bob", "rational_polynomial", "equidistant", "fov", ""]))
    right = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}.get(model, 1)
    n = draw(st.sampled_from([right, right, right, 0, 1, 14]))
    msg.distortion_model = model
    msg.d = draw(st.lists(COEFFICIENTS, min_size=n, max_size=n))
    return msg


@FUZZ
@given(st.one_of(camera_infos(), distorted_infos()), st.sampled_from(["undistort", "rectified"]))
def test_camera_info_gives_a_plausible_camera_or_conversion_error(msg, images):
    """Any K, D and distortion model, raw or rectified: a pinhole camera of the message's size
    and an undistortion of that size, or ConversionError (never OpenCV's own error)."""
    _check_camera(msg, images)


@FUZZ
@given(distorted_infos())
def test_any_lens_is_undistorted_or_refused(msg):
    _check_camera(msg, "undistort")


def _check_camera(msg, images):
    try:
        intr, undistortion = cv.camera_info_to_camera(msg, images, BUDGET)
    except cv.ConversionError:
        return
    assert (intr.width, intr.height) == _image_size(msg)
    assert math.isfinite(intr.fx) and math.isfinite(intr.fy) and intr.fx > 0 and intr.fy > 0
    assert 0 <= intr.cx <= intr.width and 0 <= intr.cy <= intr.height
    if undistortion is not None:
        assert images == "undistort" and undistortion.target == intr
        out = undistortion.apply(np.zeros((intr.height, intr.width, 3), np.uint8))
        assert out.shape == (intr.height, intr.width, 3)
