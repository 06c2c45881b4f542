"""The Relformer pair CSV format: one (query, reference) image pair per row, read and written.

Header (note the unnamed seventh column, kept verbatim)::

    img_path_a,img_path_b,scene_a,scene_b,scene_id_a,scene_id_b,,x1_a,x2_a,x3_a,q1_a,q2_a,q3_a,
    q4_a,x1_b,x2_b,x3_b,q1_b,q2_b,q3_b,q4_b

``a`` is the query and ``b`` the reference image (as in Relformer's ``RelPoseDataset``). Image
paths are relative to the scene folder with a leading slash (``/seq-03/frame-000000.color.png``);
``x*`` is the camera position in the world and ``q*`` a w-first unit quaternion. The 7-Scenes lists
store the camera-to-world rotation (from ``pose.txt``); lists built from Cambridge's
``dataset_*.txt`` copy its world-to-camera quaternion, so the rotation convention is a parameter.
"""

from __future__ import annotations

import csv
import dataclasses
import pathlib
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np

from relformer_ros.atomic import atomic_open
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.geometry.poses import make_pose
from relformer_ros.geometry.rotations import matrix_to_quat, quat_to_matrix

RotationConvention = Literal["world_from_cam", "cam_from_world"]

HEADER = [
    "img_path_a", "img_path_b", "scene_a", "scene_b", "scene_id_a", "scene_id_b", "",
    "x1_a", "x2_a", "x3_a", "q1_a", "q2_a", "q3_a", "q4_a",
    "x1_b", "x2_b", "x3_b", "q1_b", "q2_b", "q3_b", "q4_b",
]  # fmt: skip
_POSE_COLUMNS = [f"{c}_{s}" for s in "ab" for c in ("x1", "x2", "x3", "q1", "q2", "q3", "q4")]
_REQUIRED = [c for c in HEADER if c]
QUAT_NORM_TOL = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class PairRecord:
    """One row of a pair file; ``a`` = query, ``b`` = reference, quaternions w-first as stored.

    ``source`` and ``line`` say where a row was read (None for records made in memory), so a
    later check of the row (e.g. its images exist) can name the file and line.
    """

    path_a: str
    path_b: str
    scene_a: str
    scene_b: str
    scene_id_a: int
    scene_id_b: int
    position_a: np.ndarray
    quat_a: np.ndarray
    position_b: np.ndarray
    quat_b: np.ndarray
    unnamed: str = ""
    source: pathlib.Path | None = None
    line: int | None = None

    def poses(
        self, rotation: RotationConvention = "world_from_cam"
    ) -> tuple[np.ndarray, np.ndarray]:
        """(world_from_a, world_from_b), each (4, 4), reading the quaternions as ``rotation``."""
        return (
            _pose(self.position_a, self.quat_a, rotation),
            _pose(self.position_b, self.quat_b, rotation),
        )


def _pose(position: np.ndarray, quat: np.ndarray, rotation: RotationConvention) -> np.ndarray:
    R = quat_to_matrix(np.asarray(quat, dtype=np.float64))
    if rotation == "cam_from_world":
        R = R.T
    elif rotation != "world_from_cam":
        raise ValueError(f"rotation must be 'world_from_cam' or 'cam_from_world', got {rotation!r}")
    return make_pose(R, np.asarray(position, dtype=np.float64))


def read_pair_file(path: str | pathlib.Path, quat_tol: float = QUAT_NORM_TOL) -> list[PairRecord]:
    """Read a Relformer pair CSV; extra columns are ignored, malformed rows raise with the line."""
    path = pathlib.Path(path)
    try:
        f = path.open(newline="", encoding="utf-8-sig")  # a BOM is not part of the header
    except FileNotFoundError:
        raise DataFormatError(path, "pair file not found") from None
    with f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise DataFormatError(path, "empty file, expected a header", 1) from None
        missing = [c for c in _REQUIRED if c not in header]
        if missing:
            raise DataFormatError(path, f"header lacks columns {missing}", 1)
        col = {name: header.index(name) for name in _REQUIRED}
        unnamed = header.index("") if "" in header else None
        records = []
        for row in reader:
            lineno = reader.line_num
            if not row or all(not x.strip() for x in row):
                continue
            if len(row) != len(header):
                raise DataFormatError(
                    path, f"expected {len(header)} columns, got {len(row)}", lineno
                )
            records.append(_parse_row(path, lineno, row, col, unnamed, quat_tol))
    return records


