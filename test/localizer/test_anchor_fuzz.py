"""Fuzzing the anchor-file reader with mutated valid files (hypothesis): whatever the mutation,
``Localizer.load`` either refuses with ``AnchorFileError`` and leaves the anchors, the map and the
id counter as they were, or loads a set that localizes a frame without an error.

Two kinds of mutation: bytes of the file (truncation, flipped or inserted bytes: the checksum or
the unpickler catches them) and fields of the payload with the checksum recomputed (what a
crafted file does: only the field checks stand between it and the buffer). Bounded: a fixed
number of derandomized examples, no example database, a deadline per example.
"""

from __future__ import annotations

import contextlib
import pathlib
import tempfile
from typing import Any

import numpy as np
import pytest
import torch
from anchor_files import anchor_state, read_payload, write_payload
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.localizer.persistence import AnchorFileError
from relformer_ros.localizer.preprocess import ImageError

CFG = LocalizerConfig(threads=1, inference_precision="fp32")
FUZZ = settings(
    max_examples=60,
    deadline=3000,  # ms per example: a load is tens of ms; the margin is for a loaded CI machine
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
RNG = np.random.default_rng(5)
IMAGES = [RNG.integers(0, 256, (120, 160, 3), dtype=np.uint8) for _ in range(4)]


def _pose(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, 0.2 * x, 1.0)
    return pose


@pytest.fixture(scope="module")
def good(tiny_model, tmp_path_factory) -> pathlib.Path:
    """A valid file: three anchors with local features, depth points on one, a map."""
    loc = Localizer(tiny_model, CFG, model_fingerprint="tiny-a")
    for i in range(3):
        depth = np.full((120, 160), 2.0) if i == 1 else None
        loc.add_anchor(IMAGES[i], _pose(0.1 * i), depth=depth)
    return loc.save(tmp_path_factory.mktemp("fuzz") / "good.pt")


@pytest.fixture(scope="module")
def target(tiny_model):
    """A localizer holding one anchor of its own; returned with its state."""
    loc = Localizer(tiny_model, CFG, model_fingerprint="tiny-a")
    loc.add_anchor(IMAGES[3], _pose(5.0))
    return loc


def _load_checked(loc: Localizer, path: pathlib.Path) -> None:
    """Load ``path``: a refusal must change nothing, a success must give a usable set."""
    before = anchor_state(loc)
    try:
        loc.load(path)
    except AnchorFileError as e:
        assert "\n" not in str(e)
        assert anchor_state(loc) == before
        return
    with contextlib.suppress(ImageError):  # a refused frame is a fine answer; a crash is not
        loc.localize(IMAGES[0])
    # back to the one-anchor state for the next example (a fresh load of a known set)
    loc.clear_anchors()
    loc.add_anchor(IMAGES[3], _pose(5.0))


# -- byte mutations ----------------------------------------------------------------------------
@st.composite
def _mutated_bytes(draw, data: bytes) -> bytes:
    kind = draw(st.sampled_from(["truncate", "flip", "insert", "overwrite"]))
    n = len(data)
    if kind == "truncate":
        return data[: draw(st.integers(0, n - 1))]
    at = draw(st.integers(0, n - 1))
    if kind == "flip":
        out = bytearray(data)
        out[at] ^= draw(st.integers(1, 255))
        return bytes(out)
    chunk = draw(st.binary(min_size=1, max_size=16))
    if kind == "insert":
        return data[:at] + chunk + data[at:]
    return data[:at] + chunk + data[at + len(chunk) :]


def test_byte_mutations_are_refused_or_harmless(good, target):
    data = good.read_bytes()

    @FUZZ
    @given(_mutated_bytes(data))
    def check(mutated: bytes) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = pathlib.Path(tmp) / "m.pt"
            path.write_bytes(mutated)
            _load_checked(target, path)

    check()


# -- field mutations with a valid checksum -----------------------------------------------------
def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key/index path below ``node`` (the checksum excluded)."""
    out = []
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for key, child in items:
        if prefix == () and key == "checksum":
            continue
        out.append((*prefix, key))
        out += _paths(child, (*prefix, key))
    return out


DTYPES = [np.float64, np.float32, np.float16, np.uint8, np.int32, np.int64, np.bool_]


def _special(dtype: torch.dtype) -> st.SearchStrategy[float]:
    """Values a crafted float field may hold, representable in ``dtype``."""
    big = float(torch.finfo(dtype).max)
    return st.sampled_from([np.nan, np.inf, -np.inf, big, -big, -1.0, 0.0])


def _tensors() -> st.SearchStrategy[torch.Tensor]:
    arrays = st.sampled_from(DTYPES).flatmap(
        lambda d: hnp.arrays(d, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
    )
    return arrays.map(lambda a: torch.from_numpy(np.ascontiguousarray(a)))


def _values() -> st.SearchStrategy[Any]:
    return st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=8),
        st.lists(st.integers(-5, 5), max_size=6),
        st.dictionaries(st.text(max_size=4), st.integers(), max_size=3),
        _tensors(),
    )


def _edited(value: Any, draw) -> Any:
    """A near miss of ``value``: a tensor with one special element, a row short, or another
    dtype; an int off by a little; else a value of any kind."""
    if isinstance(value, torch.Tensor) and value.numel() > 0:
        how = draw(st.sampled_from(["special", "shorter", "dtype", "any"]))
        if how == "special" and value.is_floating_point():
            out = value.clone()
            out.view(-1)[draw(st.integers(0, value.numel() - 1))] = draw(_special(value.dtype))
            return out
        if how == "shorter":
            return value[:-1].clone()
        if how == "dtype":
            return value.to(draw(st.sampled_from([torch.float32, torch.float64, torch.int32])))
    if isinstance(value, int) and not isinstance(value, bool) and draw(st.booleans()):
        return value + draw(st.integers(-3, 3))
    return draw(_values())


def _apply(payload: dict, path: tuple, kind: str, draw) -> None:
    *parents, key = path
    node = payload
    for p in parents:
        node = node[p]
    if kind == "delete":
        del node[key]
    elif kind == "duplicate" and isinstance(node, list):
        node.insert(key, node[key])
    else:
        node[key] = _edited(node[key], draw)


def test_field_mutations_with_a_valid_checksum_are_refused_or_harmless(good, target):
    @FUZZ
    @given(st.data())
    def check(data) -> None:
        payload = read_payload(good)
        path = data.draw(st.sampled_from(_paths(payload)), label="path")
        kind = data.draw(st.sampled_from(["replace", "replace", "delete", "duplicate"]))
        _apply(payload, path, kind, data.draw)
        with tempfile.TemporaryDirectory() as tmp:
            _load_checked(target, write_payload(payload, pathlib.Path(tmp) / "m.pt"))

    check()


def test_the_unmutated_file_loads(good, target):
    """The baseline of both properties: without a mutation the file loads and localizes."""
    fresh = Localizer(target.model, CFG, model_fingerprint="tiny-a")
    assert fresh.load(good) == 3
    fresh.localize(IMAGES[0])
