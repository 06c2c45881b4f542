"""Reader for the 7-Scenes on-disk format (also written by the synthetic renderer).

Layout of one scene folder::

    <scene>/TrainSplit.txt, TestSplit.txt   one ``sequenceN`` per line (N = seq-XX number)
    <scene>/seq-XX/frame-XXXXXX.color.png   colour image
    <scene>/seq-XX/frame-XXXXXX.pose.txt    4x4 camera-to-world matrix, 4 whitespace-split rows
    <scene>/seq-XX/frame-XXXXXX.depth.png   uint16 depth in millimetres (65535 or 0 = invalid)
    <scene>/camera.txt                      optional: ``width height fx fy cx cy`` (not in
                                            7-Scenes itself; the renderer writes it)
"""

from __future__ import annotations

import math
import pathlib
import re
from collections.abc import Iterable
from typing import Literal

import numpy as np

from relformer_ros.atomic import atomic_write_text
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.intrinsics import Intrinsics

Split = Literal["train", "test", "all"]

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
CAMERA_FILE = "camera.txt"
COLOR_SUFFIX = ".color.png"
FRAME_SUFFIXES = (COLOR_SUFFIX, ".pose.txt", ".depth.png")
_SPLIT_LINE = re.compile(r"^sequence(\d+)$")
_POSE_ORTHO_TOL = 1e-2


