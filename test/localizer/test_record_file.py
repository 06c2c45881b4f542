"""The record file (the anchor file's container since version 3): bit-exact round trips of every
dtype it holds, and every damage refused with ``RecordFileError`` before anything is allocated
beyond the file's own size."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from relformer_ros.localizer.record_file import (
    DTYPES,
    MAGIC,
    RecordFileError,
    read_header,
    read_record,
    write_record,
)


def _record() -> dict:
    g = torch.Generator().manual_seed(3)
    tensors = {
        name: (torch.randn(3, 5, generator=g) * 100).to(dtype)
        for name, dtype in DTYPES.items()
        if dtype.is_floating_point or dtype == torch.bool
    }
    tensors |= {"int64": torch.tensor([-(2**62), 0, 2**62]), "uint8": torch.arange(7).byte()}
    return {
        "format": "x",
        "n": 2**63 - 1,
        "nan": float("nan"),
        "ratio": 0.1,
        "none": None,
        "text": 'é/\\"',
        "empty": torch.zeros(0, 3),
        "scalar": torch.tensor(2.5, dtype=torch.float64),
        "strided": torch.arange(12.0).reshape(3, 4).T,  # not contiguous
        "nested": [[1, tensors], {"deep": [torch.ones(2, dtype=torch.int16)]}],
    }


def _bytes(record: dict) -> bytes:
    f = io.BytesIO()
    write_record(f, record)
    return f.getvalue()


def _read(data: bytes):
    return read_record(io.BytesIO(data), len(data))


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return (
            isinstance(b, torch.Tensor)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and torch.equal(
                a.contiguous().reshape(-1).view(torch.uint8), b.reshape(-1).view(torch.uint8)
            )
        )
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return type(a) is type(b) and a == b


def test_a_record_round_trips_bit_exact_and_tensors_are_aligned():
    record = _record()
    data = _bytes(record)
    assert data.startswith(MAGIC)
    assert _same(record, _read(data))
    header = read_header(io.BytesIO(data), len(data))
    assert all(offset % 64 == 0 for _, _, offset in header["tensors"])


def test_what_a_record_cannot_hold_is_refused_on_writing():
    complex_tensor = torch.zeros(2, dtype=torch.complex64)
    for bad in ({"__tensor__": 1}, {1: "int key"}, {"a": np.zeros(2)}, {"q": complex_tensor}):
        with pytest.raises(TypeError):
            write_record(io.BytesIO(), bad)


def _with_header(data: bytes, edit) -> bytes:
    """``data`` with its header replaced by ``edit(header)`` (the checksum no longer holds,
    but the layout checks come first)."""
    n = int.from_bytes(data[16:24], "little")
    header = json.loads(data[24 : 24 + n])
    edit(header)
    header["record"]["pad"] = ""  # room for the edit
    raw = json.dumps(header, separators=(",", ":")).encode()
    raw += b" " * (n - len(raw))  # same length: the data stays where it was
    assert len(raw) == n
    return data[:24] + raw + data[24 + n :]


def _huge(header):
    header["tensors"][0][1] = [2**40, 2**20]


def _unknown_dtype(header):
    header["tensors"][0][0] = "object"


def _overlap(header):
    header["tensors"][1][2] = 0


def _dangling(header):
    header["record"]["empty"] = {"__tensor__": 999}


@pytest.mark.parametrize(
    "damage",
    [
        lambda d: d[:-1],
        lambda d: d[: len(d) // 2],
        lambda d: d + b"\0",
        lambda d: d[:40] + bytes([d[40] ^ 1]) + d[41:],
        lambda d: d[:-40] + bytes([d[-40] ^ 1]) + d[-39:],
        lambda d: b"X" + d[1:],
        lambda d: d[:16] + (2**62).to_bytes(8, "little") + d[24:],
        lambda d: _with_header(d, _huge),
        lambda d: _with_header(d, _unknown_dtype),
        lambda d: _with_header(d, _overlap),
        lambda d: _with_header(d, _dangling),
    ],
    ids=[
        "last byte cut",
        "half cut",
        "a byte appended",
        "header byte flipped",
        "data byte flipped",
        "magic",
        "header length",
        "huge tensor",
        "unknown dtype",
        "overlapping tensors",
        "dangling reference",
    ],
)
def test_damage_is_refused(damage):
    # padded so that the overwritten header keeps its length
    data = _bytes({**_record(), "pad": " " * 64})
    with pytest.raises(RecordFileError):
        _read(damage(data))
