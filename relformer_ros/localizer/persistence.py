"""Saving and loading the anchor buffer: one versioned file, checksummed, written atomically.

Version 3 (written) is a ``record_file``: a JSON header holding the record's structure and a
table of its tensors, the tensors' raw bytes, a SHA-256 of the whole. The record::

    {"format": "relformer_ros.anchors", "format_version": 3, "frame_id": str,
     "model_fingerprint": str, "next_id": int, "image_camera": [w, h, fx, fy, cx, cy] | None,
     "anchors": [ {...}, ... ],
     "map": {"edges": [[a, b, (M, 2) int32], ...],
             "points": [[id, (N, 3) float64 points, (N,) float64 sigmas], ...]}}

Versions 1 and 2 (read) are ``torch.save`` files of the same record (``torch.load(weights_only=
True)``) with a ``checksum`` field, the SHA-256 of the rest (``payload_digest``). Version 3
spends a save of 1,000 anchors (~220 MB) mostly in hashing, writing and fsync, which release
the GIL (pickling version 2's ~10,000 tensors held it for about a second), so frames go on
being localized while it is written.

Each anchor record holds its local features (``local_features``: backend, keypoints,
descriptors, camera) and depth points; ``map`` holds the anchor map's verified anchor–anchor
matches and every anchor's world points exactly as computed, so a loaded map is the saved one
bit for bit. Version 1 files (before the geometric stage) have neither: they are read, and the
Localizer re-extracts local features from their kept images (or refuses a file without them).

The model fingerprint ties the stored features to the model that computed them: loading a file
made by another model is refused (or, by choice, the anchors are re-encoded from their stored
images). Saving goes to a temp file that is fsynced and renamed, so a crash mid-save leaves
the previous file intact; the temp files such a crash leaves are removed by the next save. A
save replaces only an anchor file of this format (never another file) and keeps its permission
bits. The checksum proves a file unchanged, not well-formed: ``anchor_checks`` checks every
field before the Localizer uses any of it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import pathlib
import pickle
import stat
import zipfile
from typing import Any

import numpy as np
import torch

from relformer_ros.atomic import atomic_write, remove_stale_temp_files
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.anchors import Anchor, AnchorBuffer
from relformer_ros.localizer.geometric.anchor_map import AnchorMap
from relformer_ros.localizer.geometric.features import LocalFeatures
from relformer_ros.localizer.record_file import (
    RecordFileError,
    is_record_file,
    read_header,
    read_record,
    write_record,
)
from relformer_ros.model.relformer import Features

FORMAT = "relformer_ros.anchors"
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
TORCH_VERSIONS = (1, 2)
"""Versions written by ``torch.save`` (with a ``checksum`` field); later ones: record files."""
FEATURE_NAMES = ("trans", "rot", "global_desc", "match")
# largest record pickle ``is_anchor_file`` reads (~0.85 MB per 1,000 anchors)
MAX_RECORD_PICKLE_BYTES = 1 << 30


class AnchorFileError(RuntimeError):
    """An anchor file is missing, corrupt, of another format/version, or from another model."""


def _intrinsics_list(intr: Intrinsics | None) -> list[float] | None:
    return None if intr is None else [intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy]


def intrinsics_from_list(values: list[float] | None) -> Intrinsics | None:
    """Inverse of the stored ``[width, height, fx, fy, cx, cy]`` form."""
    if values is None:
        return None
    return Intrinsics(int(values[0]), int(values[1]), *(float(v) for v in values[2:]))


def _anchor_record(a: Anchor) -> dict[str, Any]:
    return {
        "id": int(a.id),
        "world_from_cam": torch.from_numpy(np.ascontiguousarray(a.world_from_cam)),
        "frame_id": a.frame_id,
        "stamp_ns": int(a.stamp_ns),
        "features": {n: getattr(a.features, n) for n in FEATURE_NAMES},
        "descriptor": torch.from_numpy(np.ascontiguousarray(a.descriptor)),
        "thumbnail": torch.from_numpy(np.ascontiguousarray(a.thumbnail)),
        "intrinsics": _intrinsics_list(a.intrinsics),
        "image_png": torch.frombuffer(bytearray(a.image_png), dtype=torch.uint8)
        if a.image_png
        else torch.zeros(0, dtype=torch.uint8),
        "local_features": _local_record(a.local_features),
        "depth_points": None
        if a.depth_points is None
        else torch.from_numpy(np.ascontiguousarray(a.depth_points)),
    }


def _local_record(f: LocalFeatures | None) -> dict[str, Any] | None:
    if f is None:
        return None
    return {
        "backend": f.backend,
        "keypoints": torch.from_numpy(np.ascontiguousarray(f.keypoints)),
        "descriptors": torch.from_numpy(np.ascontiguousarray(f.descriptors)),
        "camera": _intrinsics_list(f.camera),
    }


def _local_from_record(r: dict[str, Any] | None) -> LocalFeatures | None:
    if r is None:
        return None
    return LocalFeatures(
        r["backend"],
        r["keypoints"].numpy(),
        r["descriptors"].numpy(),
        intrinsics_from_list(r["camera"]),
    )


def _map_record(state: MapState | None) -> dict[str, Any]:
    if state is None:
        return {"edges": [], "points": []}
    edges_, points_, sigmas_ = state
    edges = [
        [a, b, torch.from_numpy(np.ascontiguousarray(m))] for (a, b), m in sorted(edges_.items())
    ]
    points = [
        [
            i,
            torch.from_numpy(np.ascontiguousarray(points_[i])),
            torch.from_numpy(np.ascontiguousarray(sigmas_[i])),
        ]
        for i in points_
    ]
    return {"edges": edges, "points": points}


MapState = tuple[dict[tuple[int, int], np.ndarray], dict[int, np.ndarray], dict[int, np.ndarray]]


def map_state_from_payload(payload: dict[str, Any]) -> MapState | None:
    """(edges, points, sigmas) of a version-2 payload's anchor map; None for version 1."""
    if payload["format_version"] < 2:
        return None
    try:
        edges = {(int(a), int(b)): m.numpy() for a, b, m in payload["map"]["edges"]}
        points = {int(i): x.numpy() for i, x, _ in payload["map"]["points"]}
        sigmas = {int(i): sg.numpy() for i, _, sg in payload["map"]["points"]}
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise AnchorFileError(f"malformed: {e}") from None
    return edges, points, sigmas


