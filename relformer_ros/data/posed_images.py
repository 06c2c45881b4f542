"""Reader for posed-image CSV sets: ``poses.csv`` and ``intrinsics.csv`` beside the images.

Layout of one set folder (paths in the CSVs are relative to it)::

    <set>/images/...         the colour images
    <set>/poses.csv          image,tx,ty,tz,qw,qx,qy,qz
    <set>/intrinsics.csv     image,fx,fy,cx,cy,width,height
    <set>/depth/...          optional: uint16 depth in millimetres, aligned with the colour image

``poses.csv`` holds the camera-to-world pose: ``(tx, ty, tz)`` is the camera centre in the
world and ``q`` the rotation camera -> world (Hamilton, w first), so

    world_from_cam = [[R(q), t], [0, 1]]

The camera frame is OpenCV's, which is REP 103's optical frame (x right, y down, z forward).
``intrinsics.csv`` is a pinhole camera without distortion whose principal point is in OpenCV's
convention (the centre of the top-left pixel is (0, 0)); ``Intrinsics`` measures from that
pixel's corner, so 0.5 is added to ``cx`` and ``cy``. A depth image pairs with the colour image
of the same path below ``depth/`` instead of ``images/``, with any of ``DEPTH_SUFFIXES`` (e.g.
``images/1.png`` and ``depth/1.pgm``, as in slambook2's ``ch5/rgbd``). Extra columns are ignored.
"""

from __future__ import annotations

import csv
import math
import pathlib
from collections.abc import Sequence

import numpy as np

from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.poses import make_pose
from relformer_ros.geometry.rotations import quat_to_matrix

POSES_FILE = "poses.csv"
INTRINSICS_FILE = "intrinsics.csv"
IMAGES_DIR = "images"
DEPTH_DIR = "depth"
POSE_COLUMNS = ("image", "tx", "ty", "tz", "qw", "qx", "qy", "qz")
INTRINSICS_COLUMNS = ("image", "fx", "fy", "cx", "cy", "width", "height")
DEPTH_SUFFIXES = (".png", ".pgm")
QUAT_NORM_TOL = 1e-3
# OpenCV puts the centre of the top-left pixel at (0, 0); ``Intrinsics`` puts its corner there.
OPENCV_TO_PIXEL_CORNER = 0.5


def find_posed_image_sets(root: str | pathlib.Path) -> list[pathlib.Path]:
    """Set folders under ``root`` (``root`` itself or its children) that have a poses.csv."""
    root = pathlib.Path(root)
    if not root.is_dir():
        raise DataFormatError(root, "dataset root not found (no such folder)")
    if (root / POSES_FILE).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if (p / POSES_FILE).is_file())


def read_posed_images(
    set_dir: str | pathlib.Path, check_images: bool = True, quat_tol: float = QUAT_NORM_TOL
) -> list[PosedFrame]:
    """Read one posed-image set, in image name order.

    Args:
        set_dir: the set folder (its name becomes ``PosedFrame.scene``).
        check_images: raise if a listed image file does not exist.
        quat_tol: largest accepted | ||q|| - 1 |; quaternions are normalised after the check.
    Returns:
        list of ``PosedFrame`` sorted by the image path as written in poses.csv, with
        intrinsics, ``sequence=""`` and ``depth_path`` set where a depth image exists.
    Raises:
        DataFormatError naming the file (and line): a missing CSV or column, a row with the
            wrong number of fields, a value that is not a (finite, positive where it must be)
            number, a non-unit quaternion, an image listed twice, a missing image, an image of
            poses.csv without a row in intrinsics.csv, or a depth image without a colour image.
    """
    set_dir = pathlib.Path(set_dir)
    if not set_dir.is_dir():
        raise DataFormatError(set_dir, "set folder not found")
    cameras = read_intrinsics_csv(set_dir / INTRINSICS_FILE)
    poses_path = set_dir / POSES_FILE
    rows = _read_rows(poses_path, POSE_COLUMNS)
    depth = _depth_images(set_dir)
    frames = []
    for lineno, row in rows:
        name = row["image"]
        values = _numbers(poses_path, lineno, row, POSE_COLUMNS[1:])
        t, quat = values[:3], values[3:]
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > quat_tol:
            raise DataFormatError(poses_path, f"quaternion norm {norm:.6f} is not 1", lineno)
        image_path = set_dir / name
        if check_images and not image_path.is_file():
            raise DataFormatError(poses_path, f"image {image_path} not found", lineno)
        if name not in cameras:
            raise DataFormatError(
                poses_path, f"image {name} has no row in {set_dir / INTRINSICS_FILE}", lineno
            )
        frames.append(
            PosedFrame(
                image_path=image_path,
                world_from_cam=make_pose(quat_to_matrix(quat / norm), t),
                scene=set_dir.name,
                sequence="",
                scene_dir=set_dir,
                depth_path=depth.pop(_depth_key(name), None),
                intrinsics=cameras[name],
            )
        )
    if depth:
        orphan = sorted(depth.values())[0]
        raise DataFormatError(orphan, f"depth image has no colour image in {poses_path}")
    return sorted(frames, key=lambda f: f.image_path.relative_to(set_dir).as_posix())


