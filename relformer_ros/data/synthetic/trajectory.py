"""Hand-held-like camera trajectories through a synthetic scene.

Smooth paths in free space, gaze that moves between content (posters, furniture) with
occasional fast turns, and hand shake.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from relformer_ros.data.synthetic.scene import Scene


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Motion model of the virtual hand-held camera (times in seconds at ``fps``)."""

    fps: float = 30.0
    speed: tuple[float, float] = (0.15, 0.5)  # walking speed range, m/s
    height: tuple[float, float] = (1.0, 1.8)  # camera height above the floor, m
    clearance: float = 0.45  # minimum distance from any surface, m (checked at path samples)
    waypoint_step: tuple[float, float] = (0.8, 2.5)  # distance between path waypoints, m
    gaze_hold: tuple[float, float] = (1.5, 5.0)  # time spent looking at one target
    gaze_turn: tuple[float, float] = (0.6, 1.6)  # duration of a normal gaze change
    fast_turn_probability: float = 0.15  # chance a gaze change is a fast turn
    fast_turn: tuple[float, float] = (0.15, 0.35)  # duration of a fast turn
    target_distance: tuple[float, float] = (0.8, 6.0)  # accepted camera-target distance, m
    shake_deg: float = 1.5  # amplitude of hand shake (pitch/yaw/roll), degrees
    max_pitch_deg: float = 50.0  # gaze never tilts further up or down
    revisit_offset: float = 0.6  # sideways wander of a revisiting pass from the earlier path, m
    revisit_gaze_deg: float = 25.0  # yaw wander of its gaze from the earlier pass's (pitch half)


def _smooth_noise(rng: np.random.Generator, n: int, fps: float, freqs=(0.3, 0.7, 1.5, 3.0)):
    """(n,) zero-mean smooth noise of unit-ish amplitude: a few random-phase sinusoids."""
    t = np.arange(n) / fps
    out = np.zeros(n)
    for k, f in enumerate(freqs):
        out += np.sin(2 * np.pi * f * rng.uniform(0.7, 1.3) * t + rng.uniform(0, 2 * np.pi)) / (
            k + 1
        )
    return out / sum(1 / (k + 1) for k in range(len(freqs)))


def _catmull_rom(points: np.ndarray, samples_per_segment: int) -> np.ndarray:
    """Dense (M, 3) Catmull-Rom spline through (K, 3) points (ends duplicated)."""
    p = np.concatenate([points[:1], points, points[-1:]])
    s = np.linspace(0, 1, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(
            0.5
            * (
                (2 * p1)
                + (-p0 + p2) * s
                + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
                + (-p0 + 3 * p1 - 3 * p2 + p3) * s**3
            )
        )
    out.append(points[-1:])
    return np.concatenate(out)


def _path(scene: Scene, rng: np.random.Generator, cfg: TrajectoryConfig, length: float):
    """A dense collision-free polyline of at least ``length`` metres (random walk + spline)."""
    lo = scene.room_lo + cfg.clearance
    hi = scene.room_hi - cfg.clearance
    z_lo, z_hi = max(cfg.height[0], lo[2]), min(cfg.height[1], hi[2])

    def free(p: np.ndarray) -> np.ndarray:
        return scene.clearance(p) >= cfg.clearance

    for _ in range(200):
        start = np.array([*rng.uniform(lo[:2], hi[:2]), rng.uniform(z_lo, z_hi)])
        if free(start)[0]:
            break
    else:
        raise RuntimeError("no free space for the camera in this scene")
    points, total, heading = [start], 0.0, rng.uniform(0, 2 * np.pi)
    failures = 0
    while total < length + 1.0 and failures < 500:
        heading += rng.normal(0, 0.9)
        step = rng.uniform(*cfg.waypoint_step)
        nxt = points[-1] + [step * np.cos(heading), step * np.sin(heading), 0.0]
        nxt[2] = np.clip(points[-1][2] + rng.normal(0, 0.15), z_lo, z_hi)
        seg = points[-1] + np.linspace(0, 1, 12)[:, None] * (nxt - points[-1])
        if np.all(free(seg)):
            points.append(nxt)
            total += step
            failures = 0
        else:
            heading += np.pi * rng.uniform(0.5, 1.5)
            failures += 1
    if len(points) < 2:
        raise RuntimeError("the camera cannot move in this scene")
    dense = _catmull_rom(np.array(points), 40)
    ok = free(dense)
    if not np.all(ok):  # the spline may bulge into a solid: use the checked polyline instead
        s = np.linspace(0, 1, 40, endpoint=False)[:, None]
        segments = [p0 + s * (p1 - p0) for p0, p1 in itertools.pairwise(points)]
        dense = np.concatenate([*segments, points[-1][None]])
    return dense


def _resample(path: np.ndarray, speeds: np.ndarray, fps: float) -> np.ndarray:
    """Positions along ``path`` at ``fps`` with per-frame speed ``speeds`` (m/s)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arclen = np.concatenate([[0], np.cumsum(seg)])
    s = np.concatenate([[0], np.cumsum(speeds[:-1] / fps)])
    s = np.minimum(s, arclen[-1])
    return np.stack([np.interp(s, arclen, path[:, i]) for i in range(3)], axis=1)


def look_at(position: np.ndarray, forward: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(4, 4) world_from_cam looking along ``forward`` with world z up (optical camera frame)."""
    f = forward / np.linalg.norm(forward)
    x = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, f], axis=1)
    T[:3, 3] = position
    return T


