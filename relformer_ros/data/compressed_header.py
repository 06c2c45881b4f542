"""Width and height of a PNG or JPEG read from its header, without decoding a pixel.

A few hundred bytes of PNG can claim 20000 x 20000 pixels: a decoder would allocate the whole
image before anything can refuse it. ``read_compressed_header`` reads the PNG ``IHDR`` chunk or
the first JPEG start-of-frame (``SOFn``) segment, so the size can be judged first. Anything that
is not a PNG or a baseline/progressive/lossless JPEG with a frame header before its first scan is
an ``ImageHeaderError`` (a ``ValueError``).
"""

from __future__ import annotations

import dataclasses

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8\xff"
"""The start-of-image marker and the first byte of the next marker (what OpenCV sniffs)."""

# SOF0-SOF15 carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) share the range but do not.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# markers without a length field: TEM, RST0-RST7, SOI
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8), 0xD8})
_JPEG_EOI, _JPEG_SOS = 0xD9, 0xDA


class ImageHeaderError(ValueError):
    """The bytes are not a PNG or JPEG whose size can be read; the message says why."""


@dataclasses.dataclass(frozen=True)
class CompressedHeader:
    """What the header says: ``kind`` ("png" or "jpeg") and the size in pixels."""

    kind: str
    width: int
    height: int

    @property
    def pixels(self) -> int:
        return self.width * self.height


def read_compressed_header(data: bytes | bytearray | memoryview) -> CompressedHeader:
    """The kind and size of a PNG or JPEG (any buffer of bytes, e.g. a message's ``data``).

    Raises:
        ImageHeaderError: neither signature, a truncated or malformed header, a zero size.
    """
    view = memoryview(data).cast("B")
    if bytes(view[:8]) == PNG_SIGNATURE:
        return _png(view)
    if bytes(view[:3]) == JPEG_SOI:
        return _jpeg(view)
    raise ImageHeaderError(f"not a PNG or JPEG (starts with {bytes(view[:8]).hex(' ')})")


def _png(view: memoryview) -> CompressedHeader:
    # signature, then the IHDR chunk: length (13), "IHDR", width, height (big endian), ...
    if len(view) < 33:
        raise ImageHeaderError(f"truncated PNG: {len(view)} bytes, its IHDR needs 33")
    if bytes(view[12:16]) != b"IHDR" or int.from_bytes(view[8:12], "big") != 13:
        raise ImageHeaderError("malformed PNG: the first chunk is not a 13-byte IHDR")
    width, height = int.from_bytes(view[16:20], "big"), int.from_bytes(view[20:24], "big")
    return _sized("png", width, height)


def _jpeg(view: memoryview) -> CompressedHeader:
    i = 2  # after SOI
    n = len(view)
    while True:
        if i >= n or view[i] != 0xFF:
            raise ImageHeaderError(f"malformed JPEG: no marker at byte {i} before a frame header")
        while i < n and view[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            break
        marker = view[i]
        i += 1
        if marker in _JPEG_STANDALONE:
            continue
        if marker in (_JPEG_EOI, _JPEG_SOS):
            raise ImageHeaderError(f"malformed JPEG: marker {marker:02X} before a frame header")
        if i + 2 > n:
            break
        length = int.from_bytes(view[i : i + 2], "big")
        if length < 2:
            raise ImageHeaderError(f"malformed JPEG: segment {marker:02X} has length {length}")
        if marker in _JPEG_SOF:
            if length < 8:
                raise ImageHeaderError(f"malformed JPEG: frame header of {length} bytes")
            if i + 7 > n:
                break
            # length (2), precision (1), height (2), width (2)
            height = int.from_bytes(view[i + 3 : i + 5], "big")
            width = int.from_bytes(view[i + 5 : i + 7], "big")
            return _sized("jpeg", width, height)
        i += length
    raise ImageHeaderError(f"truncated JPEG: {n} bytes and no complete frame header")


def _sized(kind: str, width: int, height: int) -> CompressedHeader:
    if width == 0 or height == 0:
        raise ImageHeaderError(f"{kind.upper()} header gives a zero size: {width}x{height}")
    return CompressedHeader(kind, width, height)