def read_intrinsics_csv(path: str | pathlib.Path) -> dict[str, Intrinsics]:
    """The camera of each image of an ``intrinsics.csv`` (principal point moved to the project's
    pixel-corner convention)."""
    path = pathlib.Path(path)
    cameras: dict[str, Intrinsics] = {}
    for lineno, row in _read_rows(path, INTRINSICS_COLUMNS):
        fx, fy, cx, cy, w, h = _numbers(path, lineno, row, INTRINSICS_COLUMNS[1:]).tolist()
        if not (fx > 0 and fy > 0):
            raise DataFormatError(path, f"focal lengths must be positive, got {fx}, {fy}", lineno)
        if w != int(w) or h != int(h) or w <= 0 or h <= 0:
            raise DataFormatError(
                path, f"width and height must be positive integers, got {w}, {h}", lineno
            )
        c = OPENCV_TO_PIXEL_CORNER
        cameras[row["image"]] = Intrinsics(int(w), int(h), fx, fy, cx + c, cy + c)
    return cameras


def _read_rows(path: pathlib.Path, columns: Sequence[str]) -> list[tuple[int, dict[str, str]]]:
    """(line number, row) of a CSV with a header naming at least ``columns``; one row per image."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise DataFormatError(path, "file not found") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise DataFormatError(path, f"expected a header '{','.join(columns)}'", 1)
    header = [c.strip() for c in next(csv.reader([lines[0]]))]
    missing = [c for c in columns if c not in header]
    if missing:
        raise DataFormatError(
            path, f"missing column(s) {', '.join(missing)} in header {lines[0]!r}", 1
        )
    rows: list[tuple[int, dict[str, str]]] = []
    first_line: dict[str, int] = {}
    for lineno, fields in enumerate(csv.reader(lines[1:]), 2):
        if not any(f.strip() for f in fields):
            continue
        if len(fields) != len(header):
            raise DataFormatError(
                path,
                f"expected {len(header)} fields ({','.join(header)}), got {len(fields)}",
                lineno,
            )
        row = {c: f.strip() for c, f in zip(header, fields, strict=True)}
        name = row["image"]
        if not name:
            raise DataFormatError(path, "empty image name", lineno)
        if name in first_line:
            raise DataFormatError(
                path, f"image {name} listed again (first on line {first_line[name]})", lineno
            )
        first_line[name] = lineno
        rows.append((lineno, row))
    return rows


def _numbers(path: pathlib.Path, lineno: int, row: dict[str, str], columns: Sequence[str]):
    """(len(columns),) float64 values of ``row``; raises naming the first bad column."""
    values = np.empty(len(columns))
    for i, c in enumerate(columns):
        try:
            values[i] = float(row[c])
        except ValueError:
            raise DataFormatError(path, f"{c}: not a number: {row[c]!r}", lineno) from None
        if not math.isfinite(values[i]):
            raise DataFormatError(path, f"{c}: non-finite value {row[c]!r}", lineno)
    return values


def _depth_key(image: str) -> str:
    """The pairing key of a colour image path: below ``images/`` (if it is), without suffix."""
    rel = pathlib.PurePosixPath(image)
    if rel.parts and rel.parts[0] == IMAGES_DIR:
        rel = pathlib.PurePosixPath(*rel.parts[1:])
    return rel.with_suffix("").as_posix()


def _depth_images(set_dir: pathlib.Path) -> dict[str, pathlib.Path]:
    """Depth images below ``depth/`` by pairing key (empty without a depth folder)."""
    root = set_dir / DEPTH_DIR
    if not root.is_dir():
        return {}
    found: dict[str, pathlib.Path] = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file() or path.suffix.lower() not in DEPTH_SUFFIXES:
            continue
        key = path.relative_to(root).with_suffix("").as_posix()
        if key in found:
            raise DataFormatError(path, f"a second depth image for {key} (also {found[key]})")
        found[key] = path
    return found
