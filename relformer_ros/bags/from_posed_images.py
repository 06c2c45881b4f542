"""Convert a posed-image set (``poses.csv``, ``intrinsics.csv``: ``data.posed_images``) into a bag.

A user's own photographs with known poses (a survey, SfM, a motion-capture room): every
``mapping_every``-th image, from the first, goes into the ``mapping`` segment (the anchors), the
others into the ``query`` segment, as the protocol of the project's real-image figures
(anchors = ``images[0::2]``). A bag carries one camera, so every image must have the same
intrinsics; depth images are not written (bags carry none: give them to ``add_anchor``).
"""

from __future__ import annotations

import pathlib

from relformer_ros.bags import layout
from relformer_ros.bags.from_seven_scenes import ConvertOptions, load_frames, pick, write_roles
from relformer_ros.bags.writer import SequenceSource
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.posed_images import read_posed_images


def one_camera(frames: list[PosedFrame], set_dir: pathlib.Path) -> Intrinsics:
    """The camera every frame shares; ValueError naming the first image with another."""
    first = frames[0]
    for frame in frames[1:]:
        if frame.intrinsics != first.intrinsics:
            raise ValueError(
                f"{set_dir}: {frame.image_path.name} has another camera ({frame.intrinsics}) "
                f"than {first.image_path.name} ({first.intrinsics}); a bag carries one camera"
            )
    assert first.intrinsics is not None  # read_posed_images gives every frame its row
    return first.intrinsics


def convert_posed_images(
    set_dir: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    mapping_every: int = 2,
    separate_bags: bool = False,
    options: ConvertOptions = ConvertOptions(),
) -> dict[pathlib.Path, list[layout.Segment]]:
    """A posed-image set -> bag(s): images ``[0::mapping_every]`` (after ``options``' stride
    and frame limit) as ``mapping``, the rest as ``query`` (none with ``mapping_every`` 1).

    Raises:
        DataFormatError: the set's CSVs or images (``read_posed_images``).
        ValueError: ``mapping_every`` < 1, no images, or images of different cameras.
    """
    set_dir = pathlib.Path(set_dir).absolute()  # "." names the set too
    if mapping_every < 1:
        raise ValueError(f"mapping_every must be >= 1, got {mapping_every}")
    frames = pick(read_posed_images(set_dir), options)
    if not frames:
        raise ValueError(f"{set_dir}: no images in its poses.csv")
    camera = one_camera(frames, set_dir)
    mapping = frames[::mapping_every]
    query = [f for i, f in enumerate(frames) if i % mapping_every]
    roles = tuple(
        [SequenceSource(f"{set_dir.name}-{role}", role, load_frames(group), len(group))]
        if group
        else []
        for role, group in (("mapping", mapping), ("query", query))
    )
    return write_roles(pathlib.Path(out), roles, camera, separate_bags, options)
