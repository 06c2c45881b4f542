"""A file of one nested record — dicts, lists, numbers, strings, None and tensors — that is
written and read without pickle: a JSON header, the tensors' raw bytes, a SHA-256 at the end.

Layout::

    MAGIC (16 bytes) | header length n (8 bytes, little-endian) | header (n bytes, UTF-8 JSON)
    | zeros up to a multiple of 64 | the tensors' bytes, each starting at a multiple of 64
    (zeros between) | SHA-256 of every byte before it (32 bytes)

The header is ``{"record": ..., "tensors": [[dtype, shape, offset], ...]}``: the record with
each tensor replaced by ``{"__tensor__": i}``, and per tensor its dtype name, shape and offset
from the start of the data (the first byte after the header's padding). Reading checks the
layout against the file's size before it allocates anything (a file cannot make the reader
allocate more than its own size), every byte against the SHA-256, and runs no code the file
names. Writing and reading pass the tensors' memory straight to the file and the hash, which
release the GIL; of a 220 MB record of 1,000 anchors, about a quarter of a second is Python
(walking the record and its ~1 MB JSON header).
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import IO, Any

import numpy as np
import torch

MAGIC = b"RELFORMER-RECORD"
ALIGN = 64
TENSOR_KEY = "__tensor__"
DIGEST_SIZE = 32
DTYPES = {
    str(d).removeprefix("torch."): d
    for d in (
        torch.bool,
        torch.uint8,
        torch.int8,
        torch.int16,
        torch.int32,
        torch.int64,
        torch.float16,
        torch.bfloat16,
        torch.float32,
        torch.float64,
    )
}

_DTYPE_SET = frozenset(DTYPES.values())
_SCALARS = frozenset((bool, int, float, str))
_ZEROS = bytes(ALIGN)


class RecordFileError(ValueError):
    """Not a record file, or a damaged one (the message never quotes the file's bytes)."""


def _pad(position: int) -> int:
    return -position % ALIGN


def _bytes_of(t: torch.Tensor) -> np.ndarray:
    """The tensor's memory as a flat uint8 array (a view; bf16 through int16)."""
    bits = t.view(torch.int16) if t.dtype == torch.bfloat16 else t
    return bits.numpy().reshape(-1).view(np.uint8)


def _encode(value: Any, tensors: list[torch.Tensor]) -> Any:
    kind = type(value)  # exact types first (an anchor file's record is ~40,000 values)
    if value is None or kind in _SCALARS:
        return value
    if kind is dict or (kind is not list and isinstance(value, dict)):
        if TENSOR_KEY in value or not all(isinstance(k, str) for k in value):
            raise TypeError(f"record dict keys must be strings other than {TENSOR_KEY!r}")
        return {k: _encode(v, tensors) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_encode(v, tensors) for v in value]
    if isinstance(value, torch.Tensor):
        if value.dtype not in _DTYPE_SET:
            raise TypeError(f"a record file cannot hold a {value.dtype} tensor")
        tensors.append(value.detach().cpu().contiguous())
        return {TENSOR_KEY: len(tensors) - 1}
    if isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"a record file cannot hold a {type(value).__name__}")


class _HashedWriter:
    """Writes to ``f`` and feeds the SHA-256; pieces under ``SMALL`` bytes (padding, small
    tensors) are gathered and written together, so a record of ~10,000 tensors takes a few
    hundred calls into the file and the hash instead of ~20,000."""

    SMALL = 1 << 16

    def __init__(self, f: IO[bytes]) -> None:
        self._f, self.digest, self._small = f, hashlib.sha256(), bytearray()

    def put(self, data: Any) -> None:
        if len(data) < self.SMALL:
            self._small += memoryview(data)
            if len(self._small) >= self.SMALL:
                self.flush()
            return
        self.flush()
        self.digest.update(data)
        self._f.write(data)

    def zeros(self, n: int) -> None:
        self.put(_ZEROS[:n] if n <= len(_ZEROS) else bytes(n))

    def flush(self) -> None:
        if self._small:
            self.digest.update(self._small)
            self._f.write(self._small)
            self._small = bytearray()


