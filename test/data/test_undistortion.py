"""Undistortion of raw images: a scene point's dot, drawn where the distorted lens sees it, lands
where the target pinhole camera projects the point; the view has no black border; bad
calibrations are refused by name."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import (
    MAX_FOV_DEG,
    MAX_PIXEL_ASPECT,
    DistortionError,
    Undistortion,
    _undistortion_or_error,
    distortion_mode,
    needs_undistortion,
    undistortion_of,
)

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


def _raw_pixels(model: str, d: np.ndarray, points: np.ndarray, raw: Intrinsics = RAW) -> np.ndarray:
    k = raw.K.copy()
    k[:2, 2] -= 0.5  # OpenCV's pixel centres
    zero = np.zeros(3)
    if model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(points[:, None], zero, zero, k, d)
    else:
        uv, _ = cv2.projectPoints(points, zero, zero, k, d)
    return uv.reshape(-1, 2) + 0.5  # back to Intrinsics' convention


def _dot_errors(und: Undistortion, points: np.ndarray) -> np.ndarray:
    """Pixel distances between each point's dot, drawn where the raw lens sees it and
    undistorted, and the point's projection by the target camera."""
    raw, t = und.raw, und.target
    raw_uv = _raw_pixels(und.model, np.array(und.coefficients), points, raw)
    want = np.column_stack(
        [t.fx * points[:, 0] / points[:, 2] + t.cx, t.fy * points[:, 1] / points[:, 2] + t.cy]
    )
    inside = np.all((want > 8) & (want < [t.width - 8, t.height - 8]), axis=1)
    inside &= np.all((raw_uv > 2) & (raw_uv < [raw.width - 2, raw.height - 2]), axis=1)
    assert inside.sum() > 20
    errors = []
    for uv, target_uv in zip(raw_uv[inside], want[inside], strict=True):
        image = np.zeros((raw.height, raw.width), np.float32)
        cv2.circle(image, (round(uv[0] - 0.5), round(uv[1] - 0.5)), 2, 1.0, -1)
        out = und.apply(image)
        ys, xs = np.nonzero(out > 0.2)
        w = out[ys, xs]
        centre = np.array([np.sum(xs * w), np.sum(ys * w)]) / np.sum(w) + 0.5
        errors.append(np.linalg.norm(centre - target_uv))
    return np.array(errors)


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_dots_land_where_the_target_camera_projects_their_points(model, d):
    errors = _dot_errors(Undistortion.of(RAW, model, d), _points(np.random.default_rng(0)))
    # the dot is drawn at the rounded pixel: up to 0.7 px off before the remap
    assert np.max(errors) < 1.5, np.max(errors)


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_each_target_pixel_samples_the_raw_pixel_its_ray_hits_to_a_twentieth_of_a_pixel(model, d):
    """A raw image whose values are their own x and y coordinates (OpenCV's, centres on
    integers), undistorted: each target pixel holds where the lens sees that pixel's ray."""
    und = Undistortion.of(RAW, model, d)
    t = und.target
    v, u = np.mgrid[0 : RAW.height, 0 : RAW.width].astype(np.float32)
    got = np.stack([und.apply(u), und.apply(v)], axis=-1)
    rng = np.random.default_rng(4)
    pixels = np.column_stack(
        [rng.integers(20, t.width - 20, 200), rng.integers(20, t.height - 20, 200)]
    )
    centres = pixels + 0.5  # Intrinsics' convention
    rays = np.column_stack(
        [(centres[:, 0] - t.cx) / t.fx, (centres[:, 1] - t.cy) / t.fy, np.ones(200)]
    )
    want = _raw_pixels(model, np.array(d), rays) - 0.5  # OpenCV's pixel coordinates
    np.testing.assert_allclose(got[pixels[:, 1], pixels[:, 0]], want, atol=0.05)


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_a_depth_image_of_another_size_is_undistorted_at_its_size(model, d):
    """A 320x240 depth image aligned with the 640x480 raw frames: the lens at half size."""
    half = Undistortion.of(RAW, model, d).resized(320, 240)
    assert half.raw == RAW.scaled(320, 240)
    assert half.target == Undistortion.of(RAW, model, d).target.scaled(320, 240)
    errors = _dot_errors(half, _points(np.random.default_rng(1)))
    assert np.max(errors) < 1.5, np.max(errors)


