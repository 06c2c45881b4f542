"""Camera encodings beyond RGB: 16-bit colour, packed YUV 4:2:2 and Bayer mosaics, each made
here from a known RGB image the way a camera lays it out, read back by ``image_to_rgb``.

A swapped channel order, byte order or Bayer phase gives errors of tens of grey levels on these
smooth images; the right one gives the conversion's own rounding.
"""

import numpy as np
import pytest
from sensor_msgs.msg import Image

from relformer_ros.ros import conversions as cv

H, W = 48, 64
_Y, _X = np.mgrid[0:H, 0:W]
SMOOTH = np.stack([_X * 3 + 20, _Y * 4 + 10, 230 - _X * 2 - _Y], axis=2).astype(np.uint8)
"""Colour gradients (demosaicing and chroma subsampling are exact only where colour is smooth)."""


def _message(encoding: str, samples: np.ndarray, bigendian: bool = False, pad: int = 0) -> Image:
    """An Image of (H, W[, C]) samples (uint8 or uint16) with ``pad`` bytes after each row."""
    if samples.dtype == np.uint16:
        samples = samples.astype(">u2" if bigendian else "<u2")
    rows = np.ascontiguousarray(samples).reshape(samples.shape[0], -1).view(np.uint8)
    padded = np.concatenate([rows, np.full((rows.shape[0], pad), 0x5A, np.uint8)], axis=1)
    msg = Image(height=samples.shape[0], width=samples.shape[1], encoding=encoding)
    msg.is_bigendian, msg.step, msg.data = int(bigendian), padded.shape[1], padded.tobytes()
    return msg


def _inner_error(out: np.ndarray, want: np.ndarray) -> float:
    """Mean absolute error away from the border (where demosaicing extrapolates)."""
    assert out.shape == want.shape and out.dtype == np.uint8
    return float(np.abs(out.astype(int) - want)[2:-2, 2:-2].mean())


@pytest.mark.parametrize(("encoding", "order"), [("rgb16", [0, 1, 2]), ("bgr16", [2, 1, 0])])
@pytest.mark.parametrize("bigendian", [False, True])
def test_16_bit_colour_comes_back_exactly(encoding, order, bigendian):
    samples = SMOOTH[:, :, order].astype(np.uint16) * 257
    out = cv.image_to_rgb(_message(encoding, samples, bigendian, pad=2))
    np.testing.assert_array_equal(out, SMOOTH)


@pytest.mark.parametrize(("encoding", "order"), [("rgba16", [0, 1, 2]), ("bgra16", [2, 1, 0])])
def test_16_bit_colour_with_alpha(encoding, order):
    alpha = np.full((H, W, 1), 7, np.uint16)
    samples = np.concatenate([SMOOTH[:, :, order].astype(np.uint16) * 257, alpha], axis=2)
    np.testing.assert_array_equal(cv.image_to_rgb(_message(encoding, samples)), SMOOTH)


def _packed_yuv422(rgb: np.ndarray, luma_first: bool) -> np.ndarray:
    """(H, W, 2) bytes as a YUV 4:2:2 camera sends them: Y0 U Y1 V (yuyv) or U Y0 V Y1
    (uyvy) of BT.601's limited range (Y 16-235, what V4L2 cameras send); the chroma of each
    pixel pair is the pair's mean."""
    r, g, b = np.moveaxis(rgb.astype(np.float64), 2, 0)
    y = 16 + (65.481 * r + 128.553 * g + 24.966 * b) / 255
    cb = 128 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255
    cr = 128 + (112.0 * r - 93.786 * g - 18.214 * b) / 255
    u = (cb[:, 0::2] + cb[:, 1::2]) / 2
    v = (cr[:, 0::2] + cr[:, 1::2]) / 2
    chroma = np.empty_like(y)
    chroma[:, 0::2], chroma[:, 1::2] = u, v
    pairs = (y, chroma) if luma_first else (chroma, y)
    return np.round(np.stack(pairs, axis=2)).clip(0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    ("encoding", "luma_first"),
    [("yuv422", False), ("uyvy", False), ("yuv422_yuy2", True), ("yuyv", True)],
)
def test_yuv422_is_read_in_its_byte_order(encoding, luma_first):
    right = cv.image_to_rgb(_message(encoding, _packed_yuv422(SMOOTH, luma_first), pad=4))
    wrong = cv.image_to_rgb(_message(encoding, _packed_yuv422(SMOOTH, not luma_first)))
    assert _inner_error(right, SMOOTH) < 2.0
    assert _inner_error(wrong, SMOOTH) > 20.0


def test_yuv422_of_an_odd_width_is_refused():
    msg = _message("yuyv", np.zeros((4, 5, 2), np.uint8))
    with pytest.raises(cv.ConversionError, match=r"image 5x4 yuyv: YUV 4:2:2 needs an even width"):
        cv.image_to_rgb(msg)


def _mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """The (H, W) raw image of a Bayer sensor with ``pattern`` (its top-left 2 x 2, row by row)."""
    raw = np.zeros(rgb.shape[:2], rgb.dtype)
    for (dy, dx), colour in zip([(0, 0), (0, 1), (1, 0), (1, 1)], pattern, strict=True):
        raw[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(colour)]
    return raw


PATTERNS = ["rggb", "bggr", "gbrg", "grbg"]


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("bits", [8, 16])
def test_bayer_mosaics_are_demosaiced_in_their_phase(pattern, bits):
    rgb = SMOOTH if bits == 8 else SMOOTH.astype(np.uint16) * 257
    out = cv.image_to_rgb(_message(f"bayer_{pattern}{bits}", _mosaic(rgb, pattern), pad=2))
    assert _inner_error(out, SMOOTH) < 1.0
    for other in set(PATTERNS) - {pattern}:  # a sensor of another phase is visibly wrong
        assert (
            _inner_error(
                cv.image_to_rgb(_message(f"bayer_{other}{bits}", _mosaic(rgb, pattern))), SMOOTH
            )
            > 20.0
        )


def test_every_encoding_gives_a_copy_never_a_view_of_the_message():
    for encoding in cv.ENCODINGS:
        fmt = cv.pixel_format(encoding)
        width = 4
        data = bytearray(range(256)) * 2
        row = width * fmt.bytes_per_pixel
        msg = Image(height=3, width=width, encoding=encoding, step=row)
        msg.data = bytes(data[: row * 3])
        out = cv.image_to_rgb(msg)
        assert out.shape == (3, 4, 3) and out.dtype == np.uint8 and out.flags.c_contiguous
        assert not np.may_share_memory(out, np.frombuffer(msg.data, np.uint8)), encoding