def write_record(f: IO[bytes], record: Any) -> None:
    """Write ``record`` to the binary file ``f`` (at its start)."""
    tensors: list[torch.Tensor] = []
    encoded = _encode(record, tensors)
    table, offset = [], 0
    for t in tensors:
        offset += _pad(offset)
        table.append([str(t.dtype).removeprefix("torch."), list(t.shape), offset])
        offset += t.numel() * t.element_size()
    header = json.dumps({"record": encoded, "tensors": table}, separators=(",", ":")).encode()
    out = _HashedWriter(f)
    out.put(MAGIC)
    out.put(len(header).to_bytes(8, "little"))
    out.put(header)
    out.zeros(_pad(len(MAGIC) + 8 + len(header)))
    position = 0
    for t, (_, _, start) in zip(tensors, table, strict=True):
        out.zeros(start - position)
        data = _bytes_of(t)
        out.put(data)
        position = start + len(data)
    out.flush()
    f.write(out.digest.digest())


def is_record_file(f: IO[bytes]) -> bool:
    """Whether ``f`` (at its start) begins with this format's magic bytes."""
    return f.read(len(MAGIC)) == MAGIC


def read_header(f: IO[bytes], size: int) -> dict[str, Any]:
    """The parsed header of the record file ``f`` of ``size`` bytes (positioned after it)."""
    if f.read(len(MAGIC)) != MAGIC:
        raise RecordFileError("not a record file")
    raw = f.read(8)
    n = int.from_bytes(raw, "little") if len(raw) == 8 else -1
    if n < 0 or len(MAGIC) + 8 + n + DIGEST_SIZE > size:
        raise RecordFileError("truncated header")
    try:
        header = json.loads(f.read(n))
    except (UnicodeDecodeError, ValueError):
        raise RecordFileError("malformed header") from None
    if not isinstance(header, dict) or set(header) != {"record", "tensors"}:
        raise RecordFileError("malformed header")
    return header


def _layout(table: Any, data_size: int) -> list[tuple[torch.dtype, tuple[int, ...], int, int]]:
    """(dtype, shape, offset, nbytes) per tensor, checked: known dtypes, aligned increasing
    offsets, and the last tensor ending exactly where the data ends."""
    if not isinstance(table, list):
        raise RecordFileError("malformed tensor table")
    out, end = [], 0
    for entry in table:
        try:
            name, shape, offset = entry
            dtype = DTYPES[name]
            shape = tuple(int(s) for s in shape if isinstance(s, int) and s >= 0)
            if len(shape) != len(entry[1]) or not isinstance(offset, int):
                raise ValueError
        except (KeyError, TypeError, ValueError):
            raise RecordFileError("malformed tensor table") from None
        nbytes = math.prod(shape) * dtype.itemsize
        if offset < end or offset % ALIGN or offset + nbytes > data_size:
            raise RecordFileError("tensor table does not fit the file")
        out.append((dtype, shape, offset, nbytes))
        end = offset + nbytes
    if end != data_size:
        raise RecordFileError("tensor table does not fit the file")
    return out


def read_record(f: IO[bytes], size: int) -> Any:
    """The record of the file ``f`` (at its start) of ``size`` bytes; RecordFileError when it
    is not one or is damaged (checksum, layout, truncation)."""
    header = read_header(f, size)
    start = f.tell() + _pad(f.tell())
    layout = _layout(header["tensors"], size - DIGEST_SIZE - start)
    f.seek(0)
    digest = hashlib.sha256(f.read(start))
    tensors, position = [], 0
    for dtype, shape, offset, nbytes in layout:
        digest.update(f.read(offset - position))
        t = torch.empty(shape, dtype=dtype)
        view = _bytes_of(t)
        if f.readinto(view) != nbytes:
            raise RecordFileError("truncated")
        digest.update(view)
        tensors.append(t)
        position = offset + nbytes
    if f.read(DIGEST_SIZE + 1) != digest.digest():
        raise RecordFileError("checksum mismatch")
    return _decode(header["record"], tensors)


def _decode(value: Any, tensors: list[torch.Tensor]) -> Any:
    if isinstance(value, dict):
        if set(value) == {TENSOR_KEY}:
            i = value[TENSOR_KEY]
            if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < len(tensors):
                raise RecordFileError("a tensor reference is out of range")
            return tensors[i]
        return {k: _decode(v, tensors) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, tensors) for v in value]
    return value