def read_pose_file(path: str | pathlib.Path) -> np.ndarray:
    """Read a ``frame-XXXXXX.pose.txt`` camera-to-world matrix as a (4, 4) float64 array."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError(path, "pose file not found") from None
    rows = [(i, line.split()) for i, line in enumerate(text.splitlines(), 1) if line.strip()]
    if len(rows) != 4:
        raise DataFormatError(path, f"expected 4 rows of 4 numbers, got {len(rows)} rows")
    pose = np.empty((4, 4))
    for r, (lineno, fields) in enumerate(rows):
        if len(fields) != 4:
            raise DataFormatError(path, f"expected 4 numbers, got {len(fields)}", lineno)
        try:
            pose[r] = [float(x) for x in fields]
        except ValueError:
            raise DataFormatError(path, f"not a number in {fields}", lineno) from None
        if not np.all(np.isfinite(pose[r])):
            raise DataFormatError(path, "non-finite value (NaN or inf)", lineno)
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise DataFormatError(path, f"last row must be 0 0 0 1, got {pose[3].tolist()}", rows[3][0])
    R = pose[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > _POSE_ORTHO_TOL or np.linalg.det(R) < 0:
        raise DataFormatError(path, "rotation block is not a proper rotation matrix")
    return pose


def write_pose_file(path: str | pathlib.Path, world_from_cam: np.ndarray) -> None:
    """Write a (4, 4) camera-to-world matrix in the 7-Scenes ``pose.txt`` layout."""
    pose = np.asarray(world_from_cam, dtype=np.float64).reshape(4, 4)
    lines = ["\t".join(f"{v:.8e}" for v in row) + "\t" for row in pose]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def read_split_file(path: str | pathlib.Path) -> list[int]:
    """Sequence numbers listed in a ``TrainSplit.txt``/``TestSplit.txt`` (``sequenceN`` lines)."""
    return [n for _, n in read_split_entries(path)]


def read_split_entries(path: str | pathlib.Path) -> list[tuple[int, int]]:
    """(line number, sequence number) of each ``sequenceN`` line of a split file."""
    path = pathlib.Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise DataFormatError(path, "split file not found") from None
    entries = []
    for lineno, line in enumerate(lines, 1):
        line = line.strip()
        if not line:
            continue
        m = _SPLIT_LINE.match(line)
        if m is None:
            raise DataFormatError(path, f"expected 'sequenceN', got {line!r}", lineno)
        entries.append((lineno, int(m.group(1))))
    return entries


def write_split_file(path: str | pathlib.Path, sequences: Iterable[int]) -> None:
    """Write a split file listing ``sequences`` (numbers, e.g. ``[1, 2]``), atomically."""
    atomic_write_text(path, "".join(f"sequence{n}\n" for n in sequences))


def read_camera_file(path: str | pathlib.Path) -> Intrinsics:
    """Read a ``camera.txt`` sidecar (``width height fx fy cx cy``)."""
    path = pathlib.Path(path)
    fields = path.read_text().split()
    if len(fields) != 6:
        raise DataFormatError(path, f"expected 'width height fx fy cx cy', got {fields}", 1)
    try:
        w, h = int(fields[0]), int(fields[1])
        fx, fy, cx, cy = (float(x) for x in fields[2:])
    except ValueError:
        raise DataFormatError(path, f"not numbers: {fields}", 1) from None
    if w <= 0 or h <= 0 or not (fx > 0 and fy > 0):
        raise DataFormatError(path, f"sizes and focal lengths must be positive: {fields}", 1)
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)):
        raise DataFormatError(
            path, f"focal lengths and principal point must be finite: {fields}", 1
        )
    return Intrinsics(w, h, fx, fy, cx, cy)


def find_scenes(root: str | pathlib.Path) -> list[pathlib.Path]:
    """Scene folders under ``root`` (``root`` itself or its children) that have a TrainSplit.txt."""
    root = pathlib.Path(root)
    if not root.is_dir():
        raise DataFormatError(root, "dataset root not found (no such folder)")
    if (root / SPLIT_FILES["train"]).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if (p / SPLIT_FILES["train"]).is_file())


def read_seven_scenes(
    scene_dir: str | pathlib.Path,
    split: Split = "train",
    intrinsics: Intrinsics | None = None,
) -> list[PosedFrame]:
    """Read the frames of one 7-Scenes-format scene, in sequence then frame order.

    Args:
        scene_dir: the scene folder (its name becomes ``PosedFrame.scene``).
        split: ``train``/``test`` read the sequences of TrainSplit.txt/TestSplit.txt; ``all``
            reads every ``seq-XX`` folder (an empty one gives no frames).
        intrinsics: the colour camera; default: ``camera.txt`` if present, else 7-Scenes'.
    Returns:
        list of ``PosedFrame`` (depth_path set where a depth image exists).
    Raises:
        DataFormatError: a missing or malformed split, pose or camera file; a split line whose
            sequence folder is missing or holds no frames (names the split file and line); a
            pose or depth file without its colour image (names the missing image).
    """
    scene_dir = pathlib.Path(scene_dir)
    if not scene_dir.is_dir():
        raise DataFormatError(scene_dir, "scene folder not found")
    # (folder, the split file and line that list it; None for ``all``)
    seq_dirs: list[tuple[pathlib.Path, pathlib.Path | None, int | None]] = []
    if split == "all":
        seq_dirs = [(p, None, None) for p in sorted(scene_dir.glob("seq-*")) if p.is_dir()]
    elif split in SPLIT_FILES:
        split_path = scene_dir / SPLIT_FILES[split]
        for lineno, n in read_split_entries(split_path):
            seq_dir = scene_dir / f"seq-{n:02d}"
            if not seq_dir.is_dir():
                raise DataFormatError(
                    split_path, f"lists sequence{n} but {seq_dir} does not exist", lineno
                )
            seq_dirs.append((seq_dir, split_path, lineno))
    else:
        raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
    if intrinsics is None:
        camera_path = scene_dir / CAMERA_FILE
        intrinsics = (
            read_camera_file(camera_path) if camera_path.is_file() else Intrinsics.seven_scenes()
        )
    frames = []
    for seq_dir, split_path, lineno in seq_dirs:
        stems = sequence_frame_stems(seq_dir)
        if not stems and split_path is not None:
            raise DataFormatError(
                split_path, f"lists sequence folder {seq_dir}, which holds no frames", lineno
            )
        for stem in stems:
            depth_path = seq_dir / f"{stem}.depth.png"
            frames.append(
                PosedFrame(
                    image_path=seq_dir / f"{stem}{COLOR_SUFFIX}",
                    world_from_cam=read_pose_file(seq_dir / f"{stem}.pose.txt"),
                    scene=scene_dir.name,
                    sequence=seq_dir.name,
                    scene_dir=scene_dir,
                    depth_path=depth_path if depth_path.is_file() else None,
                    intrinsics=intrinsics,
                )
            )
    return frames


def sequence_frame_stems(seq_dir: str | pathlib.Path) -> list[str]:
    """The ``frame-XXXXXX`` stems of a ``seq-XX`` folder, in frame order.

    A frame is its colour image; a pose or depth file without one (a frame whose image was
    lost) raises ``DataFormatError`` naming the missing image rather than dropping the frame.
    """
    seq_dir = pathlib.Path(seq_dir)
    stems: dict[str, list[str]] = {}
    for suffix in FRAME_SUFFIXES:
        for path in seq_dir.glob(f"frame-*{suffix}"):
            stems.setdefault(path.name[: -len(suffix)], []).append(path.name)
    for stem in sorted(stems):
        if f"{stem}{COLOR_SUFFIX}" not in stems[stem]:
            found = " and ".join(sorted(stems[stem]))
            raise DataFormatError(
                seq_dir / f"{stem}{COLOR_SUFFIX}",
                f"colour image not found, but the frame has {found}",
            )
    return sorted(stems, key=lambda stem: stem + COLOR_SUFFIX)
