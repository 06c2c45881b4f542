"""Shared by the hybrid localizer tests: one rendered room, the shipped model, a time limit.

The room (seed ``SEED``, never used in training, validation or selection) is seen by the
benchmark camera (320×240, 10 Hz) along two sequences; the second walks again the path of the
first (``revisit: test``, a query pass over a mapped area). Frames are rendered on demand
(~40 ms each) and cached, so a test pays only for the frames it uses.
"""

from __future__ import annotations

import contextlib
import dataclasses
import faulthandler
import pathlib
import signal
from collections.abc import Iterator

import numpy as np

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.generate import RenderConfig, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import Scene, generate_scene
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.geometry.rotations import matrix_to_axis_angle
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.weights import default_model_path

ROOT = pathlib.Path(__file__).resolve().parents[2]

SEED = 8101
OTHER_SEED = 8102  # another room: its images share nothing with ``SEED``'s
FRAMES = 100  # per sequence, 10 s at 10 Hz

# Generous bounds (a loaded 2-core CI machine runs the backbone 5x slower than an idle one):
# they catch a hang, not a slow frame.
ADD_S = 30.0
LOCALIZE_S = 30.0
LOAD_S = 60.0

# A verified geometric pose further off than this (either) is wrong (benchmarks/bench_hybrid.py).
WRONG_M, WRONG_DEG = 0.5, 5.0
CHI2_6DOF_999 = 22.458  # 99.9 % of a 6-D Gaussian lies within this squared Mahalanobis distance


class TimeLimitError(AssertionError):
    """The call under ``time_limit`` ran past its bound."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise TimeLimitError in the block after ``seconds`` (SIGALRM, main thread only).

    A Python signal handler runs only between bytecodes, so a native loop that never returns
    (a solver that does not end) would outlive it: past twice the bound plus a minute the
    process dumps every thread's traceback and exits instead of hanging the run.
    """

    def expired(signum, frame):
        raise TimeLimitError(f"took longer than {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(2 * seconds + 60, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        faulthandler.cancel_dump_traceback_later()


@dataclasses.dataclass
class Room:
    """A rendered room: its scene, renderer and the two sequences' poses."""

    seed: int
    cfg: RenderConfig
    renderer: Renderer
    scene: Scene
    sequences: list[np.ndarray]  # per sequence (F, 4, 4) world_from_cam
    _cache: dict = dataclasses.field(default_factory=dict)

    @property
    def camera(self) -> Intrinsics:
        return self.cfg.intrinsics()

    def frame(self, s: int, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) of frame ``i`` of sequence ``s`` (0-based), as ``render_scene`` draws
        it."""
        if (s, i) not in self._cache:
            rng = np.random.default_rng([self.seed, s + 1, i])
            self._cache[s, i] = self.renderer.render(self.sequences[s][i], rng)
        return self._cache[s, i]

    def view(self, world_from_cam: np.ndarray, key: int) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) seen from any pose in the room (noise seeded by ``key``)."""
        return self.renderer.render(world_from_cam, np.random.default_rng([self.seed, 99, key]))


def render_room(seed: int = SEED) -> Room:
    data = load_yaml(ROOT / "config" / "render" / "benchmark.yaml")
    data.update(num_sequences=2, frames_per_sequence=FRAMES, test_sequences=1, revisit="test")
    cfg = from_dict(RenderConfig, data)
    scene = generate_scene(seed, cfg.scene)
    renderer = Renderer(scene, cfg.intrinsics(), noise_std=cfg.noise_std)
    return Room(seed, cfg, renderer, scene, sequence_poses(scene, cfg, seed))


def shipped(cfg: LocalizerConfig | None = None) -> Localizer:
    """A fresh localizer of the shipped default model (2 threads unless ``cfg`` says)."""
    return Localizer.from_checkpoint(default_model_path(), cfg or LocalizerConfig(threads=2))


def pose_errors(pose: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(position m, rotation deg) of ``pose`` against the truth ``gt``, both (4, 4)."""
    return (
        float(position_error(pose[:3, 3], gt[:3, 3])),
        float(rotation_error_deg(pose[:3, :3], gt[:3, :3])),
    )


def mahalanobis(pose: np.ndarray, covariance: np.ndarray, gt: np.ndarray) -> float:
    """Squared Mahalanobis distance (6 dof) of the truth from a reported pose: δp = c_true −
    c_est in the map, δr = log(R_true R_estᵀ) about the map axes (ROS order)."""
    dp = gt[:3, 3] - pose[:3, 3]
    dr = np.asarray(matrix_to_axis_angle(gt[:3, :3] @ pose[:3, :3].T), dtype=np.float64)
    d = np.concatenate([dp, dr])
    return float(d @ np.linalg.solve(covariance, d))


def assert_spd(covariance: np.ndarray) -> None:
    """A (6, 6) finite, symmetric, positive definite covariance."""
    assert covariance.shape == (6, 6) and np.all(np.isfinite(covariance))
    np.testing.assert_allclose(covariance, covariance.T, rtol=1e-9, atol=0)
    assert np.linalg.eigvalsh(covariance).min() > 0.0


def assert_answer(result, gt: np.ndarray) -> None:
    """What the hybrid may answer for a hard frame: NotLocalized with a reason, Relformer's
    fused pose with why the geometry did not verify, or a geometric pose that is right (within
    the wrong-pose bounds, and the truth inside its 99.9 % ellipsoid)."""
    if not result.localized:
        assert isinstance(result.reason, str) and result.reason.strip()
        return
    assert_spd(result.covariance)
    if result.method == "relformer":
        assert result.geometric_reason.strip(), "a fallback says why the geometry did not verify"
        return
    assert result.method in ("absolute", "relative") and not result.geometric_reason
    dist, angle = pose_errors(result.world_from_cam, gt)
    d2 = mahalanobis(result.world_from_cam, result.covariance, gt)
    assert dist < WRONG_M and angle < WRONG_DEG, (result.method, dist, angle)
    assert d2 < CHI2_6DOF_999, (result.method, dist, angle, d2)
