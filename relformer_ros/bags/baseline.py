"""The nearest-anchor baseline of a query bag: the pose of the anchor retrieval ranks first.

For each query image, the pose of the anchor whose global descriptor is the most similar: the
first of the anchors the localizer fuses. It is what retrieval alone gives, so it is what a
relative pose regressor has to beat.
"""

from __future__ import annotations

import pathlib
from collections.abc import Collection

import numpy as np

from relformer_ros.bags import layout, messages
from relformer_ros.bags.trajectory import Trajectory, iter_messages
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import Undistortion, distortion_mode
from relformer_ros.localizer.localizer import Localizer


def _cameras(
    bag: pathlib.Path, topic: str, images: str
) -> dict[int, tuple[Intrinsics, Undistortion | None]]:
    return {
        messages.stamp_ns_of(msg): messages.camera_from_camera_info_message(msg, images)
        for _, _, _, msg in iter_messages(bag, (topic,))
    }


def retrieval_baseline(
    localizer: Localizer,
    query_bag: str | pathlib.Path,
    stamps_ns: Collection[int] | None = None,
    *,
    image_topic: str = layout.IMAGE_TOPIC,
    camera_info_topic: str = layout.CAMERA_INFO_TOPIC,
    progress: bool = False,
) -> Trajectory:
    """The pose of the top retrieved anchor for each image of ``query_bag``.

    Args:
        localizer: holds the anchors (e.g. loaded from the node's ``save_anchors`` file).
        stamps_ns: only the images with these header stamps (default: all).
        progress: show a tqdm bar.

    Returns:
        One pose per image that retrieved an anchor, stamped with the image's stamp, in the
        localizer's map frame.
    """
    from tqdm import tqdm

    bag = pathlib.Path(query_bag)
    cameras = _cameras(bag, camera_info_topic, distortion_mode("auto", image_topic))
    wanted = None if stamps_ns is None else {int(s) for s in stamps_ns}
    stamps, poses = [], []
    total = None if wanted is None else len(wanted)
    bar = tqdm(total=total, desc="nearest-anchor baseline", unit="frame", disable=not progress)
    with bar:
        for _, _, _, msg in iter_messages(bag, (image_topic,)):
            stamp = messages.stamp_ns_of(msg)
            if wanted is not None and stamp not in wanted:
                continue
            rgb = messages.rgb_from_image_message(msg)
            intrinsics, undistortion = cameras.get(stamp, (None, None))
            if undistortion is not None:  # raw frames of a lens, undistorted as the node does
                rgb = undistortion.apply(rgb)
            ids, _ = localizer.retrieve(rgb, intrinsics)
            bar.update(1)
            if ids:
                stamps.append(stamp)
                poses.append(localizer.buffer.get(ids[0]).world_from_cam)
    return Trajectory.from_unsorted(
        np.array(stamps, dtype=np.int64),
        np.array(poses, dtype=np.float64).reshape(-1, 4, 4),
        localizer.cfg.map_frame,
    )