def payload_digest(payload: dict[str, Any]) -> str:
    h = hashlib.sha256()

    def feed(value: Any) -> None:
        if isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            # bf16 has no numpy dtype: its bits go through int16 (an empty tensor has no
            # viewable storage, hence no view(torch.uint8))
            bits = t.view(torch.int16) if t.dtype == torch.bfloat16 else t
            h.update(bits.numpy().reshape(-1).view(np.uint8))  # the bytes, not a copy
        elif isinstance(value, dict):
            for k in sorted(value):
                h.update(f"K{k}".encode())
                feed(value[k])
        elif isinstance(value, list | tuple):
            h.update(f"L{len(value)}".encode())
            for v in value:
                feed(v)
        else:
            h.update(f"V{value!r}".encode())

    feed({k: v for k, v in payload.items() if k != "checksum"})
    return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class AnchorSnapshot:
    """What an anchor file holds, taken at one instant: the anchors (immutable), the id counter
    and the anchor map's state (edges, points, sigmas: arrays that are replaced, never changed
    in place). Cheap to take under the owner's lock; written without it."""

    frame_id: str
    next_id: int
    anchors: tuple[Anchor, ...]
    map_state: MapState | None = None

    @classmethod
    def of(cls, buffer: AnchorBuffer, anchor_map: AnchorMap | None = None) -> AnchorSnapshot:
        """The snapshot of ``buffer`` and ``anchor_map`` now (the caller holds their lock)."""
        state = None
        if anchor_map is not None:
            ids = anchor_map.ids
            state = (
                anchor_map.edges,
                {i: anchor_map.points(i) for i in ids},
                {i: anchor_map.sigmas(i) for i in ids},
            )
        return cls(buffer.frame_id, buffer.next_id, tuple(buffer), state)


