"""Descriptor matching against a brute-force reference (OpenCV's matcher) and planted matches."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.geometric.features import DESCRIPTOR_SIZE, LocalFeatures
from relformer_ros.localizer.geometric.matching import match_features, match_many

CAMERA = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)


def _features(backend: str, desc: np.ndarray) -> LocalFeatures:
    kp = np.random.default_rng(0).uniform(0, 400, (len(desc), 2)).astype(np.float32)
    return LocalFeatures(backend, kp, desc, CAMERA)


def _random(backend: str, n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 256, (n, DESCRIPTOR_SIZE[backend]), dtype=np.uint8)


def _reference(q: np.ndarray, db: np.ndarray, backend: str, ratio: float) -> np.ndarray:
    """OpenCV brute force: two nearest neighbours, ratio test, then one row per column."""
    norm = cv2.NORM_HAMMING if backend == "orb" else cv2.NORM_L2
    db_in = db if backend == "orb" else db.astype(np.float32)
    q_in = q if backend == "orb" else q.astype(np.float32)
    best: dict[int, tuple[float, int]] = {}
    for m1, m2 in cv2.BFMatcher(norm).knnMatch(q_in, db_in, k=2):
        if m1.distance < ratio * m2.distance:
            held = best.get(m1.trainIdx)
            if held is None or m1.distance < held[0]:
                best[m1.trainIdx] = (m1.distance, m1.queryIdx)
    pairs = sorted((row, col) for col, (_, row) in best.items())
    return np.array(pairs, np.int64).reshape(-1, 2)


@pytest.mark.parametrize("backend", ["orb", "sift"])
def test_equals_brute_force_reference(backend):
    rng = np.random.default_rng(3)
    q = _random(backend, 300, rng)
    db = np.concatenate([q[:150], _random(backend, 250, rng)])
    noise = rng.integers(-20, 21, db[:150].shape) if backend == "sift" else 0
    if backend == "orb":
        flips = rng.random((150, 256)) < 0.08  # about 20 of 256 bits flipped
        bits = np.unpackbits(db[:150], axis=1) ^ flips
        db[:150] = np.packbits(bits, axis=1)
    else:
        db[:150] = np.clip(db[:150].astype(int) + noise, 0, 255)
    db = db[rng.permutation(len(db))]
    got = match_features(_features(backend, q), _features(backend, db), 0.85)
    np.testing.assert_array_equal(got, _reference(q, db, backend, 0.85))
    assert len(got) >= 140  # the planted pairs are found


def test_per_anchor_ratio_and_rows():
    """The same descriptor in two anchors matches both (the ratio test is per anchor); only the
    allowed rows are matched and their indices are the anchor's own."""
    rng = np.random.default_rng(5)
    q = _random("orb", 50, rng)
    a = np.concatenate([_random("orb", 30, rng), q[:20]])
    b = np.concatenate([q[:20], _random("orb", 30, rng)])
    rows_a = np.arange(20, 50)
    got_a, got_b = match_many(
        _features("orb", q), [_features("orb", a), _features("orb", b)], 0.85, [rows_a, None]
    )
    np.testing.assert_array_equal(got_a, np.stack([np.arange(20), np.arange(20) + 30], axis=1))
    np.testing.assert_array_equal(got_b, np.stack([np.arange(20), np.arange(20)], axis=1))


def test_one_to_one_keeps_the_closest_row():
    rng = np.random.default_rng(7)
    target = _random("orb", 1, rng)
    near = target.copy()
    near[0, 0] ^= 0b1  # one bit from the target
    far = target.copy()
    far[0, :2] ^= 0b111  # six bits from the target
    db = np.concatenate([target, _random("orb", 40, rng)])
    got = match_features(_features("orb", np.concatenate([far, near])), _features("orb", db), 0.85)
    np.testing.assert_array_equal(got, [[1, 0]])


def test_empty_and_mixed_inputs():
    rng = np.random.default_rng(9)
    q = _features("orb", _random("orb", 10, rng))
    empty = _features("orb", np.zeros((0, 32), np.uint8))
    assert match_features(empty, q, 0.85).shape == (0, 2)
    assert match_features(q, empty, 0.85).shape == (0, 2)
    with pytest.raises(ValueError, match="cannot match orb features with sift"):
        match_features(q, _features("sift", _random("sift", 10, rng)), 0.85)


def test_hamming_neighbours_are_exact_and_match_as_the_float_path(monkeypatch):
    """faiss's two nearest neighbours are the exact Hamming ones (checked by XOR and popcount
    here), and matching on them gives the float32 product's matches (its fallback)."""
    from relformer_ros.localizer.geometric import hamming

    rng = np.random.default_rng(11)
    q, db = _random("orb", 257, rng), _random("orb", 300, rng)
    db[:100] = q[:100] ^ (rng.random((100, 32)) < 0.03).astype(np.uint8)  # near copies
    best, d1, d2 = hamming.top_two(q, db)
    xor = np.unpackbits(q[:, None, :] ^ db[None, :, :], axis=2).sum(axis=2, dtype=np.int64)
    ranked = np.sort(xor, axis=1)
    np.testing.assert_array_equal(d1, ranked[:, 0])
    np.testing.assert_array_equal(d2, ranked[:, 1])
    np.testing.assert_array_equal(xor[np.arange(len(q)), best], ranked[:, 0])
    with pytest.raises(ValueError, match=">= 2 database rows"):
        hamming.top_two(q, db[:1])
    anchors = [_features("orb", db[:150]), _features("orb", db[150:])]
    exact = match_many(_features("orb", q), anchors, 0.85)
    monkeypatch.setattr(hamming, "available", lambda: False)
    floats = match_many(_features("orb", q), anchors, 0.85)
    assert len(exact[0]) >= 90
    for a, b in zip(exact, floats, strict=True):
        np.testing.assert_array_equal(a, b)
