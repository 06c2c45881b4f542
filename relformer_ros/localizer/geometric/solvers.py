"""The one adapter around PoseLib: world_from_cam in and out, guards and bounded RANSAC.

PoseLib's ``CameraPose`` is ``cam_from_world`` (x_cam = R X + t) with quaternions (w, x, y, z);
its pinhole projection is ``f X / Z + c`` on whatever pixel convention the caller uses, so the
project's (pixel centres at + 0.5) passes through unchanged as long as keypoints and principal
points share it, as they do here. Every call caps RANSAC's iterations; the generalized relative
pose, which PoseLib never ends on a single camera or on sets of fewer than 5 matches, is only
called with two or more sets of at least 5.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import poselib

from relformer_ros.data.intrinsics import Intrinsics

MIN_ABSOLUTE = 4
MIN_SET_RELATIVE = 5


@dataclasses.dataclass(frozen=True)
class RansacBounds:
    """Threshold (pixels) and iteration bounds of one RANSAC."""

    max_error_px: float
    min_iterations: int
    max_iterations: int

    def options(self, key: str) -> dict:
        return {
            key: float(self.max_error_px),
            "min_iterations": int(self.min_iterations),
            "max_iterations": int(self.max_iterations),
            "max_prosac_iterations": int(self.max_iterations),
            "seed": 0,
        }


@dataclasses.dataclass(frozen=True)
class PoseEstimate:
    """A RANSAC + refined pose: world_from_cam (4, 4), inlier mask(s), iterations run."""

    world_from_cam: np.ndarray
    inliers: np.ndarray
    iterations: int


def _camera(camera: Intrinsics) -> dict:
    return {
        "model": "PINHOLE",
        "width": int(camera.width),
        "height": int(camera.height),
        "params": [camera.fx, camera.fy, camera.cx, camera.cy],
    }


def _cam_from_world(world_from_cam: np.ndarray) -> poselib.CameraPose:
    pose = poselib.CameraPose()
    R = world_from_cam[:3, :3]
    pose.Rt = np.hstack([R.T, (-R.T @ world_from_cam[:3, 3])[:, None]])
    return pose


def _world_from_cam(pose: poselib.CameraPose) -> np.ndarray:
    T = np.eye(4)
    R = np.asarray(pose.R, dtype=np.float64)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ np.asarray(pose.t, dtype=np.float64)
    return T


def absolute_pose(
    uv: np.ndarray,
    X: np.ndarray,
    camera: Intrinsics,
    bounds: RansacBounds,
    prior_world_from_cam: np.ndarray | None = None,
) -> PoseEstimate | None:
    """LO-RANSAC P3P + non-linear refinement on 2D (N, 2) – 3D (N, 3) matches; None with fewer
    than 4 matches or when RANSAC finds nothing. ``prior_world_from_cam`` is tried as an
    initial hypothesis."""
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    X = np.ascontiguousarray(X, dtype=np.float64)
    if len(uv) < MIN_ABSOLUTE or len(uv) != len(X):
        return None
    initial = None if prior_world_from_cam is None else _cam_from_world(prior_world_from_cam)
    pose, info = poselib.estimate_absolute_pose(
        uv, X, _camera(camera), bounds.options("max_reproj_error"), {}, initial
    )
    inliers = np.asarray(info["inliers"], dtype=bool)
    if inliers.sum() < MIN_ABSOLUTE:
        return None
    return PoseEstimate(_world_from_cam(pose), inliers, int(info["iterations"]))


RIVAL_CONFIDENCE = 0.99  # of finding a second pose of the share a rival check asks for


def rival_inliers(
    uv: np.ndarray, X: np.ndarray, camera: Intrinsics, bounds: RansacBounds, needed: int
) -> int:
    """Inliers of the best pose among the matches ``uv`` (N, 2) – ``X`` (N, 3) that a pose
    did not explain (its outliers), when such a pose could reach ``needed`` inliers; 0 when it
    could not (fewer matches than that). Its RANSAC runs only the iterations that find a pose
    with ``needed`` of the N matches with probability ``RIVAL_CONFIDENCE`` (within
    ``bounds``): a rival that strong, if there is one, is found; a weaker one does not matter."""
    n, needed = len(uv), max(int(needed), MIN_ABSOLUTE)
    if n < needed:
        return 0
    share = needed / n  # the rival's least inlier share among these matches (P3P samples 3)
    if share >= 1.0:  # every match must be an inlier: any sample finds it
        iterations = 1
    else:
        iterations = int(np.ceil(np.log(1.0 - RIVAL_CONFIDENCE) / np.log1p(-(share**3))))
    iterations = int(np.clip(iterations, 1, bounds.max_iterations))
    capped = dataclasses.replace(
        bounds, min_iterations=min(bounds.min_iterations, iterations), max_iterations=iterations
    )
    est = absolute_pose(uv, X, camera, capped)
    return 0 if est is None else int(est.inliers.sum())


def generalized_relative_pose(
    anchors_world_from_cam: Sequence[np.ndarray],
    anchor_cameras: Sequence[Intrinsics],
    anchor_uv: Sequence[np.ndarray],
    query_uv: Sequence[np.ndarray],
    query_camera: Intrinsics,
    bounds: RansacBounds,
    prior_world_from_cam: np.ndarray | None = None,
) -> PoseEstimate | None:
    """The query pose from 2D–2D matches to several posed anchors (a generalized camera whose
    rig frame is the world, so the anchors' spacing fixes the scale).

    Sets of fewer than 5 matches are dropped; None unless at least two sets remain (PoseLib
    would not return). ``inliers`` is the concatenation of the kept sets' masks, in order;
    the estimate's kept set indices are not returned: callers pass only sets of >= 5.
    """
    keep = [i for i, m in enumerate(query_uv) if len(m) >= MIN_SET_RELATIVE]
    if len(keep) < 2:
        return None
    matches, rig1, cams1 = [], [], []
    for j, i in enumerate(keep):
        m = poselib.PairwiseMatches()
        m.cam_id1, m.cam_id2 = j, 0
        m.x1 = np.ascontiguousarray(anchor_uv[i], dtype=np.float64)
        m.x2 = np.ascontiguousarray(query_uv[i], dtype=np.float64)
        matches.append(m)
        rig1.append(_cam_from_world(anchors_world_from_cam[i]))
        cams1.append(_camera(anchor_cameras[i]))
    initial = None if prior_world_from_cam is None else _cam_from_world(prior_world_from_cam)
    pose, info = poselib.estimate_generalized_relative_pose(
        matches,
        rig1,
        cams1,
        [poselib.CameraPose()],
        [_camera(query_camera)],
        bounds.options("max_epipolar_error"),
        {},
        initial,
    )
    inliers = np.concatenate([np.asarray(x, dtype=bool) for x in info["inliers"]])
    if not np.all(np.isfinite(pose.t)):
        return None
    return PoseEstimate(_world_from_cam(pose), inliers, int(info["iterations"]))