def save_anchors(
    path: str | os.PathLike,
    buffer: AnchorBuffer | AnchorSnapshot,
    model_fingerprint: str,
    image_camera: Intrinsics | None = None,
    anchor_map: AnchorMap | None = None,
) -> pathlib.Path:
    """Write every anchor of ``buffer`` (and ``anchor_map``) to ``path`` atomically.

    buffer: the anchors, or an ``AnchorSnapshot`` of them and their map (``anchor_map`` is
        then ignored).
    image_camera: the camera of the anchors' stored images (the model's canonical input camera),
        needed to re-encode them with another model.
    """
    snap = buffer if isinstance(buffer, AnchorSnapshot) else AnchorSnapshot.of(buffer, anchor_map)
    payload: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "frame_id": snap.frame_id,
        "model_fingerprint": model_fingerprint,
        "next_id": snap.next_id,
        "image_camera": _intrinsics_list(image_camera),
        "anchors": [_anchor_record(a) for a in snap.anchors],
        "map": _map_record(snap.map_state),
    }
    return write_payload(payload, path)


def write_payload(payload: dict[str, Any], path: str | os.PathLike) -> pathlib.Path:
    """Write an anchor-file record to ``path`` as a version-3 file, atomically, replacing only
    an anchor file (``save_anchors`` builds the record; tests write crafted ones)."""
    path = pathlib.Path(path)
    check_replaceable(path)
    remove_stale_temp_files(path)
    try:
        atomic_write(path, lambda f: write_record(f, payload), private=True)
        _WRITTEN[os.path.abspath(path)] = _identity(os.stat(path))
    except OSError as e:
        raise AnchorFileError(f"cannot write anchor file {path}: {e.strerror or e}") from e
    return path


# path -> identity of the anchor file this process wrote there last: a save over it needs no
# look at its header (a tenth of a second of Python at 1,000 anchors, beside the frames)
_WRITTEN: dict[str, tuple[int, ...]] = {}


def _identity(st: os.stat_result) -> tuple[int, ...]:
    """A file's device, inode, size and change times: what replacing or editing it changes."""
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def check_replaceable(path: pathlib.Path) -> None:
    """Refuse to save over anything but an anchor file of this format (or nothing): one whose
    header says so, or the file this process wrote there last, unchanged since."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise AnchorFileError(f"cannot write anchor file {path}: {e.strerror or e}") from e
    if not stat.S_ISREG(st.st_mode):
        raise AnchorFileError(f"{path} is not a regular file; refusing to replace it")
    if _WRITTEN.get(os.path.abspath(path)) == _identity(st):
        return  # the file this process wrote, untouched since
    if not is_anchor_file(path):
        raise AnchorFileError(f"{path} exists and is not a {FORMAT} file; refusing to replace it")


class _InertUnpickler(pickle.Unpickler):
    """Unpickles the record structure of a ``torch.save`` pickle and nothing else: every class
    it names is a stand-in that does nothing (no import, no code run), every tensor None."""

    def find_class(self, module: str, name: str) -> Any:
        return _Inert

    def persistent_load(self, pid: Any) -> None:
        return None


class _Inert:
    """Whatever a pickle builds from a class: takes any arguments, state and items, keeps none."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        pass

    def __setitem__(self, key: Any, value: Any) -> None:
        pass

    def append(self, value: Any) -> None:
        pass

    def extend(self, values: Any) -> None:
        pass