def test_a_fisheye_is_never_a_pinhole():
    assert needs_undistortion("equidistant", (0.0,) * 4)
    assert not needs_undistortion("plumb_bob", (0.0,) * 5)
    assert not needs_undistortion("", ())
    # r = f * theta even with D = 0: dots off the axis move inwards, and are put back
    errors = _dot_errors(
        Undistortion.of(RAW, "equidistant", (0.0,) * 4), _points(np.random.default_rng(2))
    )
    assert np.max(errors) < 1.5, np.max(errors)


def test_a_wide_fisheye_is_narrowed_to_a_usable_pinhole_view():
    """A tracking camera's lens (848x800, fx 286, about 160 degrees): balance 0 alone gives a
    pinhole of fx ~32 px; the view is narrowed to MAX_FOV_DEG."""
    raw = Intrinsics(848, 800, 286.0, 286.0, 424.0, 400.0)
    und = Undistortion.of(raw, "equidistant", (-0.0078, 0.044, -0.041, 0.0077))
    t = und.target
    fov = [math.degrees(2 * math.atan(size / (2 * f))) for size, f in ((848, t.fx), (800, t.fy))]
    assert max(fov) == pytest.approx(MAX_FOV_DEG, abs=0.01)
    white = und.apply(np.full((800, 848), 255, np.uint8))
    assert np.mean(white[2:-2, 2:-2] == 255) > 0.999  # still no black border
    errors = _dot_errors(und, _points(np.random.default_rng(3)))
    assert np.max(errors) < 1.5, np.max(errors)


@pytest.mark.parametrize("k1", [-5.0, -1e6])
def test_a_calibration_whose_view_lies_outside_the_raw_image_is_refused(k1):
    with pytest.raises(DistortionError, match=r"% of the undistorted view lies outside the raw"):
        Undistortion.of(RAW, "plumb_bob", (k1, 0.0, 0.0, 0.0, 0.0))


def test_a_lens_model_that_folds_back_within_the_view_is_refused():
    """k1 = -3: the radial polynomial turns back inside the image, mirroring its corners."""
    with pytest.raises(DistortionError, match="folds back within the view"):
        Undistortion.of(RAW, "plumb_bob", (-3.0, 0.0, 0.0, 0.0, 0.0))


def test_a_183_degree_fisheye_gives_the_widest_view_kept_around_its_principal_point():
    """A 183-degree equidistant lens fills any pinhole view (OpenCV's balance-0 estimate
    degenerates here: focal ~1e-11, principal point in a corner): the target is MAX_FOV_DEG
    wide across, at the raw principal point, its pixels at most MAX_PIXEL_ASPECT from square."""
    raw = Intrinsics(640, 480, 200.0, 200.0, 320.0, 240.0)
    t = Undistortion.of(raw, "equidistant", (0.0,) * 4).target
    assert (t.cx, t.cy) == (320.0, 240.0)
    assert math.degrees(2 * math.atan(640 / (2 * t.fx))) == pytest.approx(MAX_FOV_DEG)
    assert math.degrees(2 * math.atan(480 / (2 * t.fy))) <= MAX_FOV_DEG
    assert t.fx / MAX_PIXEL_ASPECT - 1e-6 <= t.fy <= t.fx


def test_a_lens_whose_rays_meet_near_one_pixel_is_refused():
    """k4 = 1e300 sends every ray to the principal point: a view of one colour."""
    d = (0.0, 0.0, 0.0, 0.0, 0.0, 1e300, 0.0, 0.0)
    with pytest.raises(DistortionError, match=r"the undistorted view spans \d+ % of the raw"):
        Undistortion.of(RAW, "rational_polynomial", d)


