"""read_compressed_header: the size of real PNG/JPEG files (OpenCV-written) without decoding,
and a clear ImageHeaderError for everything else."""

from __future__ import annotations

import array
import zlib

import cv2
import numpy as np
import pytest

from relformer_ros.data.compressed_header import (
    CompressedHeader,
    ImageHeaderError,
    read_compressed_header,
)

RNG = np.random.default_rng(3)


def _encode(ext: str, image: np.ndarray, params: tuple[int, ...] = ()) -> bytes:
    ok, data = cv2.imencode(ext, image, list(params))
    assert ok
    return data.tobytes()


def _png_claiming(width: int, height: int) -> bytes:
    """An 8x8 PNG whose IHDR (with a valid CRC) claims ``width`` x ``height``."""
    png = bytearray(_encode(".png", np.zeros((8, 8), np.uint8)))
    png[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    png[29:33] = zlib.crc32(bytes(png[12:29])).to_bytes(4, "big")
    return bytes(png)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
@pytest.mark.parametrize(
    "shape", [(1, 1), (60, 80), (480, 640, 3), (37, 1001, 3), (300, 20, 4)], ids=str
)
def test_the_size_of_opencv_written_files(ext, shape):
    if ext == ".jpg" and len(shape) == 3 and shape[2] == 4:
        shape = shape[:2]  # JPEG has no alpha
    image = RNG.integers(0, 256, shape, dtype=np.uint8)
    header = read_compressed_header(_encode(ext, image))
    kind = "png" if ext == ".png" else "jpeg"
    assert header == CompressedHeader(kind, shape[1], shape[0])
    assert header.pixels == shape[0] * shape[1]


def test_progressive_jpeg_and_16_bit_png():
    image = RNG.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    jpeg = _encode(".jpg", image, (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    assert read_compressed_header(jpeg) == CompressedHeader("jpeg", 120, 90)
    png16 = _encode(".png", RNG.integers(0, 65536, (5, 7), dtype=np.uint16))
    assert read_compressed_header(png16) == CompressedHeader("png", 7, 5)


def test_a_frame_header_after_app_segments_and_fill_bytes():
    jpeg = _encode(".jpg", RNG.integers(0, 256, (16, 24, 3), dtype=np.uint8))
    app = b"\xff\xe1" + (2 + 5000).to_bytes(2, "big") + bytes(5000)  # a large APP1 (EXIF)
    padded = jpeg[:2] + app + b"\xff\xff\xff" + jpeg[2:]
    assert read_compressed_header(padded) == CompressedHeader("jpeg", 24, 16)


def test_any_buffer_type():
    png = _png_claiming(20000, 20000)
    for buffer in (png, bytearray(png), memoryview(png), array.array("B", png)):
        assert read_compressed_header(buffer) == CompressedHeader("png", 20000, 20000)
    assert read_compressed_header(np.frombuffer(png, np.uint8)).pixels == 400_000_000


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_every_truncation_of_the_header_is_an_error(ext):
    data = _encode(ext, RNG.integers(0, 256, (10, 12, 3), dtype=np.uint8))
    full = read_compressed_header(data)
    # the shortest prefix with the size in it
    needed = next(n for n in range(len(data)) if _readable(data[:n]))
    assert read_compressed_header(data[:needed]) == full
    for n in range(needed):
        with pytest.raises(ImageHeaderError):
            read_compressed_header(data[:n])


def _readable(data: bytes) -> bool:
    try:
        read_compressed_header(data)
    except ImageHeaderError:
        return False
    return True


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"", "not a PNG or JPEG"),
        (b"GIF89a\x01\x00\x01\x00", "not a PNG or JPEG (starts with 47 49 46"),
        (b"BM" + bytes(60), "not a PNG or JPEG"),
        (_png_claiming(0, 480), "PNG header gives a zero size: 0x480"),
        (_png_claiming(640, 480)[:12] + b"IDAT" + bytes(40), "first chunk is not a 13-byte IHDR"),
        (b"\xff\xd8\xff\xd9", "marker D9 before a frame header"),
        (b"\xff\xd8\xff\xda\x00\x08" + bytes(8), "marker DA before a frame header"),
        (b"\xff\xd8\xff\xe0\x00\x01", "segment E0 has length 1"),
        (b"\xff\xd8\xff\xe0\x00\x04ab" + b"xx", "no marker at byte 8"),
        (b"\xff\xd8\xff\xc0\x00\x11\x08\x00\x00\x01\x00\x03", "JPEG header gives a zero size"),
    ],
    ids=[
        "empty",
        "gif",
        "bmp",
        "png zero width",
        "png without IHDR",
        "jpeg end before frame",
        "jpeg scan before frame",
        "jpeg bad length",
        "jpeg garbage between segments",
        "jpeg zero height (DNL)",
    ],
)
def test_malformed_headers_say_why(data, expected):
    with pytest.raises(ImageHeaderError, match=None) as info:
        read_compressed_header(data)
    assert expected in str(info.value)