def is_anchor_file(path: pathlib.Path) -> bool:
    """Whether ``path`` holds a record tagged with this FORMAT: a record file whose header
    says so, or a ``torch.save`` archive (versions 1–2) whose pickle does. Reads the header or
    the pickle only, not the tensors (a tenth of a second for a version-2 file of 1,000
    anchors, where ``torch.load`` takes 1.6 s and the file's size in memory); checksum and
    fields are not checked (``read_anchor_file`` does that)."""
    try:
        with open(path, "rb") as f:
            if is_record_file(f):
                f.seek(0)
                record = read_header(f, os.fstat(f.fileno()).st_size)["record"]
                return isinstance(record, dict) and record.get("format") == FORMAT
    except (OSError, RecordFileError):
        return False
    try:
        with zipfile.ZipFile(path) as archive:
            records = [i for i in archive.infolist() if i.filename.count("/") == 1]
            pickles = [i for i in records if i.filename.endswith("/data.pkl")]
            if len(pickles) != 1 or pickles[0].file_size > MAX_RECORD_PICKLE_BYTES:
                return False
            payload = _InertUnpickler(io.BytesIO(archive.read(pickles[0]))).load()
    except Exception:  # not a zip, a damaged one, or a pickle that does not parse
        return False
    return isinstance(payload, dict) and payload.get("format") == FORMAT


def read_anchor_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read and verify an anchor file (format, version, checksum); raises AnchorFileError.

    The messages never quote the file's content (it may not be an anchor file at all).
    """
    path = pathlib.Path(path)
    payload, in_record_file = _read_payload(path)
    version = payload.get("format_version")
    if type(version) is not int or version not in READABLE_VERSIONS:
        raise AnchorFileError(
            f"{path}: format version {version!r}, this code reads "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    if in_record_file != (version not in TORCH_VERSIONS):
        raise AnchorFileError(f"{path}: format version {version} in the wrong container")
    if in_record_file:
        return payload  # its checksum covered every byte
    try:
        digest = payload_digest(payload)
    except Exception:  # a field the writer never produces (an unhashable key, a quantized tensor)
        digest = None
    if payload.get("checksum") != digest:
        raise AnchorFileError(f"{path}: checksum mismatch: the file is corrupt or was edited")
    return payload


def _read_payload(path: pathlib.Path) -> tuple[dict[str, Any], bool]:
    """(the payload of a regular file tagged with this FORMAT, whether it came from a record
    file: then its bytes are verified; a torch file's checksum field is not checked here)."""
    try:
        # O_NONBLOCK: a FIFO must not hang the reader; fstat then tells what was opened
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise AnchorFileError(f"{path}: no such anchor file") from None
    except OSError as e:  # e.g. a folder on the way that this user may not enter
        raise AnchorFileError(f"{path}: cannot read anchor file: {e.strerror or e}") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise AnchorFileError(f"{path}: not a regular file")
        in_record_file = is_record_file(f)
        f.seek(0)
        try:
            if in_record_file:
                payload = read_record(f, os.fstat(fd).st_size)
            else:
                payload = torch.load(f, map_location="cpu", weights_only=True)
        except RecordFileError as e:
            if str(e) == "checksum mismatch":
                raise AnchorFileError(
                    f"{path}: checksum mismatch: the file is corrupt or was edited"
                ) from None
            raise AnchorFileError(f"{path}: unreadable ({e})") from None
        except Exception:
            # torch's message quotes the bytes it choked on: not repeated here
            raise AnchorFileError(f"{path}: unreadable (truncated or not an anchor file)") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise AnchorFileError(f"{path}: not a {FORMAT} file")
    return payload, in_record_file


def anchors_from_payload(payload: dict[str, Any]) -> list[Anchor]:
    """The Anchor objects stored in a verified payload (arrays exactly as saved)."""
    anchors = []
    for r in payload["anchors"]:
        anchors.append(
            Anchor(
                id=int(r["id"]),
                world_from_cam=r["world_from_cam"].numpy(),
                frame_id=r["frame_id"],
                stamp_ns=int(r["stamp_ns"]),
                features=Features(**r["features"]),
                descriptor=r["descriptor"].numpy(),
                thumbnail=r["thumbnail"].numpy(),
                intrinsics=intrinsics_from_list(r["intrinsics"]),
                image_png=r["image_png"].numpy().tobytes(),
                local_features=_local_from_record(r.get("local_features")),
                depth_points=None if r.get("depth_points") is None else r["depth_points"].numpy(),
            )
        )
    return anchors
