"""The simulated lens: raw frames made from pinhole renders show the scene where the lens's
calibration projects it, have no border outside the render, and the node's undistortion turns
them back into the render seen by its pinhole camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.lens import Lens, _maps, distorted, raw_camera
from relformer_ros.data.undistortion import Undistortion

RENDER = Intrinsics(320, 240, 292.5, 292.5, 160.0, 120.0)
LENSES = [
    "plumb_bob:-0.25,0.06,0,0,0",
    "plumb_bob:0.15,0,0,0,0",  # pincushion
    "rational_polynomial:-0.2,0.05,0,0,0,0.01,0,0",
    "equidistant:-0.02,0.003,0,0",
]


def _project(points: np.ndarray, camera: Intrinsics, lens: Lens | None) -> np.ndarray:
    """(N, 2) pixels (Intrinsics' convention) of scene points through a camera and lens."""
    k = camera.K.copy()
    k[:2, 2] -= 0.5
    zero = np.zeros(3)
    if lens is None:
        uv, _ = cv2.projectPoints(points, zero, zero, k, None)
    elif lens.model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(
            points[:, None], zero, zero, k, np.array(lens.coefficients)
        )
    else:
        uv, _ = cv2.projectPoints(points, zero, zero, k, np.array(lens.coefficients))
    return uv.reshape(-1, 2) + 0.5


def test_a_lens_is_parsed_from_the_command_line_form():
    lens = Lens.parse("plumb_bob:-0.25,0.06,0,0,0")
    assert lens == Lens("plumb_bob", (-0.25, 0.06, 0.0, 0.0, 0.0))
    for bad, match in [
        ("plumb_bob", "expected MODEL:d1,d2"),
        ("plumb_bob:a,b", "coefficients must be numbers"),
        ("fov:0.1", "distortion model 'fov' is not supported"),
        ("equidistant:0.1,0.2", "equidistant takes 4 finite coefficients"),
    ]:
        with pytest.raises(ValueError, match=match):
            Lens.parse(bad)


@pytest.mark.parametrize("spec", LENSES)
def test_the_raw_view_lies_inside_the_render_at_the_least_zoom(spec):
    lens = Lens.parse(spec)
    raw = raw_camera(RENDER, lens)
    mx, my = _maps(RENDER, raw, lens)
    assert mx.min() >= 0 and my.min() >= 0
    assert mx.max() <= RENDER.width - 1 and my.max() <= RENDER.height - 1
    # the least zoom: the view touches the render's border (within the 1 px margin)
    gap = min(mx.min(), my.min(), RENDER.width - 1 - mx.max(), RENDER.height - 1 - my.max())
    assert gap <= 1.01


@pytest.mark.parametrize("spec", LENSES)
def test_dots_of_the_render_land_where_the_lens_projects_their_points(spec):
    lens = Lens.parse(spec)
    raw = raw_camera(RENDER, lens)
    rng = np.random.default_rng(0)
    z = rng.uniform(2.0, 5.0, 40)
    points = np.column_stack([rng.uniform(-0.4, 0.4, (40, 2)) * z[:, None], z])
    in_render, in_raw = _project(points, RENDER, None), _project(points, raw, lens)
    keep = np.all((in_raw > 6) & (in_raw < [raw.width - 6, raw.height - 6]), axis=1)
    errors = []
    for uv, want in zip(in_render[keep], in_raw[keep], strict=True):
        image = np.zeros((RENDER.height, RENDER.width), np.float32)
        cv2.circle(image, (round(uv[0] - 0.5), round(uv[1] - 0.5)), 2, 1.0, -1)
        out = distorted(image, RENDER, raw, lens)
        ys, xs = np.nonzero(out > 0.2)
        w = out[ys, xs]
        errors.append(np.linalg.norm(np.array([xs @ w, ys @ w]) / w.sum() + 0.5 - want))
    assert keep.sum() > 15 and max(errors) < 1.5, max(errors)


@pytest.mark.parametrize("spec", LENSES)
def test_the_nodes_undistortion_gives_back_the_render_seen_by_its_camera(spec):
    lens = Lens.parse(spec)
    raw = raw_camera(RENDER, lens)
    y, x = np.mgrid[0 : RENDER.height, 0 : RENDER.width]
    render = np.stack([x * 0.7 + 10, y * 0.9 + 20, 250 - x * 0.4 - y * 0.3], 2).astype(np.uint8)
    und = Undistortion.of(raw, lens.model, lens.coefficients)
    back = und.apply(distorted(render, RENDER, raw, lens))
    t = und.target  # the render resampled into the node's camera, directly
    u = (np.arange(t.width) + 0.5 - t.cx) / t.fx * RENDER.fx + RENDER.cx - 0.5
    v = (np.arange(t.height) + 0.5 - t.cy) / t.fy * RENDER.fy + RENDER.cy - 0.5
    mu, mv = np.meshgrid(u.astype(np.float32), v.astype(np.float32))
    want = cv2.remap(render, mu, mv, cv2.INTER_LINEAR)
    error = np.abs(back.astype(int) - want)[4:-4, 4:-4]
    assert error.mean() < 1.0 and np.percentile(error, 99) <= 3, (error.mean(), error.max())
