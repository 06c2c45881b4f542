"""Undistortion of raw images: a scene point's dot, drawn where the distorted lens sees it, lands
where the target pinhole camera projects the point; the view has no black border; bad
calibrations are refused by name."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import DistortionError, Undistortion, undistortion_of

RAW = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
CASES = [
    ("plumb_bob", (-0.28, 0.08, 0.001, -0.0005, 0.0)),
    ("rational_polynomial", (-0.2, 0.05, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0)),
    ("equidistant", (-0.02, 0.003, 0.0, 0.0)),
]


def _points(rng: np.random.Generator, n: int = 60) -> np.ndarray:
    """Scene points in front of the camera, spread over most of its view."""
    xy = rng.uniform(-0.45, 0.45, (n, 2))
    z = rng.uniform(2.0, 6.0, n)
    return np.column_stack([xy * z[:, None], z])


def _raw_pixels(model: str, d: np.ndarray, points: np.ndarray) -> np.ndarray:
    k = RAW.K.copy()
    k[:2, 2] -= 0.5  # OpenCV's pixel centres
    zero = np.zeros(3)
    if model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(points[:, None], zero, zero, k, d)
    else:
        uv, _ = cv2.projectPoints(points, zero, zero, k, d)
    return uv.reshape(-1, 2) + 0.5  # back to Intrinsics' convention


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_dots_land_where_the_target_camera_projects_their_points(model, d):
    d = np.array(d)
    und = Undistortion.of(RAW, model, d)
    t = und.target
    points = _points(np.random.default_rng(0))
    raw_uv = _raw_pixels(model, d, points)
    want = np.column_stack(
        [t.fx * points[:, 0] / points[:, 2] + t.cx, t.fy * points[:, 1] / points[:, 2] + t.cy]
    )
    inside = np.all((want > 8) & (want < [t.width - 8, t.height - 8]), axis=1)
    inside &= np.all((raw_uv > 2) & (raw_uv < [RAW.width - 2, RAW.height - 2]), axis=1)
    assert inside.sum() > 20
    errors = []
    for uv, target_uv in zip(raw_uv[inside], want[inside], strict=True):
        raw = np.zeros((RAW.height, RAW.width), np.float32)
        cv2.circle(raw, (round(uv[0] - 0.5), round(uv[1] - 0.5)), 2, 1.0, -1)
        out = und.apply(raw)
        ys, xs = np.nonzero(out > 0.2)
        w = out[ys, xs]
        centre = np.array([np.sum(xs * w), np.sum(ys * w)]) / np.sum(w) + 0.5
        errors.append(np.linalg.norm(centre - target_uv))
    # the dot is drawn at the rounded pixel: up to 0.7 px off before the remap
    assert np.max(errors) < 1.5, np.max(errors)


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_the_view_is_cropped_to_what_the_lens_sees(model, d):
    und = Undistortion.of(RAW, model, d)
    white = np.full((RAW.height, RAW.width, 3), 255, np.uint8)
    out = und.apply(white)
    assert out.shape == white.shape and out.dtype == np.uint8
    assert np.mean(out[2:-2, 2:-2] == 255) > 0.999  # no black border
    assert und.target.width == RAW.width and und.target.height == RAW.height


def test_depth_is_remapped_without_blending():
    und = Undistortion.of(RAW, *CASES[0])
    depth = np.zeros((RAW.height, RAW.width), np.float32)
    depth[:, 320:] = 4.0
    out = und.apply(depth, nearest=True)
    assert set(np.unique(out).tolist()) <= {0.0, 4.0}


def test_the_maps_are_made_once_per_calibration():
    a = undistortion_of(RAW, "plumb_bob", CASES[0][1])
    assert undistortion_of(RAW, "plumb_bob", CASES[0][1]) is a
    assert undistortion_of(RAW, "plumb_bob", (0.0,) * 5) is not a


@pytest.mark.parametrize(
    ("model", "d", "expected"),
    [
        ("kannala_brandt", (0.0,) * 4, "'kannala_brandt' is not supported"),
        ("plumb_bob", (0.1, 0.0, 0.0), "plumb_bob needs 5 finite coefficients"),
        ("equidistant", (np.nan, 0.0, 0.0, 0.0), "equidistant needs 4 finite coefficients"),
    ],
)
def test_a_calibration_it_cannot_use_is_refused_by_name(model, d, expected):
    with pytest.raises(DistortionError, match=expected):
        Undistortion.of(RAW, model, d)


def test_an_image_of_another_size_is_refused():
    und = Undistortion.of(RAW, *CASES[0])
    with pytest.raises(DistortionError, match="is not of the calibrated camera 640x480"):
        und.apply(np.zeros((240, 320, 3), np.uint8))
