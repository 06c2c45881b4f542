"""Writes rendered frames in the 7-Scenes on-disk format (``relformer_ros.data.seven_scenes``).

The split files are what makes a folder a scene for the reader, so they are the completion
marker: the writer removes old ones when it opens a folder, and writes the new ones (atomically)
only after every queued image is written and every frame file and folder fsynced. A render
interrupted at any point (a killed process or a power loss), even over an older scene in the
same folder, leaves a folder the reader refuses, never a mix of two renders or a marked scene
with missing frames.

It writes only into an empty folder or one it wrote before (``WRITER_MARK``, or a finished
render's ``SCENE_INFO_FILE``): a folder of other files (a user's 7-Scenes scene, a dataset)
is refused before anything in it changes.
"""

from __future__ import annotations

import concurrent.futures
import os
import pathlib
from collections.abc import Iterable

import numpy as np

from relformer_ros.atomic import atomic_write_text, fsync_dir
from relformer_ros.data import image_io
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.seven_scenes import (
    CAMERA_FILE,
    SPLIT_FILES,
    write_pose_file,
    write_split_file,
)

SCENE_INFO_FILE = "synthetic.yaml"
"""What a finished render records about itself (seed, config): written last."""
WRITER_MARK = ".relformer-scene"
"""Written first into a folder the writer takes: a render killed on the way may be redone."""


def check_scene_target(scene_dir: pathlib.Path) -> None:
    """FileExistsError unless ``scene_dir`` is absent, empty or a folder this writer wrote."""
    if not scene_dir.exists():
        return
    if not scene_dir.is_dir():
        raise FileExistsError(f"{scene_dir} exists and is not a folder")
    ours = (scene_dir / WRITER_MARK).exists() or (scene_dir / SCENE_INFO_FILE).exists()
    if not ours and any(scene_dir.iterdir()):
        raise FileExistsError(
            f"{scene_dir} holds files that are not a render of this project (no {WRITER_MARK} "
            f"or {SCENE_INFO_FILE}): a scene is rendered only into an empty folder or over an "
            "earlier render; choose another folder"
        )


class SevenScenesWriter:
    """Writes one scene folder; PNG encoding runs on a background thread (OpenCV drops the GIL).

    Use as a context manager, or call ``close()`` to wait for pending writes.

    Args:
        scene_dir: the scene folder to create.
        intrinsics: written to ``camera.txt``.
        png_compression: zlib level 0-9 (1 is fast and only slightly larger).
    """

    def __init__(
        self, scene_dir: str | pathlib.Path, intrinsics: Intrinsics, png_compression: int = 1
    ) -> None:
        self.scene_dir = pathlib.Path(scene_dir)
        check_scene_target(self.scene_dir)
        self.scene_dir.mkdir(parents=True, exist_ok=True)
        (self.scene_dir / WRITER_MARK).touch()
        for name in SPLIT_FILES.values():  # an older scene here is no longer complete
            (self.scene_dir / name).unlink(missing_ok=True)
        fsync_dir(self.scene_dir)  # on disk before any of the new frames
        atomic_write_text(self.scene_dir / CAMERA_FILE, intrinsics.to_line() + "\n")
        self.png_compression = png_compression
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        self._pending: list[concurrent.futures.Future] = []
        self._sequences: set[int] = set()

    @staticmethod
    def sequence_dir_name(sequence: int) -> str:
        """``seq-XX`` for a 1-based sequence number."""
        return f"seq-{sequence:02d}"

    def write_frame(
        self,
        sequence: int,
        index: int,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        world_from_cam: np.ndarray,
    ) -> None:
        """Queue ``frame-<index>.{color.png,depth.png,pose.txt}`` in ``seq-<sequence>``."""
        seq_dir = self.scene_dir / self.sequence_dir_name(sequence)
        if sequence not in self._sequences:
            self._start_sequence(seq_dir)
            self._sequences.add(sequence)
        stem = seq_dir / f"frame-{index:06d}"
        write_pose_file(f"{stem}.pose.txt", world_from_cam)
        pending = []
        for f in self._pending:
            if f.done():
                f.result()  # re-raises a failed write now rather than at close()
            else:
                pending.append(f)
        if len(pending) > 8:  # bound the queue so rendering cannot outrun the disk
            pending.pop(0).result()
        depth = None if depth is None else depth.copy()
        job = self._pool.submit(self._encode, str(stem), rgb.copy(), depth, self.png_compression)
        self._pending = [*pending, job]

    @staticmethod
    def _start_sequence(seq_dir: pathlib.Path) -> None:
        """Create ``seq_dir``, removing the frames an older render left there."""
        seq_dir.mkdir(exist_ok=True)
        for pattern in ("frame-*.color.png", "frame-*.depth.png", "frame-*.pose.txt"):
            for old in seq_dir.glob(pattern):
                old.unlink()

    @staticmethod
    def _encode(stem: str, rgb: np.ndarray, depth: np.ndarray | None, level: int) -> None:
        image_io.write_rgb(f"{stem}.color.png", rgb, level)
        if depth is not None:
            image_io.write_depth(f"{stem}.depth.png", depth, level)

    def write_splits(self, train: Iterable[int], test: Iterable[int]) -> None:
        """Write TrainSplit.txt and TestSplit.txt listing 1-based sequence numbers.

        Written once every queued image is on disk (the split files mark the scene complete).
        """
        self._wait()
        self._sync_frames()
        write_split_file(self.scene_dir / SPLIT_FILES["train"], train)
        write_split_file(self.scene_dir / SPLIT_FILES["test"], test)

    def _sync_frames(self) -> None:
        """fsync every file of the sequences written and their folders, so that the split files
        never reach the disk before a frame they count."""
        for sequence in sorted(self._sequences):
            seq_dir = self.scene_dir / self.sequence_dir_name(sequence)
            for entry in os.scandir(seq_dir):
                if entry.is_file(follow_symlinks=False):
                    fd = os.open(entry.path, os.O_RDONLY)
                    try:
                        os.fsync(fd)
                    finally:
                        os.close(fd)
            fsync_dir(seq_dir)
        fsync_dir(self.scene_dir)

    def close(self) -> None:
        """Wait for all queued images; re-raises the first write error."""
        try:
            self._wait()
        finally:
            self._pool.shutdown(wait=True)
            self._pending = []

    def _wait(self) -> None:
        """Block until every queued image is written; re-raises the first write error."""
        for f in self._pending:
            f.result()
        self._pending = []

    def __enter__(self) -> SevenScenesWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
