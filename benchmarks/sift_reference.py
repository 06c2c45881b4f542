"""The plain SIFT + 5-point reference pose: essential matrices to posed anchors, rays intersected.

For each anchor: OpenCV SIFT on both images (at most ``max_side`` pixels on the long side),
Lowe's ratio test, ``cv2.findEssentialMat`` (RANSAC, threshold in normalised image coordinates)
and ``cv2.recoverPose`` give the query's rotation and the direction of its centre from the
anchor. The query's rotation is the chordal mean of the per-anchor rotations and its centre the
least-squares intersection of the per-anchor rays, so the scale comes from the anchors' known
spacing. No refinement, no verification: the reference of docs/results.md ("Hybrid localizer").
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.averaging import chordal_mean_rotation, intersect_rays
from relformer_ros.geometry.poses import make_pose


@dataclasses.dataclass(frozen=True)
class SiftConfig:
    """features: SIFT keypoints per image; max_side: long side (px) images are shrunk to;
    ratio: Lowe's ratio; threshold: RANSAC threshold (normalised coordinates); confidence:
    RANSAC confidence; min_inliers: fewest ``recoverPose`` inliers for an anchor to count."""

    features: int = 4000
    max_side: int = 1024
    ratio: float = 0.8
    threshold: float = 1e-3
    confidence: float = 0.999
    min_inliers: int = 5


@dataclasses.dataclass(frozen=True)
class SiftView:
    """One image's SIFT keypoints as normalised rays (N, 2) (x / z, y / z) and descriptors."""

    rays: np.ndarray
    descriptors: np.ndarray


class SiftReference:
    """``view(image, camera)`` extracts; ``pose(query, anchors)`` solves (or says why not)."""

    def __init__(self, cfg: SiftConfig | None = None) -> None:
        self.cfg = cfg or SiftConfig()
        self._sift = cv2.SIFT_create(nfeatures=self.cfg.features)
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)

    def view(self, image: np.ndarray, camera: Intrinsics) -> SiftView:
        """SIFT of an (H, W, 3) uint8 RGB image seen by ``camera`` (any size; rescaled here)."""
        h, w = image.shape[:2]
        s = min(1.0, self.cfg.max_side / max(h, w))
        size = (max(1, round(w * s)), max(1, round(h * s)))
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if size != (w, h):
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        cam = camera.scaled(*size)
        kps, desc = self._sift.detectAndCompute(grey, None)
        if desc is None or not kps:
            return SiftView(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
        uv = np.array([k.pt for k in kps], dtype=np.float64)
        # OpenCV keypoints put the centre of the top-left pixel at (0, 0), Intrinsics its corner
        rays = (uv + 0.5 - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
        return SiftView(rays, desc)

    def relative(self, query: SiftView, anchor: SiftView) -> tuple[np.ndarray, np.ndarray] | str:
        """(R, t) of query_from_anchor (x_q = R x_a + t, |t| = 1), or why there is none."""
        if len(query.rays) < 5 or len(anchor.rays) < 5:
            return "fewer than 5 keypoints"
        knn = self._matcher.knnMatch(anchor.descriptors, query.descriptors, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < self.cfg.ratio * m[1].distance]
        if len(good) < 5:
            return f"{len(good)} matches"
        pa = anchor.rays[[m.queryIdx for m in good]]
        pq = query.rays[[m.trainIdx for m in good]]
        try:
            E, mask = cv2.findEssentialMat(
                pa, pq, np.eye(3), cv2.RANSAC, self.cfg.confidence, self.cfg.threshold
            )
        except cv2.error as e:  # the 5-point polynomial solver fails on some degenerate sets
            return f"findEssentialMat failed ({e.err})"
        if E is None or E.shape != (3, 3):
            # several solutions come stacked (3k, 3); the first is RANSAC's best
            if E is None or E.shape[0] < 3:
                return "no essential matrix"
            E = E[:3]
        n, R, t, _ = cv2.recoverPose(E, pa, pq, np.eye(3), mask=mask)
        if n < self.cfg.min_inliers:
            return f"{n} pose inliers"
        return R, t.reshape(3)

    def pose(self, query: SiftView, anchors: list[tuple[SiftView, np.ndarray]]) -> np.ndarray | str:
        """(4, 4) world_from_cam of the query from (view, world_from_cam) anchors, or why not."""
        rotations, origins, directions, why = [], [], [], []
        for view, world_from_anchor in anchors:
            rel = self.relative(query, view)
            if isinstance(rel, str):
                why.append(rel)
                continue
            R, t = rel
            R_wa = world_from_anchor[:3, :3]
            rotations.append(R_wa @ R.T)
            origins.append(world_from_anchor[:3, 3])
            directions.append(R_wa @ (-R.T @ t))  # the query centre seen from the anchor
        if len(rotations) < 2:
            return f"{len(rotations)} of {len(anchors)} anchors solved ({', '.join(why)})"
        rays = intersect_rays(np.stack(origins), np.stack(directions))
        if not np.isfinite(rays.condition):
            return "parallel rays"
        return make_pose(chordal_mean_rotation(np.stack(rotations)), rays.point)