@pytest.mark.parametrize(
    ("model", "d", "used"),
    [
        ("plumb_bob", (-0.28, 0.08, 0.0, 0.0), 4),
        ("plumb_bob", (-0.28, 0.08, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 5),  # 8 with zeros after 5
        ("rational_polynomial", (-0.2, 0.05, 0.0, 0.0, 0.0, 0.01) + (0.0,) * 8, 14),
        ("rational_polynomial", (-0.2, 0.05, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 12),
        ("equidistant", (-0.02, 0.003, 0.0, 0.0, 0.0), 4),
    ],
)
def test_coefficient_counts_drivers_publish_are_taken(model, d, used):
    und = Undistortion.of(RAW, model, d)
    assert len(und.coefficients) == used
    assert und.coefficients[: min(used, len(d))] == tuple(d[: min(used, len(d))])


@pytest.mark.parametrize(("model", "d"), CASES, ids=[c[0] for c in CASES])
def test_the_view_is_cropped_to_what_the_lens_sees(model, d):
    und = Undistortion.of(RAW, model, d)
    white = np.full((RAW.height, RAW.width, 3), 255, np.uint8)
    out = und.apply(white)
    assert out.shape == white.shape and out.dtype == np.uint8
    assert np.mean(out[2:-2, 2:-2] == 255) > 0.999  # no black border
    assert und.target.width == RAW.width and und.target.height == RAW.height


# Wide-angle lenses (640x480, 90-104 degrees across at the raw K) whose radial polynomial
# stays monotone out to the image's corners: OpenCV's alpha-0 crop put 4-9 % of the view
# outside the raw image for the first three (refused), and the last spanned 18 % of it.
WIDE = [
    (300.0, (-0.35, 0.12, 0.0, 0.0, 0.0)),
    (280.0, (-0.4, 0.16, 0.0, 0.0, 0.0)),
    (320.0, (-0.45, 0.2025, 0.0, 0.0, 0.0)),
    (250.0, (-0.45, 0.10125, 0.0, 0.0, 0.0)),
]


@pytest.mark.parametrize(("f", "d"), WIDE, ids=[f"f{f:.0f} k1 {d[0]}" for f, d in WIDE])
def test_a_wide_angle_lens_gives_a_wider_pinhole_view_than_its_raw_camera(f, d):
    raw = Intrinsics(640, 480, f, f, 320.0, 240.0)
    und = Undistortion.of(raw, "plumb_bob", d)
    assert und.target.fx < f and und.target.fy < f  # barrel: the lens sees more than K
    white = und.apply(np.full((480, 640), 255, np.uint8))
    assert np.mean(white[2:-2, 2:-2] == 255) > 0.999  # no black border
    points = _points(np.random.default_rng(6))
    assert np.max(_dot_errors(und, points)) < 1.5


def _overshoot(raw: Intrinsics, model: str, d, target: Intrinsics) -> float:
    """How far (px) the ray of ``target``'s pixel that misses the raw image most misses it."""
    k, new_k = raw.K.copy(), target.K.copy()
    k[:2, 2] -= 0.5
    new_k[:2, 2] -= 0.5
    size = (target.width, target.height)
    if model == "equidistant":
        mx, my = cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), new_k, size, cv2.CV_32FC1)
    else:
        mx, my = cv2.initUndistortRectifyMap(k, d, None, new_k, size, cv2.CV_32FC1)
    w, h = raw.width, raw.height
    out = [-0.5 - mx, mx - (w - 0.5), -0.5 - my, my - (h - 0.5)]
    return max(0.0, float(np.max(np.maximum.reduce(out))))


LENSES = [(RAW, model, d) for model, d in CASES] + [
    (Intrinsics(640, 480, f, f, 320.0, 240.0), "plumb_bob", d) for f, d in WIDE[:2]
]


@pytest.mark.parametrize(("raw", "model", "d"), LENSES, ids=[c[0] for c in CASES] + ["wide"] * 2)
def test_the_view_is_the_widest_the_lens_fills(raw, model, d):
    """Every ray of the view lands in the raw image; 1 % wider across or up and down, some
    would miss it by half a pixel or more (each field of view is below MAX_FOV_DEG: that limit
    does not bind for these lenses)."""
    und = Undistortion.of(raw, model, d)
    t, coefficients = und.target, np.asarray(und.coefficients)
    assert _overshoot(raw, model, coefficients, t) < 0.05
    for wider in (
        Intrinsics(t.width, t.height, 0.99 * t.fx, t.fy, t.cx, t.cy),
        Intrinsics(t.width, t.height, t.fx, 0.99 * t.fy, t.cx, t.cy),
    ):
        if max(wider.fx, wider.fy) / min(wider.fx, wider.fy) > MAX_PIXEL_ASPECT:
            continue  # the pixel-shape limit binds on that axis
        assert _overshoot(raw, model, coefficients, wider) > 0.5


VARIED = [
    (RAW, "plumb_bob", (0.2, 0.05, 0.0, 0.0, 0.0)),  # pincushion
    (RAW, "plumb_bob", (0.02, 1.5, 0.0, 0.0, 0.0)),
    (RAW, "plumb_bob", (-0.3, 0.1, 0.004, -0.003, 0.0)),  # tangential terms
    (RAW, "rational_polynomial", (0.3, -0.1, 0.0, 0.0, 0.0, 0.5, -0.2, 0.0)),
    (Intrinsics(1280, 720, 900.0, 900.0, 660.5, 380.5), "plumb_bob", (-0.3, 0.09, 0, 0, 0)),
    (Intrinsics(640, 480, 500.0, 500.0, 0.5, 240.0), "plumb_bob", (0.1, 0.0, 0.0, 0.0, 0.0)),
    (Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0), "equidistant", (0.01, 0.0, 0.0, 0.0)),
]


