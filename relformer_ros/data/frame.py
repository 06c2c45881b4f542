"""The in-memory record of one posed image, shared by all dataset readers."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics


@dataclasses.dataclass(frozen=True, eq=False)
class PosedFrame:
    """One image with its ground-truth pose.

    Attributes:
        image_path: the colour image on disk.
        world_from_cam: (4, 4) float64 camera-to-world pose; the camera frame is REP 103 optical
            (x right, y down, z forward).
        scene: scene name (e.g. ``chess``, ``KingsCollege``, ``synth-0003``).
        sequence: sequence name inside the scene (e.g. ``seq-01``).
        scene_dir: the scene folder; ``image_path`` relative to it is what pair files store.
        depth_path: the depth image (uint16 millimetres), if the dataset has one.
        intrinsics: the colour camera, if known.
    """

    image_path: pathlib.Path
    world_from_cam: np.ndarray
    scene: str
    sequence: str
    scene_dir: pathlib.Path
    depth_path: pathlib.Path | None = None
    intrinsics: Intrinsics | None = None

    def __post_init__(self) -> None:
        pose = np.asarray(self.world_from_cam, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"world_from_cam must be (4, 4), got {pose.shape}")
        object.__setattr__(self, "world_from_cam", pose)

    @property
    def position(self) -> np.ndarray:
        """(3,) camera centre in the world frame."""
        return self.world_from_cam[:3, 3]

    @property
    def relative_image_path(self) -> str:
        """The image path relative to the scene folder with a leading slash (pair-file style)."""
        rel = self.image_path.relative_to(self.scene_dir).as_posix()
        return "/" + rel