def _parse_row(
    path: pathlib.Path,
    lineno: int,
    row: list[str],
    col: Mapping[str, int],
    unnamed: int | None,
    quat_tol: float,
) -> PairRecord:
    try:
        values = np.array([float(row[col[c]]) for c in _POSE_COLUMNS])
        scene_ids = int(row[col["scene_id_a"]]), int(row[col["scene_id_b"]])
    except ValueError as e:
        raise DataFormatError(path, f"bad number ({e})", lineno) from None
    if not np.all(np.isfinite(values)):
        raise DataFormatError(path, "non-finite value (NaN or inf)", lineno)
    pos_a, q_a, pos_b, q_b = values[0:3], values[3:7], values[7:10], values[10:14]
    for name, q in (("a", q_a), ("b", q_b)):
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > quat_tol:
            raise DataFormatError(path, f"quaternion q*_{name} has norm {norm:.6f}, not 1", lineno)
    for name in ("img_path_a", "img_path_b"):
        if not row[col[name]].strip():
            raise DataFormatError(path, f"empty {name}", lineno)
    return PairRecord(
        path_a=row[col["img_path_a"]],
        path_b=row[col["img_path_b"]],
        scene_a=row[col["scene_a"]],
        scene_b=row[col["scene_b"]],
        scene_id_a=scene_ids[0],
        scene_id_b=scene_ids[1],
        position_a=pos_a,
        quat_a=q_a / np.linalg.norm(q_a),
        position_b=pos_b,
        quat_b=q_b / np.linalg.norm(q_b),
        unnamed="" if unnamed is None else row[unnamed],
        source=path,
        line=lineno,
    )


def write_pair_file(path: str | pathlib.Path, records: Sequence[PairRecord]) -> None:
    """Write ``records`` as a Relformer pair CSV (9 significant digits; atomically)."""
    with atomic_open(path, "w") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(HEADER)
        for r in records:
            nums = [*r.position_a, *r.quat_a, *r.position_b, *r.quat_b]
            writer.writerow(
                [r.path_a, r.path_b, r.scene_a, r.scene_b, r.scene_id_a, r.scene_id_b, r.unnamed]
                + [f"{v:.9g}" for v in nums]
            )


def record_from_frames(
    query: PosedFrame,
    reference: PosedFrame,
    scene_ids: Mapping[str, int] | None = None,
    rotation: RotationConvention = "world_from_cam",
) -> PairRecord:
    """A pair-file row for (query, reference); ``scene_ids`` maps scene names to ids (default 0)."""
    ids = scene_ids or {}

    def pos_quat(frame: PosedFrame) -> tuple[np.ndarray, np.ndarray]:
        R = frame.world_from_cam[:3, :3]
        return frame.position.copy(), matrix_to_quat(R.T if rotation == "cam_from_world" else R)

    pos_a, q_a = pos_quat(query)
    pos_b, q_b = pos_quat(reference)
    id_a, id_b = ids.get(query.scene, 0), ids.get(reference.scene, 0)
    return PairRecord(
        query.relative_image_path,
        reference.relative_image_path,
        query.scene,
        reference.scene,
        id_a,
        id_b,
        pos_a,
        q_a,
        pos_b,
        q_b,
        unnamed=str(id_a),
    )


def frames_from_record(
    record: PairRecord,
    dataset_root: str | pathlib.Path,
    rotation: RotationConvention = "world_from_cam",
    check_images: bool = True,
) -> tuple[PosedFrame, PosedFrame]:
    """(query, reference) frames of a row; images are ``dataset_root/<scene>/<img_path>``.

    check_images: raise ``DataFormatError`` if an image is not there, naming the pair file and
        line the record was read from (``record.source``, ``record.line``), rather than failing
        later, without either, when the image is loaded.
    """
    root = pathlib.Path(dataset_root)
    world_from_a, world_from_b = record.poses(rotation)
    frames = []
    for path, scene, pose in (
        (record.path_a, record.scene_a, world_from_a),
        (record.path_b, record.scene_b, world_from_b),
    ):
        rel = pathlib.PurePosixPath(path.lstrip("/"))
        image_path = root / scene / rel
        if check_images and not image_path.is_file():
            if record.source is None:
                raise DataFormatError(image_path, "image of a pair record not found")
            raise DataFormatError(record.source, f"image {image_path} not found", record.line)
        frames.append(
            PosedFrame(
                image_path=image_path,
                world_from_cam=pose,
                scene=scene,
                sequence=rel.parent.as_posix(),
                scene_dir=root / scene,
            )
        )
    return frames[0], frames[1]
