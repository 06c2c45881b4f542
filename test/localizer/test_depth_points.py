"""An anchor's depth points: a keypoint gets the reading at its pixel, back-projected, unless
the reading is invalid, out of range, or the keypoint sits on a depth edge (a silhouette)."""

from __future__ import annotations

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.geometric.depth import EDGE_RADIUS_PX, EDGE_RATIO, depth_points
from relformer_ros.localizer.geometric.features import LocalFeatures

CAMERA = Intrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=80.0, cy=60.0)
RANGE = (0.1, 20.0)


def _features(uv) -> LocalFeatures:
    kp = np.asarray(uv, np.float32) + 0.5  # pixel centres
    return LocalFeatures("orb", kp, np.zeros((len(kp), 32), np.uint8), CAMERA)


def _step() -> np.ndarray:
    """A wall 2 m away with a box 1 m away in front of its left half, and a dropout."""
    depth = np.full((CAMERA.height, CAMERA.width), 2.0, np.float32)
    depth[:, :80] = 1.0
    depth[100:, 120:] = 0.0  # no reading
    return depth


def test_a_keypoint_on_a_depth_edge_or_beside_a_dropout_gets_no_point():
    depth = _step()
    far = EDGE_RADIUS_PX + 1
    uv = [
        (80 - far, 50),  # on the box, clear of its edge
        (80 + far - 1, 50),  # on the wall, clear of the edge
        (79, 50),  # the box's last column: the wall is within the window
        (80, 50),  # the wall's first column
        (80 - EDGE_RADIUS_PX, 50),  # the window's border touches the edge
        (130, 100 - EDGE_RADIUS_PX),  # the dropout is inside the window
        (130, 40),  # clear of everything
    ]
    X = depth_points(_features(uv), depth, np.eye(4), RANGE)
    has = np.isfinite(X[:, 0])
    assert has.tolist() == [True, True, False, False, False, False, True]
    np.testing.assert_allclose(X[has, 2], [1.0, 2.0, 2.0])
    rays = (np.asarray(uv, float)[has] + 0.5 - [CAMERA.cx, CAMERA.cy]) / CAMERA.fx
    np.testing.assert_allclose(X[has, :2], rays * X[has, 2:], rtol=1e-12)


def test_a_slanted_surface_is_no_edge():
    """A floor-like ramp whose depth changes by less than EDGE_RATIO across the window keeps
    its points; a steeper one (more than EDGE_RATIO within the window) does not."""
    rows = np.arange(CAMERA.height, dtype=np.float32)[:, None]
    for step, kept in ((0.4 * EDGE_RATIO / EDGE_RADIUS_PX, True), (1.5 * EDGE_RATIO, False)):
        depth = np.broadcast_to(1.0 * (1.0 + step) ** (rows - 60), (CAMERA.height, CAMERA.width))
        X = depth_points(
            _features([(40, 60), (100, 60)]), depth.astype(np.float32), np.eye(4), RANGE
        )
        assert np.isfinite(X[:, 0]).tolist() == [kept, kept]