@pytest.mark.parametrize(("raw", "model", "d"), VARIED, ids=[f"{i}" for i in range(len(VARIED))])
def test_every_ray_of_the_view_lands_in_the_raw_image(raw, model, d):
    """Pincushion, tangential and rational lenses, an off-centre principal point, one on the
    left edge (its spoke to that edge has no length), a small fisheye."""
    und = Undistortion.of(raw, model, d)
    assert _overshoot(raw, model, np.asarray(und.coefficients), und.target) < 0.05
    white = und.apply(np.full((raw.height, raw.width), 255, np.uint8))
    assert np.mean(white[2:-2, 2:-2] == 255) > 0.999


@pytest.mark.parametrize("side", [1, 2])
def test_a_camera_of_a_pixel_or_two_is_undistorted_or_refused_by_name(side):
    """1x1: every spoke of the search had no length and numpy raised (not a refusal)."""
    raw = Intrinsics(side, side, 1.0, 1.0, side / 2, side / 2)
    try:
        und = Undistortion.of(raw, "plumb_bob", (-0.1, 0.0, 0.0, 0.0, 0.0))
    except DistortionError:
        return
    assert (und.target.width, und.target.height) == (side, side)


def test_depth_is_remapped_without_blending():
    und = Undistortion.of(RAW, *CASES[0])
    depth = np.zeros((RAW.height, RAW.width), np.float32)
    depth[:, 320:] = 4.0
    out = und.apply(depth, nearest=True)
    assert set(np.unique(out).tolist()) <= {0.0, 4.0}


def test_the_maps_are_made_once_per_calibration_and_refusals_too():
    a = undistortion_of(RAW, "plumb_bob", CASES[0][1])
    assert undistortion_of(RAW, "plumb_bob", CASES[0][1]) is a
    assert undistortion_of(RAW, "plumb_bob", (0.0,) * 5) is not a
    nonsense = (-1e6, 0.0, 0.0, 0.0, 0.0)
    messages = []
    for _ in range(2):
        with pytest.raises(DistortionError) as refused:
            undistortion_of(RAW, "plumb_bob", nonsense)
        messages.append(str(refused.value))
    before = _undistortion_or_error.cache_info()
    with pytest.raises(DistortionError):
        undistortion_of(RAW, "plumb_bob", nonsense)
    assert _undistortion_or_error.cache_info().hits == before.hits + 1  # not computed again
    assert messages[0] == messages[1]


@pytest.mark.parametrize(
    ("model", "d", "expected"),
    [
        ("kannala_brandt", (0.0,) * 4, "'kannala_brandt' is not supported"),
        ("plumb_bob", (0.1, 0.0, 0.0), r"plumb_bob takes 4 or 5 finite coefficients"),
        ("plumb_bob", (-0.2, 0.0, 0.0, 0.0, 0.0, 0.1), r"\(zeros after them\), got \[-0.2, "),
        ("rational_polynomial", (0.1,) * 5, "rational_polynomial takes 8 or 12 or 14"),
        ("equidistant", (np.nan, 0.0, 0.0, 0.0), "equidistant takes 4 finite coefficients"),
    ],
)
def test_a_calibration_it_cannot_use_is_refused_by_name(model, d, expected):
    with pytest.raises(DistortionError, match=expected):
        Undistortion.of(RAW, model, d)


def test_an_image_of_another_size_is_refused():
    und = Undistortion.of(RAW, *CASES[0])
    with pytest.raises(DistortionError, match="is not of the calibrated camera 640x480"):
        und.apply(np.zeros((240, 320, 3), np.uint8))


@pytest.mark.parametrize(
    ("setting", "topic", "mode"),
    [
        ("auto", "/camera/image_raw", "undistort"),
        ("auto", "/camera/image_rect", "rectified"),
        ("auto", "/camera/image_rect_color", "rectified"),
        ("auto", "/image_rect/image", "undistort"),  # only the last name counts
        ("auto", "/image", "undistort"),
        ("undistort", "/camera/image_rect", "undistort"),
        ("rectified", "/camera/image_raw", "rectified"),
    ],
)
def test_the_distortion_mode_is_the_setting_or_read_from_the_topic_name(setting, topic, mode):
    assert distortion_mode(setting, topic) == mode
