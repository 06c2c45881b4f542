"""Reader for Cambridge Landmarks' ``dataset_train.txt`` / ``dataset_test.txt`` pose lists.

Each list has three header lines, then one ``ImageFile X Y Z W P Q R`` row per image:
``X Y Z`` is the camera centre c in the world frame and ``W P Q R`` a unit quaternion
(w, x, y, z) in VisualSFM's convention, i.e. the rotation R_cw of the *world-to-camera* transform
(x_cam = R_cw (x_world - c)). The camera-to-world pose is therefore

    world_from_cam = [[R_cw^T, c], [0, 1]]

The VisualSFM camera frame is x right, y down, z forward, which is REP 103's optical frame.
The lists hold no intrinsics (the focal length varies per image in the NVM reconstruction).
"""

from __future__ import annotations

import pathlib
from typing import Literal

import numpy as np

from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.geometry.poses import make_pose
from relformer_ros.geometry.rotations import quat_to_matrix

SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
HEADER_LINES = 3
QUAT_NORM_TOL = 1e-3


def cambridge_to_world_from_cam(position: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world pose from a Cambridge camera centre and world-to-camera quaternion."""
    R_cw = quat_to_matrix(np.asarray(quat_wxyz, dtype=np.float64))
    return make_pose(R_cw.T, np.asarray(position, dtype=np.float64))


def read_cambridge(
    scene_dir: str | pathlib.Path,
    split: Literal["train", "test"] = "train",
    check_images: bool = True,
    quat_tol: float = QUAT_NORM_TOL,
) -> list[PosedFrame]:
    """Read one Cambridge Landmarks scene's train or test list.

    Args:
        scene_dir: the scene folder (e.g. ``KingsCollege``) holding ``dataset_<split>.txt``.
        split: which list to read.
        check_images: raise if a listed image file does not exist.
        quat_tol: largest accepted | ||q|| - 1 |; quaternions are normalised after the check.
    Returns:
        list of ``PosedFrame`` in file order; ``sequence`` is the image's folder (e.g. ``seq1``).
    """
    scene_dir = pathlib.Path(scene_dir)
    if split not in SPLIT_FILES:
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    return read_cambridge_list(scene_dir / SPLIT_FILES[split], check_images, quat_tol)


def read_cambridge_list(
    list_path: str | pathlib.Path, check_images: bool = True, quat_tol: float = QUAT_NORM_TOL
) -> list[PosedFrame]:
    """Read a Cambridge pose list (see ``read_cambridge``); images are relative to its folder."""
    list_path = pathlib.Path(list_path)
    scene_dir = list_path.parent
    try:
        lines = list_path.read_text().splitlines()
    except FileNotFoundError:
        raise DataFormatError(list_path, "pose list not found") from None
    if len(lines) < HEADER_LINES:
        raise DataFormatError(list_path, f"expected {HEADER_LINES} header lines")
    frames = []
    for lineno, line in enumerate(lines[HEADER_LINES:], HEADER_LINES + 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 8:
            raise DataFormatError(
                list_path, f"expected 'ImageFile X Y Z W P Q R', got {len(fields)} fields", lineno
            )
        try:
            values = np.array([float(x) for x in fields[1:]])
        except ValueError:
            raise DataFormatError(list_path, f"not a number in {fields[1:]}", lineno) from None
        if not np.all(np.isfinite(values)):
            raise DataFormatError(list_path, "non-finite value (NaN or inf)", lineno)
        position, quat = values[:3], values[3:]
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > quat_tol:
            raise DataFormatError(list_path, f"quaternion norm {norm:.6f} is not 1", lineno)
        image_path = scene_dir / fields[0]
        if check_images and not image_path.is_file():
            raise DataFormatError(list_path, f"image {image_path} not found", lineno)
        frames.append(
            PosedFrame(
                image_path=image_path,
                world_from_cam=cambridge_to_world_from_cam(position, quat / norm),
                scene=scene_dir.name,
                sequence=pathlib.PurePosixPath(fields[0]).parent.as_posix(),
                scene_dir=scene_dir,
            )
        )
    return frames
