"""Rotated virtual views: a training augmentation whose label is exact.

Turning a camera about its own centre moves every pixel by the homography K R K⁻¹, whatever
the depth. So an image can be re-rendered as seen by a camera rotated by a random small R
(``world_from_virtual = world_from_cam · R``) with no 3D model, and the relative pose labels of
a pair follow from the virtual poses. Between two views of the same room a model can otherwise
lower its training loss by recognising each view's absolute pose in that room, which does not
carry over to a new room; a random turn of each view, different for every copy, makes the
rotation target something only the comparison of the two images can give.

Only turns whose virtual view still lies inside the source image where the model looks (the
centre crop of ``data.transforms``) are used: a black border would tell the model the turn.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from relformer_ros.config import ConfigError
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.rotations import axis_angle_to_matrix


@dataclasses.dataclass(frozen=True)
class ViewRotationConfig:
    """Bounds of the random turn per augmented copy (degrees; all 0: off).

    Camera axes (REP 103 optical): yaw turns about y (down), pitch about x (right), roll about z
    (forward). A turn is drawn uniformly within the bounds and redrawn (up to ``tries`` times)
    until its view fits inside the source image; failing that the copy is not turned.
    """

    max_yaw_deg: float = 0.0
    max_pitch_deg: float = 0.0
    max_roll_deg: float = 0.0
    tries: int = 20

    def __post_init__(self) -> None:
        for name in ("max_yaw_deg", "max_pitch_deg", "max_roll_deg"):
            v = getattr(self, name)
            if not 0.0 <= v < 45.0:
                raise ConfigError(f"view_rotation.{name} must be in [0, 45), got {v}")
        if self.tries < 1:
            raise ConfigError(f"view_rotation.tries must be >= 1, got {self.tries}")

    @property
    def enabled(self) -> bool:
        return max(self.max_yaw_deg, self.max_pitch_deg, self.max_roll_deg) > 0.0


def view_homography(intrinsics: Intrinsics, cam_from_virtual: np.ndarray) -> np.ndarray:
    """(3, 3) map from virtual-view pixels to source pixels (OpenCV pixel-centre coordinates)."""
    K = intrinsics.K.copy()
    K[:2, 2] -= 0.5  # this project's principal point is measured from the pixel's corner
    return K @ np.asarray(cam_from_virtual, dtype=np.float64) @ np.linalg.inv(K)


def crop_corners(width: int, height: int, crop_fraction: float) -> np.ndarray:
    """(4, 2) corners (pixel-centre coordinates) of the centred square the model sees.

    crop_fraction: the crop side over the image's shorter side (224 / 256 for the paper's
        resize-then-crop).
    """
    half = 0.5 * crop_fraction * min(width, height)
    cx, cy = 0.5 * width - 0.5, 0.5 * height - 0.5
    return np.array(
        [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half],
         [cx - half, cy + half]]
    )  # fmt: skip


def fits(
    intrinsics: Intrinsics, cam_from_virtual: np.ndarray, crop_fraction: float, margin: float = 1.0
) -> bool:
    """Whether the virtual view's crop maps inside the source image (``margin`` px to spare)."""
    H = view_homography(intrinsics, cam_from_virtual)
    pts = np.c_[crop_corners(intrinsics.width, intrinsics.height, crop_fraction), np.ones(4)]
    src = pts @ H.T
    if np.any(src[:, 2] <= 0):
        return False
    xy = src[:, :2] / src[:, 2:]
    w, h = intrinsics.width, intrinsics.height
    return bool(
        np.all(xy[:, 0] >= margin - 0.5)
        and np.all(xy[:, 0] <= w - 0.5 - margin)
        and np.all(xy[:, 1] >= margin - 0.5)
        and np.all(xy[:, 1] <= h - 0.5 - margin)
    )


def sample_view_rotation(
    cfg: ViewRotationConfig,
    intrinsics: Intrinsics,
    crop_fraction: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """A random ``cam_from_virtual`` (3, 3) within the bounds whose view fits (identity if none)."""
    if not cfg.enabled:
        return np.eye(3)
    bounds = np.radians([cfg.max_pitch_deg, cfg.max_yaw_deg, cfg.max_roll_deg])
    for _ in range(cfg.tries):
        pitch, yaw, roll = rng.uniform(-bounds, bounds)
        R = (
            axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))
            @ axis_angle_to_matrix(np.array([pitch, 0.0, 0.0]))
            @ axis_angle_to_matrix(np.array([0.0, 0.0, roll]))
        )
        if fits(intrinsics, R, crop_fraction):
            return np.asarray(R, dtype=np.float64)
    return np.eye(3)


def rotate_view(
    image: np.ndarray, intrinsics: Intrinsics, cam_from_virtual: np.ndarray
) -> np.ndarray:
    """The image a camera turned by ``cam_from_virtual`` about its centre would see.

    image: (H, W, 3) uint8 taken with ``intrinsics`` (same size). Pixels that fall outside the
    source are black; ``fits`` tells whether the model's crop avoids them.
    """
    h, w = image.shape[:2]
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise ValueError(
            f"image is {w}x{h}, intrinsics are for {intrinsics.width}x{intrinsics.height}"
        )
    H = view_homography(intrinsics, cam_from_virtual)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpPerspective(image, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT)
