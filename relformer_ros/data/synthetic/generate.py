"""Render whole synthetic scenes to disk: scene + trajectories + renderer + 7-Scenes writer."""

from __future__ import annotations

import dataclasses
import logging
import math
import pathlib
from collections.abc import Callable
from typing import Literal

import numpy as np
import yaml

from relformer_ros.atomic import atomic_write_text
from relformer_ros.config import ConfigError, to_dict
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import Scene, SceneConfig, generate_scene
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig, generate_trajectory
from relformer_ros.data.synthetic.writer import SCENE_INFO_FILE, SevenScenesWriter

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """What ``render_scene`` writes; defaults give a 7-Scenes-like camera at 320x240.

    The camera is ``Intrinsics.seven_scenes(width, height)`` (585 px at 640 px across, square
    pixels, centred) unless ``focal`` (both focal lengths) or ``fx``/``fy``/``cx``/``cy`` (each
    one, taking precedence over ``focal``) are given, all in pixels.
    """

    width: int = 320
    height: int = 240
    focal: float | None = None  # None: 7-Scenes' 585 at 640 px, both scaled by width / 640
    fx: float | None = None  # None: ``focal`` or the default
    fy: float | None = None
    cx: float | None = None  # None: the image centre
    cy: float | None = None
    num_sequences: int = 4
    frames_per_sequence: int = 500
    test_sequences: int = 1  # the last this-many sequences are listed in TestSplit.txt
    # Which sequences walk again the path of an earlier one (a query pass over a mapped area,
    # as in 7-Scenes): ``none`` (each explores on its own), ``test`` (each test sequence
    # revisits one of the training sequences), ``all`` (every sequence after the first revisits
    # an earlier one).
    revisit: Literal["none", "test", "all"] = "none"
    noise_std: float = 2.0  # sensor noise, 8-bit levels
    write_depth: bool = True
    png_compression: int = 1
    scene: SceneConfig = dataclasses.field(default_factory=SceneConfig)
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"width and height must be positive, got {self.width}x{self.height}")
        if self.num_sequences < 1 or self.frames_per_sequence < 1:
            raise ConfigError(
                f"num_sequences and frames_per_sequence must be at least 1, got "
                f"{self.num_sequences} and {self.frames_per_sequence}"
            )
        if not 0 <= self.test_sequences < self.num_sequences:
            raise ConfigError(
                f"test_sequences is {self.test_sequences}, but of {self.num_sequences} "
                f"sequence(s) at least one must stay for training: 0 to "
                f"{self.num_sequences - 1}"
            )
        for name in ("focal", "fx", "fy"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number of pixels, got {v}")
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ConfigError(f"{name} must be a finite number of pixels, got {v}")

    def intrinsics(self) -> Intrinsics:
        """The render camera."""
        K = Intrinsics.seven_scenes(self.width, self.height)
        if self.focal is not None:
            K = dataclasses.replace(K, fx=float(self.focal), fy=float(self.focal))
        given = {
            k: float(v) for k in ("fx", "fy", "cx", "cy") if (v := getattr(self, k)) is not None
        }
        return dataclasses.replace(K, **given)


def sequence_poses(scene: Scene, cfg: RenderConfig, seed: int) -> list[np.ndarray]:
    """The (F, 4, 4) world_from_cam trajectories of every sequence of a scene."""
    n_train = cfg.num_sequences - cfg.test_sequences
    out: list[np.ndarray] = []
    for s in range(cfg.num_sequences):
        revisit = None
        earlier = n_train if cfg.revisit == "test" else s
        if s > 0 and (cfg.revisit == "all" or (cfg.revisit == "test" and s >= n_train > 0)):
            pick = np.random.default_rng([seed, s, 0x5EE]).integers(earlier)
            revisit = out[pick]
        out.append(
            generate_trajectory(
                scene, cfg.frames_per_sequence, seed * 1000 + s, cfg.trajectory, revisit
            )
        )
    return out


def render_scene(
    cfg: RenderConfig,
    out_dir: str | pathlib.Path,
    seed: int,
    on_frame: Callable[[], None] | None = None,
) -> pathlib.Path:
    """Render one scene (``cfg.num_sequences`` sequences) into ``out_dir`` in 7-Scenes format.

    Deterministic for ``(cfg, seed)``. Sequences are numbered from 1 (``seq-01``); the last
    ``cfg.test_sequences`` form the test split. ``on_frame`` is called after every frame.
    Returns the scene folder.
    """
    if not 0 <= cfg.test_sequences <= cfg.num_sequences:
        raise ValueError("test_sequences must be between 0 and num_sequences")
    out_dir = pathlib.Path(out_dir)
    scene = generate_scene(seed, cfg.scene)
    K = cfg.intrinsics()
    renderer = Renderer(scene, K, noise_std=cfg.noise_std)
    trajectories = sequence_poses(scene, cfg, seed)
    logger.info("rendering %s: %d x %d frames", out_dir, cfg.num_sequences, cfg.frames_per_sequence)
    with SevenScenesWriter(out_dir, K, cfg.png_compression) as writer:
        for s, poses in enumerate(trajectories, 1):
            for i, pose in enumerate(poses):
                rgb, depth = renderer.render(pose, np.random.default_rng([seed, s, i]))
                writer.write_frame(s, i, rgb, depth if cfg.write_depth else None, pose)
                if on_frame is not None:
                    on_frame()
        n_train = cfg.num_sequences - cfg.test_sequences
        writer.write_splits(range(1, n_train + 1), range(n_train + 1, cfg.num_sequences + 1))
    info = {"seed": seed, "config": to_dict(cfg)}
    atomic_write_text(out_dir / SCENE_INFO_FILE, yaml.safe_dump(info, sort_keys=False))
    return out_dir


def check_counts(root: str | pathlib.Path, num_scenes: int, seed: int) -> None:
    """ConfigError unless ``num_scenes`` >= 1, ``seed`` >= 0 and ``root`` is (or can be) a
    folder."""
    if num_scenes < 1 or seed < 0:
        raise ConfigError(f"num_scenes must be >= 1 and seed >= 0, got {num_scenes} and {seed}")
    root = pathlib.Path(root)
    if root.exists() and not root.is_dir():
        raise ConfigError(f"{root} exists and is not a folder")


def render_dataset(
    cfg: RenderConfig,
    root: str | pathlib.Path,
    num_scenes: int,
    seed: int = 0,
    on_frame: Callable[[], None] | None = None,
) -> list[pathlib.Path]:
    """Render ``num_scenes`` scenes ``root/synth-XXX`` with seeds ``seed``, ``seed + 1``, ..."""
    root = pathlib.Path(root)
    check_counts(root, num_scenes, seed)
    return [
        render_scene(cfg, root / f"synth-{seed + k:03d}", seed + k, on_frame)
        for k in range(num_scenes)
    ]
