"""Local features of one image (OpenCV ORB or SIFT) at a bounded working resolution."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.geometric.config import Backend, GeometryConfig

# Descriptor width per backend (bytes for ORB's binary strings, values for SIFT).
DESCRIPTOR_SIZE = {"orb": 32, "sift": 128}


@dataclasses.dataclass(frozen=True, eq=False)
class LocalFeatures:
    """Keypoints and descriptors of one image.

    Attributes:
        backend: ``orb`` or ``sift``.
        keypoints: (N, 2) float32 pixels of the working-size image, in the project's convention
            (the centre of pixel (u, v) is (u + 0.5, v + 0.5)).
        descriptors: (N, D) uint8 (ORB: binary; SIFT: OpenCV's values, integers in 0..255).
        camera: the intrinsics of the working-size image the keypoints are in.
    """

    backend: str
    keypoints: np.ndarray
    descriptors: np.ndarray
    camera: Intrinsics

    def __post_init__(self) -> None:
        if self.backend not in DESCRIPTOR_SIZE:
            raise ValueError(f"unknown feature backend {self.backend!r}")
        kp, desc = self.keypoints, self.descriptors
        d = DESCRIPTOR_SIZE[self.backend]
        if kp.dtype != np.float32 or kp.ndim != 2 or kp.shape[1] != 2:
            raise ValueError(f"keypoints must be (N, 2) float32, got {kp.shape} {kp.dtype}")
        if desc.dtype != np.uint8 or desc.shape != (len(kp), d):
            raise ValueError(
                f"{self.backend} descriptors must be ({len(kp)}, {d}) uint8, "
                f"got {desc.shape} {desc.dtype}"
            )
        if not np.all(np.isfinite(kp)):
            raise ValueError("keypoints must be finite")

    def __len__(self) -> int:
        return len(self.keypoints)


def working_camera(camera: Intrinsics, working_size: int) -> Intrinsics:
    """``camera`` shrunk so that its long side is at most ``working_size`` (0: unchanged)."""
    long_side = max(camera.width, camera.height)
    if working_size <= 0 or long_side <= working_size:
        return camera
    s = working_size / long_side
    return camera.scaled(max(1, round(camera.width * s)), max(1, round(camera.height * s)))


class FeatureExtractor:
    """``__call__(image, camera) -> LocalFeatures`` with the configured backend and budget."""

    def __init__(self, cfg: GeometryConfig) -> None:
        self.backend: Backend = cfg.features
        self.max_keypoints = cfg.max_keypoints
        self.working_size = cfg.working_size
        if self.backend == "orb":
            # a low FAST threshold still finds corners in dim or weakly textured views
            self._scale = 1.2
            self._detector = cv2.ORB_create(
                nfeatures=cfg.max_keypoints, scaleFactor=self._scale, nlevels=8, fastThreshold=10
            )
        else:
            self._detector = cv2.SIFT_create(nfeatures=cfg.max_keypoints)

    def __call__(self, image: np.ndarray, camera: Intrinsics) -> LocalFeatures:
        """Features of an (H, W, 3) uint8 RGB image (or (H, W) grey) seen by ``camera``."""
        h, w = image.shape[:2]
        if (camera.width, camera.height) != (w, h):
            camera = camera.scaled(w, h)
        work = working_camera(camera, self.working_size)
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if (work.width, work.height) != (w, h):
            grey = cv2.resize(grey, (work.width, work.height), interpolation=cv2.INTER_AREA)
        kps, desc = self._detector.detectAndCompute(grey, None)
        d = DESCRIPTOR_SIZE[self.backend]
        if desc is None or not kps:
            return LocalFeatures(
                self.backend, np.zeros((0, 2), np.float32), np.zeros((0, d), np.uint8), work
            )
        order = np.argsort([-k.response for k in kps], kind="stable")[: self.max_keypoints]
        pts = np.array([kps[i].pt for i in order], dtype=np.float64) + 0.5
        if self.backend == "orb":
            # ORB reports a pyramid level's pixel (x, y) as (x, y) * s; that pixel's centre lies
            # at (x + 0.5) * s in the full image (pixel corners at integers), half a level
            # pixel further than reported
            scale = np.array([self._scale ** kps[i].octave for i in order])
            pts += (0.5 * (scale - 1.0))[:, None]
        pts = pts.astype(np.float32)
        desc = np.asarray(desc)[order]
        if self.backend == "sift":
            desc = np.clip(np.rint(desc), 0, 255)
        return LocalFeatures(self.backend, pts, np.ascontiguousarray(desc, np.uint8), work)