def _limit_pitch(v: np.ndarray, max_pitch: float) -> np.ndarray:
    horiz = np.linalg.norm(v[:2])
    pitch = np.clip(np.arctan2(v[2], horiz), -max_pitch, max_pitch)
    yaw = np.arctan2(v[1], v[0])
    return np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])


def _slerp_dir(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    dot = float(np.clip(a @ b, -1.0, 1.0))
    ang = np.arccos(dot)
    if ang < 1e-6:
        return b
    if np.pi - ang < 1e-3:  # opposite: turn about z
        perp = np.array([-a[1], a[0], 0.0])
        perp /= max(np.linalg.norm(perp), 1e-9)
        return np.cos(np.pi * s) * a + np.sin(np.pi * s) * perp
    return (np.sin((1 - s) * ang) * a + np.sin(s * ang) * b) / np.sin(ang)


def _revisit_path(
    scene: Scene, rng: np.random.Generator, cfg: TrajectoryConfig, guide: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A second pass over the area of an earlier sequence with (N, 4, 4) poses ``guide``.

    The dense path walks the guide's positions again (forwards or backwards, then back and
    forth), sideways by up to ``cfg.revisit_offset`` metres; where that point is not free it
    falls back to the guide. Returns the path and, per path point, the guide's viewing
    direction there.
    """
    positions, forwards = guide[:, :3, 3], guide[:, :3, 2]
    if rng.random() < 0.5:
        positions, forwards = positions[::-1], forwards[::-1]
    positions = np.concatenate([positions, positions[::-1][1:]] * 4)  # long enough for any speed
    forwards = np.concatenate([forwards, forwards[::-1][1:]] * 4)
    n = len(positions)
    offset = cfg.revisit_offset * np.stack(
        [_smooth_noise(rng, n, 10.0, (0.05, 0.12, 0.3)) for _ in range(3)], axis=1
    )
    offset[:, 2] *= 0.5
    path = positions + offset
    ok = scene.clearance(path) >= cfg.clearance
    path[~ok] = positions[~ok]
    return path, forwards


def _along(path: np.ndarray, values: np.ndarray, speeds: np.ndarray, fps: float) -> np.ndarray:
    """``values`` (one row per path point) at the frames of ``_resample(path, speeds, fps)``."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arclen = np.concatenate([[0], np.cumsum(seg)])
    s = np.minimum(np.concatenate([[0], np.cumsum(speeds[:-1] / fps)]), arclen[-1])
    return np.stack([np.interp(s, arclen, values[:, i]) for i in range(values.shape[1])], axis=1)


def generate_trajectory(
    scene: Scene,
    num_frames: int,
    seed: int,
    cfg: TrajectoryConfig | None = None,
    revisit: np.ndarray | None = None,
) -> np.ndarray:
    """(num_frames, 4, 4) world_from_cam poses of one hand-held-like sequence; deterministic.

    ``revisit``: (N, 4, 4) poses of an earlier sequence whose path this one walks again (a
    query pass over a mapped area, as in 7-Scenes); its gaze is chosen afresh.
    """
    cfg = cfg or TrajectoryConfig()
    rng = np.random.default_rng([seed, 0x7AC])
    fps = cfg.fps
    # Speed varies smoothly; some moments the operator nearly stops.
    base = rng.uniform(*cfg.speed)
    speeds = np.clip(
        base * (1 + 0.6 * _smooth_noise(rng, num_frames, fps, (0.1, 0.25))),
        0.02,
        cfg.speed[1] * 1.3,
    )
    if revisit is not None:
        return _revisit(scene, rng, cfg, np.asarray(revisit, dtype=float), speeds)
    path = _path(scene, rng, cfg, float(speeds.sum() / fps))
    positions = _resample(path, speeds, fps)

    targets = scene.landmarks if len(scene.landmarks) else (scene.room_lo + scene.room_hi)[None] / 2
    max_pitch = np.deg2rad(cfg.max_pitch_deg)

    def pick_target(p: np.ndarray, current: int | None) -> int:
        dist = np.linalg.norm(targets - p, axis=1)
        ok = (dist >= cfg.target_distance[0]) & (dist <= cfg.target_distance[1])
        if current is not None:
            ok[current] = False
        choices = np.nonzero(ok)[0]
        if len(choices) == 0:
            choices = np.array([int(np.argmax(dist))])
        return int(rng.choice(choices))

    # Gaze: hold on a target, then turn (slerp with smoothstep) to the next one.
    forwards = np.empty((num_frames, 3))
    target = pick_target(positions[0], None)
    prev_dir = _limit_pitch(targets[target] - positions[0], max_pitch)
    i = 0
    while i < num_frames:
        hold = int(rng.uniform(*cfg.gaze_hold) * fps)
        for j in range(i, min(i + hold, num_frames)):
            forwards[j] = _limit_pitch(targets[target] - positions[j], max_pitch)
        i += hold
        if i >= num_frames:
            break
        prev_dir = forwards[i - 1]
        target = pick_target(positions[i], target)
        fast = rng.random() < cfg.fast_turn_probability
        turn = int(max(2, rng.uniform(*(cfg.fast_turn if fast else cfg.gaze_turn)) * fps))
        for j in range(i, min(i + turn, num_frames)):
            s = (j - i + 1) / turn
            s = s * s * (3 - 2 * s)
            new_dir = _limit_pitch(targets[target] - positions[j], max_pitch)
            forwards[j] = _slerp_dir(prev_dir, new_dir, s)
        i += turn

    return _shaken_poses(rng, cfg, positions, forwards, 0.0)


def _revisit(
    scene: Scene,
    rng: np.random.Generator,
    cfg: TrajectoryConfig,
    guide: np.ndarray,
    speeds: np.ndarray,
) -> np.ndarray:
    """Poses of a pass over ``guide``'s area, its path offset sideways and its gaze turned.

    The gaze turns away from the guide's by a slowly varying yaw/pitch of up to
    ``cfg.revisit_gaze_deg``.
    """
    path, guide_forwards = _revisit_path(scene, rng, cfg, guide)
    positions = _resample(path, speeds, cfg.fps)
    forwards = _along(path, guide_forwards, speeds, cfg.fps)
    forwards /= np.linalg.norm(forwards, axis=1, keepdims=True)
    return _shaken_poses(rng, cfg, positions, forwards, np.deg2rad(cfg.revisit_gaze_deg))


def _shaken_poses(
    rng: np.random.Generator,
    cfg: TrajectoryConfig,
    positions: np.ndarray,
    forwards: np.ndarray,
    wander: float,
) -> np.ndarray:
    """(F, 4, 4) poses at ``positions`` looking along ``forwards``, shaken and wandering.

    Hand shake plus a slow yaw/pitch wander of amplitude ``wander`` (radians).
    """
    num_frames, fps = len(positions), cfg.fps
    max_pitch = np.deg2rad(cfg.max_pitch_deg)
    shake = np.deg2rad(cfg.shake_deg)
    yaw_n, pitch_n, roll_n = (shake * _smooth_noise(rng, num_frames, fps) for _ in range(3))
    if wander > 0:
        yaw_n = yaw_n + wander * _smooth_noise(rng, num_frames, fps, (0.05, 0.15, 0.4))
        pitch_n = pitch_n + 0.5 * wander * _smooth_noise(rng, num_frames, fps, (0.05, 0.15, 0.4))
    poses = np.empty((num_frames, 4, 4))
    for j in range(num_frames):
        f = forwards[j]
        yaw = np.arctan2(f[1], f[0]) + yaw_n[j]
        pitch = np.clip(np.arcsin(np.clip(f[2], -1, 1)) + pitch_n[j], -max_pitch, max_pitch)
        fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
        poses[j] = look_at(positions[j], fwd, roll_n[j])
    return poses
