"""Field-by-field checks of a read anchor file against the running model, before any of it is used.

A checksum proves only that a file is as its writer left it, not that its writer was this code:
a crafted (or buggy) file with a valid checksum can hold NaN or non-rigid poses, short
descriptors, feature maps of another shape or duplicate ids. ``check_payload`` refuses all of
that with one ``AnchorFileError`` line naming the anchor and the field, so that loading either
swaps in a usable set or changes nothing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import torch

from relformer_ros.data.compressed_header import ImageHeaderError, read_compressed_header
from relformer_ros.geometry.poses import check_rigid
from relformer_ros.localizer.anchors import MAX_ANCHOR_ID
from relformer_ros.localizer.geometric.features import DESCRIPTOR_SIZE
from relformer_ros.localizer.persistence import FEATURE_NAMES, AnchorFileError

POSE_TOL = 1e-3
"""Rotation orthonormality tolerance, as for add_anchor poses (anchor_editing.QUAT_TOL)."""
MAX_ID = 2**63 - 1
MAX_KEPT_IMAGE_PIXELS = 4096 * 4096
"""Largest kept image (``image_png``) a file may hold: the model's input is far smaller, and a
few hundred bytes of PNG can claim enough pixels to exhaust memory when decoded."""
FEATURE_DTYPES = (torch.float16, torch.bfloat16, torch.float32)
RECORD_KEYS = (
    "world_from_cam",
    "frame_id",
    "stamp_ns",
    "features",
    "descriptor",
    "thumbnail",
    "intrinsics",
    "image_png",
)
"""Keys every anchor record has (local_features and depth_points: version 2 only)."""


@dataclasses.dataclass(frozen=True)
class AnchorLayout:
    """What an anchor of the running model holds.

    descriptor_size: D of the (D,) global descriptor.
    feature_shapes: per ``Features`` field, the shape of one image's map without the batch
        dimension, or None for a field the model does not use.
    """

    descriptor_size: int
    feature_shapes: tuple[tuple[str, tuple[int, ...] | None], ...]


class _RefusedError(ValueError):
    """One field is wrong (turned into AnchorFileError with where it is)."""


def check_payload(payload: Mapping[str, Any], layout: AnchorLayout | None) -> None:
    """Raise AnchorFileError unless every field of ``payload`` is well-formed.

    layout: the running model's shapes; None skips the model-dependent checks (a file of
    another model, whose features are recomputed).
    """
    try:
        _check_header(payload)
    except _RefusedError as e:
        raise AnchorFileError(str(e)) from None
    seen: set[int] = set()
    for i, record in enumerate(payload["anchors"]):
        try:
            anchor_id = _check_record(i, record, payload["frame_id"], layout)
        except _RefusedError as e:
            raise AnchorFileError(str(e)) from None
        if anchor_id in seen:
            raise AnchorFileError(f"anchor record {i}: duplicate anchor id {anchor_id}")
        seen.add(anchor_id)
    if payload["format_version"] >= 2:
        try:
            _check_map(payload.get("map"))
        except _RefusedError as e:
            raise AnchorFileError(f"anchor map: {e}") from None


def _check_header(payload: Mapping[str, Any]) -> None:
    for key, kind in (("frame_id", str), ("model_fingerprint", str)):
        if not isinstance(payload.get(key), kind):
            raise _RefusedError(f"{key} is missing or not a {kind.__name__}")
    _integer(payload.get("next_id"), "next_id", 1, MAX_ANCHOR_ID + 1)
    if "image_camera" not in payload:
        raise _RefusedError("image_camera is missing")
    if payload["image_camera"] is not None:
        _intrinsics(payload["image_camera"], "image_camera")
    if not isinstance(payload.get("anchors"), list):
        raise _RefusedError("anchors is missing or not a list")


def _check_record(i: int, r: Any, frame_id: str, layout: AnchorLayout | None) -> int:
    if not isinstance(r, dict):
        raise _RefusedError(f"anchor record {i} is not a record")
    try:
        anchor_id = _integer(r.get("id"), "id", 1, MAX_ANCHOR_ID)
    except _RefusedError as e:
        raise _RefusedError(f"anchor record {i}: {e}") from None
    try:
        _check_fields(r, frame_id, layout)
    except _RefusedError as e:
        raise _RefusedError(f"anchor {anchor_id}: {e}") from None
    return anchor_id


def _check_fields(r: dict[str, Any], frame_id: str, layout: AnchorLayout | None) -> None:
    missing = [k for k in RECORD_KEYS if k not in r]
    if missing:
        raise _RefusedError(f"{', '.join(missing)} missing")
    try:
        check_rigid(_tensor(r, "world_from_cam", (torch.float64,), 2).numpy(), "pose", POSE_TOL)
    except ValueError as e:
        raise _RefusedError(str(e)) from None
    if r.get("frame_id") != frame_id:
        raise _RefusedError(f"frame_id is not the file's frame {frame_id!r}")
    _integer(r.get("stamp_ns"), "stamp_ns", -MAX_ID)
    _check_features(r.get("features"), layout)
    desc = _tensor(r, "descriptor", (torch.float32,), 1, finite=True)
    if layout is not None and desc.shape[0] != layout.descriptor_size:
        raise _RefusedError(
            f"descriptor has {desc.shape[0]} values, the model's has {layout.descriptor_size}"
        )
    thumb = _tensor(r, "thumbnail", (torch.uint8,), 3)
    if thumb.shape[2] != 3:
        raise _RefusedError(f"thumbnail must be (h, w, 3), got {tuple(thumb.shape)}")
    if r.get("intrinsics") is not None:
        _intrinsics(r["intrinsics"], "intrinsics")
    _check_kept_image(_tensor(r, "image_png", (torch.uint8,), 1))
    n = _check_local(r.get("local_features"))
    if r.get("depth_points") is not None:
        points = _tensor(r, "depth_points", (torch.float64,), 2)
        if n is None or tuple(points.shape) != (n, 3):
            raise _RefusedError(
                f"depth_points must be (N, 3) for its N keypoints, got {points.shape}"
            )


def _check_kept_image(data: torch.Tensor) -> None:
    """An empty ``image_png`` (none kept), or a PNG whose header gives a plausible size; the
    pixels are decoded only when used (re-encoding, re-extraction), which refuses bad data."""
    if data.numel() == 0:
        return
    try:
        header = read_compressed_header(data[:4096].numpy().tobytes())
    except ImageHeaderError:
        header = None
    if header is None or header.kind != "png":  # the bytes are not quoted
        raise _RefusedError("image_png is not a PNG image")
    if header.pixels > MAX_KEPT_IMAGE_PIXELS:
        raise _RefusedError(
            f"image_png claims {header.width}x{header.height} pixels, more than the "
            f"{MAX_KEPT_IMAGE_PIXELS} a kept image may have"
        )


def _check_features(features: Any, layout: AnchorLayout | None) -> None:
    if not isinstance(features, dict) or set(features) != set(FEATURE_NAMES):
        raise _RefusedError(f"features must hold exactly {', '.join(FEATURE_NAMES)}")
    expected = dict(layout.feature_shapes) if layout is not None else {}
    for name in FEATURE_NAMES:
        t = features[name]
        if t is None:
            if expected.get(name) is not None:
                raise _RefusedError(f"feature {name} is missing (the model uses it)")
            continue
        t = _tensor(features, name, FEATURE_DTYPES, None, finite=True, what=f"feature {name}")
        if layout is None:
            continue
        shape = expected.get(name)
        if shape is None or tuple(t.shape) != (1, *shape):
            want = "none" if shape is None else str((1, *shape))
            raise _RefusedError(f"feature {name} has shape {tuple(t.shape)}, the model's is {want}")


def _check_local(local: Any) -> int | None:
    """The keypoint count of a local-features record (None without one)."""
    if local is None:
        return None
    backend = local.get("backend") if isinstance(local, dict) else None
    if not isinstance(backend, str) or backend not in DESCRIPTOR_SIZE:
        raise _RefusedError("local_features is malformed or of an unknown backend")
    kp = _tensor(local, "keypoints", (torch.float32,), 2, finite=True, what="keypoints")
    desc = _tensor(local, "descriptors", (torch.uint8,), 2, what="local descriptors")
    width = DESCRIPTOR_SIZE[local["backend"]]
    if kp.shape[1] != 2 or tuple(desc.shape) != (kp.shape[0], width):
        raise _RefusedError(
            f"local features: keypoints {tuple(kp.shape)} and descriptors "
            f"{tuple(desc.shape)} are not (N, 2) and (N, {width})"
        )
    _intrinsics(local.get("camera"), "local feature camera")
    return kp.shape[0]


def _check_map(anchor_map: Any) -> None:
    if not isinstance(anchor_map, dict):
        raise _RefusedError("missing")
    edges, points = anchor_map.get("edges"), anchor_map.get("points")
    if not isinstance(edges, list) or not isinstance(points, list):
        raise _RefusedError("edges and points must be lists")
    for e in edges:
        if not isinstance(e, list | tuple) or len(e) != 3:
            raise _RefusedError("an edge is not [a, b, matches]")
        _integer(e[0], "edge anchor", 1, MAX_ANCHOR_ID)
        _integer(e[1], "edge anchor", 1, MAX_ANCHOR_ID)
        m = _tensor({"matches": e[2]}, "matches", (torch.int32,), 2, what="edge matches")
        if m.shape[1] != 2:
            raise _RefusedError(f"edge matches must be (M, 2), got {tuple(m.shape)}")
    for p in points:
        if not isinstance(p, list | tuple) or len(p) != 3:
            raise _RefusedError("a points entry is not [id, points, sigmas]")
        _integer(p[0], "points anchor", 1, MAX_ANCHOR_ID)
        _tensor({"points": p[1]}, "points", (torch.float64,), 2, what="map points")
        _tensor({"sigmas": p[2]}, "sigmas", (torch.float64,), 1, what="map point sigmas")


def _integer(value: Any, name: str, low: int, high: int = MAX_ID) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _RefusedError(f"{name} is not an integer in [{low}, {high}]")
    return value


def _intrinsics(values: Any, name: str) -> None:
    if not isinstance(values, list | tuple) or len(values) != 6:
        raise _RefusedError(f"{name} is not [width, height, fx, fy, cx, cy]")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise _RefusedError(f"{name} holds a value that is not a finite number")
    width, height, fx, fy = values[:4]
    if width != int(width) or height != int(height) or width < 1 or height < 1:
        raise _RefusedError(f"{name}: width and height must be positive integers")
    if fx <= 0 or fy <= 0:
        raise _RefusedError(f"{name}: focal lengths must be positive")


def _tensor(
    holder: Mapping[str, Any],
    key: str,
    dtypes: tuple[torch.dtype, ...],
    ndim: int | None,
    finite: bool = False,
    what: str | None = None,
) -> torch.Tensor:
    what = what or key
    t = holder.get(key)
    plain = isinstance(t, torch.Tensor) and t.layout == torch.strided and not t.requires_grad
    if not plain or t.dtype not in dtypes or t.device.type != "cpu":
        kinds = " or ".join(str(d).removeprefix("torch.") for d in dtypes)
        raise _RefusedError(f"{what} is missing or not a dense {kinds} tensor")
    if ndim is not None and t.ndim != ndim:
        raise _RefusedError(f"{what} must have {ndim} dimensions, got shape {tuple(t.shape)}")
    if finite and not bool(torch.isfinite(t).all()):
        raise _RefusedError(f"{what} contains NaN or inf")
    return t
