"""Convert 7-Scenes-format folders (real, or written by the synthetic renderer) into bags.

Train-split sequences become ``mapping`` segments (anchor keyframes), test-split sequences
``query`` segments. Either one bag holds all of them one after another (the segment time
ranges are in the bag metadata), or each role gets its own bag (``<out>/mapping``,
``<out>/query``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pathlib
from collections.abc import Iterator, Sequence

import numpy as np

from relformer_ros.bags import layout
from relformer_ros.bags.odometry import OdometryDrift
from relformer_ros.bags.writer import SequenceSource, check_can_create, write_posed_bag
from relformer_ros.data import image_io, seven_scenes
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.lens import Lens

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ConvertOptions:
    """How frames are picked and stamped.

    Attributes:
        storage: ``mcap`` (default) or ``sqlite3``.
        start_ns: header stamp of the first frame.
        rate_hz: frame rate of the stamps.
        gap_s: silence between consecutive sequences.
        stride: keep every ``stride``-th frame.
        max_frames: keep at most this many frames per sequence (None: all).
        progress: show a tqdm bar per sequence.
        odometry: also write drifting odometry on /tf and the camera extrinsic on /tf_static
            (``bags.odometry.OdometryDrift``'s defaults), for testing map -> odom.
        lens: write the raw images of a camera with this lens instead (``write_posed_bag``),
            for testing the node's undistortion.
    """

    storage: str = "mcap"
    start_ns: int = layout.DEFAULT_START_NS
    rate_hz: float = layout.RATE_HZ
    gap_s: float = 1.0
    stride: int = 1
    max_frames: int | None = None
    progress: bool = False
    odometry: bool = False
    lens: Lens | None = None


def pick(frames: list[PosedFrame], options: ConvertOptions) -> list[PosedFrame]:
    """Every ``stride``-th frame, at most ``max_frames``."""
    if options.stride < 1:
        raise ValueError(f"stride must be >= 1, got {options.stride}")
    picked = frames[:: options.stride]
    return picked if options.max_frames is None else picked[: options.max_frames]


def load_frames(frames: list[PosedFrame]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    for frame in frames:
        yield image_io.read_rgb(frame.image_path), frame.world_from_cam


def _intrinsics(frames: list[PosedFrame], scene_dir: pathlib.Path) -> Intrinsics:
    first = frames[0]
    intr = first.intrinsics or Intrinsics.seven_scenes()
    height, width = image_io.read_rgb(first.image_path).shape[:2]
    if (intr.width, intr.height) != (width, height):
        logger.info("%s: scaling intrinsics to the %dx%d images", scene_dir, width, height)
        intr = intr.scaled(width, height)
    return intr


def _sources(
    scene_dir: pathlib.Path, split: str, role: str, options: ConvertOptions
) -> list[tuple[SequenceSource, list[PosedFrame]]]:
    frames = seven_scenes.read_seven_scenes(scene_dir, split)  # type: ignore[arg-type]
    names = sorted({f.sequence for f in frames})
    out = []
    for name in names:
        picked = pick([f for f in frames if f.sequence == name], options)
        if picked:
            out.append((SequenceSource(name, role, load_frames(picked), len(picked)), picked))
    return out


def convert_sequence(
    seq_dir: str | pathlib.Path,
    out_bag: str | pathlib.Path,
    role: str = "query",
    options: ConvertOptions = ConvertOptions(),
) -> list[layout.Segment]:
    """One ``seq-XX`` folder (inside a scene folder) -> one bag with a single ``role`` segment."""
    # "." or "../seq-01" name the folder itself (normalised, symlinks kept: their name counts)
    seq_dir = pathlib.Path(os.path.abspath(seq_dir))
    if not seq_dir.is_dir():
        raise ValueError(f"{seq_dir}: sequence folder not found")
    if not seq_dir.name.startswith("seq-"):
        raise ValueError(
            f"{seq_dir}: not a 7-Scenes sequence folder (expected a seq-XX folder inside a scene "
            "folder; for a whole scene pass the scene folder)"
        )
    scene_dir = seq_dir.parent
    frames = [
        f for f in seven_scenes.read_seven_scenes(scene_dir, "all") if f.sequence == seq_dir.name
    ]
    picked = pick(frames, options)
    if not picked:
        raise ValueError(f"{seq_dir}: no frame-XXXXXX.color.png frames")
    source = SequenceSource(seq_dir.name, role, load_frames(picked), len(picked))
    return _write(out_bag, [source], _intrinsics(picked, scene_dir), options)


def convert_scene(
    scene_dir: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    separate_bags: bool = False,
    options: ConvertOptions = ConvertOptions(),
) -> dict[pathlib.Path, list[layout.Segment]]:
    """A scene folder -> bag(s): train split as ``mapping``, test split as ``query``.

    Args:
        scene_dir: a folder with TrainSplit.txt / TestSplit.txt and ``seq-XX`` folders.
        out: the bag path, or with ``separate_bags`` a folder receiving ``mapping`` and ``query``.
        separate_bags: one bag per role instead of one bag with both.
        options: storage, stamps, frame selection.

    Returns:
        The written bag paths and their segments.
    """
    scene_dir = pathlib.Path(scene_dir)
    out = pathlib.Path(out)
    mapping = _sources(scene_dir, "train", "mapping", options)
    query = _sources(scene_dir, "test", "query", options)
    everything = mapping + query
    if not everything:
        raise ValueError(f"{scene_dir}: the split files list no sequences with frames")
    intrinsics = _intrinsics(everything[0][1], scene_dir)
    roles = ([s for s, _ in mapping], [s for s, _ in query])
    return write_roles(out, roles, intrinsics, separate_bags, options)


def write_roles(
    out: pathlib.Path,
    roles: tuple[list[SequenceSource], list[SequenceSource]],
    intrinsics: Intrinsics,
    separate_bags: bool,
    options: ConvertOptions,
) -> dict[pathlib.Path, list[layout.Segment]]:
    """The (mapping, query) sequences into one bag ``out``, or ``out/mapping`` and
    ``out/query`` on one time line; the written bags and their segments."""
    if not separate_bags:
        return {out: _write(out, [*roles[0], *roles[1]], intrinsics, options)}
    for role, group in zip(("mapping", "query"), roles, strict=True):
        if group:  # before either is written: never a stale pair
            check_can_create(out / role)
    written = {}
    start_ns = options.start_ns
    for role, group in zip(("mapping", "query"), roles, strict=True):
        if not group:
            continue
        opts = dataclasses.replace(options, start_ns=start_ns)
        segments = _write(out / role, group, intrinsics, opts)
        written[out / role] = segments
        # keep the two bags on one time line, as if recorded one after the other: the stamps
        # one bag of both would have (a frame period, then the gap)
        start_ns = segments[-1].end_ns + round(1e9 / options.rate_hz) + round(options.gap_s * 1e9)
    return written


def _write(
    path: str | pathlib.Path,
    sources: Sequence[SequenceSource],
    intrinsics: Intrinsics,
    options: ConvertOptions,
) -> list[layout.Segment]:
    return write_posed_bag(
        path,
        sources,
        intrinsics,
        storage=options.storage,
        start_ns=options.start_ns,
        rate_hz=options.rate_hz,
        gap_s=options.gap_s,
        progress=options.progress,
        odometry=OdometryDrift() if options.odometry else None,
        lens=options.lens,
    )
