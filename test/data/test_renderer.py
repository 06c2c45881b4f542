"""Synthetic renderer: determinism, known geometry, depth reprojection through the poses, and
the 7-Scenes-format output read back by the reader."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from scene_overlap import depth_overlap, reproject_depth

from relformer_ros.data import image_io
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene, sequence_poses
from relformer_ros.data.synthetic.raycast import Renderer
from relformer_ros.data.synthetic.scene import SceneConfig, generate_scene
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig, generate_trajectory, look_at
from relformer_ros.data.synthetic.writer import SCENE_INFO_FILE
from relformer_ros.tools.render import main as render_main

K_SMALL = Intrinsics.seven_scenes(96, 72)
EMPTY = SceneConfig(
    room_size_min=(4.0, 5.0, 3.0),
    room_size_max=(4.0, 5.0, 3.0),
    l_shape_probability=0.0,
    furniture=(0, 0),
    columns=(0, 0),
    spheres=(0, 0),
    posters=(0, 0),
    rugs=(0, 0),
    texture_size=64,
)


SMALL_SCENE = SceneConfig(texture_size=64)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(11, SMALL_SCENE)


@pytest.fixture(scope="module")
def trajectory(scene):
    return generate_trajectory(scene, 90, seed=3)


def test_scene_is_deterministic_and_varies_with_seed(scene):
    again = generate_scene(11, SMALL_SCENE)
    np.testing.assert_array_equal(scene.box_center, again.box_center)
    np.testing.assert_array_equal(scene.atlas.levels[0], again.atlas.levels[0])
    other = generate_scene(12, SMALL_SCENE)
    assert not np.array_equal(scene.room_hi, other.room_hi)
    assert 3.0 <= scene.room_hi[0] <= 10.0 and len(scene.decal_face) > 0


def test_render_outputs_and_determinism(scene, trajectory):
    r = Renderer(scene, K_SMALL)
    rgb, depth = r.render(trajectory[0], np.random.default_rng(0))
    assert rgb.shape == (72, 96, 3) and rgb.dtype == np.uint8
    assert depth.shape == (72, 96) and depth.dtype == np.float32
    assert np.all(depth > 0) and depth.max() < np.linalg.norm(scene.room_hi)  # closed room
    rgb2, depth2 = r.render(trajectory[0], np.random.default_rng(0))
    np.testing.assert_array_equal(rgb, rgb2)
    np.testing.assert_array_equal(depth, depth2)
    assert rgb.std() > 10  # textured, not a flat colour
    with pytest.raises(ValueError, match="4, 4"):
        r.render(np.eye(3))


def test_depth_of_a_wall_is_known():
    """In an empty 4 x 5 x 3 m room, a camera at x = 3.5 looking along -x sees the wall x = 0
    at z-depth 3.5 in the image centre and the floor below."""
    room = generate_scene(0, EMPTY)
    T = look_at(np.array([3.5, 2.5, 1.5]), np.array([-1.0, 0.0, 0.0]))
    K = Intrinsics(41, 31, 20.0, 20.0, 20.5, 15.5)  # +-45 degrees horizontally
    _, depth = Renderer(room, K, noise_std=0).render(T)
    np.testing.assert_allclose(depth[10:21, 8:33], 3.5, rtol=1e-5)
    # The floor (z = 0, 1.5 m below) at image row v: z-depth = 1.5 * fy / (v + 0.5 - cy).
    v = 30
    assert depth[v, 20] == pytest.approx(1.5 * 20.0 / (v + 0.5 - 15.5), rel=1e-4)


def test_depth_reprojects_consistently_between_views(scene, trajectory):
    """Back-project view a's depth, move it through the ground-truth poses into view b and
    compare with b's rendered depth: visible points agree to depth quantisation."""
    K = K_SMALL
    r = Renderer(scene, K, noise_std=0)
    for i, j in ((0, 10), (40, 55), (60, 85)):
        Ta, Tb = trajectory[i], trajectory[j]
        _, da = r.render(Ta)
        _, db = r.render(Tb)
        _, uv, z = reproject_depth(da, K, Ta, K, Tb)
        inside = (z > 0) & (uv[:, 0] >= 0.5) & (uv[:, 0] < K.width - 0.5)
        inside &= (uv[:, 1] >= 0.5) & (uv[:, 1] < K.height - 0.5)
        assert inside.mean() > 0.3, "test views should overlap"
        ui, vi = uv[inside, 0].astype(int), uv[inside, 1].astype(int)
        err = np.abs(db[vi, ui] - z[inside]) / z[inside]
        # Most points land on the same surface (the rest: occlusion and depth edges).
        assert np.median(err) < 0.01
        assert np.mean(err < 0.03) > 0.85
        assert depth_overlap(da, K, Ta, db, K, Tb, stride=1) > 0.3


def test_reprojection_catches_a_wrong_pose(scene, trajectory):
    K = K_SMALL
    r = Renderer(scene, K, noise_std=0)
    Ta, Tb = trajectory[0], trajectory[10]
    _, da = r.render(Ta)
    _, db = r.render(Tb)
    wrong = Tb.copy()
    wrong[:3, 3] += 0.3 * Tb[:3, 2]  # 0.3 m along the optical axis: ~10% depth error
    good = depth_overlap(da, K, Ta, db, K, Tb, stride=1)
    assert depth_overlap(da, K, Ta, db, K, wrong, stride=1) < 0.7 * good


def test_colour_is_consistent_between_views(scene, trajectory):
    """Lambert shading is view-independent: corresponding pixels have similar colour."""
    K = K_SMALL
    r = Renderer(scene, K, noise_std=0)
    Ta, Tb = trajectory[20], trajectory[26]
    ca, da = r.render(Ta)
    cb, db = r.render(Tb)
    pix, uv, z = reproject_depth(da, K, Ta, K, Tb)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < K.width) & (uv[:, 1] >= 0) & (uv[:, 1] < K.height)
    ui, vi = uv[ok, 0].astype(int), uv[ok, 1].astype(int)
    same = np.abs(db[vi, ui] - z[ok]) < 0.01 * z[ok]
    a = ca[pix[ok, 1].astype(int), pix[ok, 0].astype(int)][same].astype(float)
    b = cb[vi, ui][same].astype(float)
    assert np.median(np.abs(a - b)) < 25  # nearest-pixel lookup on textures, not exact


def test_trajectory_is_smooth_free_and_looks_at_content(scene, trajectory):
    cfg = TrajectoryConfig()
    p = trajectory[:, :3, 3]
    assert scene.clearance(p).min() >= cfg.clearance - 0.05  # checked at path samples
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert step.max() < cfg.speed[1] * 1.3 / cfg.fps + 1e-6
    R = trajectory[:, :3, :3]
    np.testing.assert_allclose(
        R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    assert np.allclose(np.linalg.det(R), 1.0)
    # The optical y axis points roughly down (no upside-down hand-held frames).
    assert np.all(R[:, 2, 1] < -0.5)
    np.testing.assert_array_equal(trajectory, generate_trajectory(scene, 90, seed=3))
    assert not np.array_equal(trajectory, generate_trajectory(scene, 90, seed=4))
    # Gaze on content: the optical axis points at a landmark (poster centre, furniture top,
    # solid) within 5 degrees most of the time (holds; turns and hand shake are the rest).
    # A random direction does so about 4 % of the time in this scene.
    assert _on_landmark_share(trajectory, scene.landmarks) > 0.7
    # Occasional fast turns: 20 s sequences of the scene, each compared with the same sequence
    # with fast turns switched off (same path, same turn draws, only the durations differ).
    cfg = RenderConfig(frames_per_sequence=600, scene=SMALL_SCENE)
    slow_cfg = dataclasses.replace(
        cfg, trajectory=dataclasses.replace(cfg.trajectory, fast_turn_probability=0.0)
    )
    sequences = sequence_poses(scene, cfg, 11)
    peaks = np.array([_angular_speed_deg(T, cfg.trajectory.fps).max() for T in sequences])
    slow = np.array(
        [
            _angular_speed_deg(T, cfg.trajectory.fps).max()
            for T in sequence_poses(scene, slow_cfg, 11)
        ]
    )
    assert peaks.max() > 360.0  # e.g. 90 degrees in a 0.25 s turn
    assert np.any(peaks > 2 * slow)
    for T in sequences:
        assert _on_landmark_share(T, scene.landmarks) > 0.7


def _angular_speed_deg(poses: np.ndarray, fps: float) -> np.ndarray:
    """(F - 1,) rotation speed in degrees per second between consecutive (F, 4, 4) poses."""
    R = poses[:, :3, :3]
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return np.degrees(np.arccos(cos)) * fps


def _on_landmark_share(poses: np.ndarray, landmarks: np.ndarray, tol_deg: float = 5.0) -> float:
    """Share of (F, 4, 4) poses whose optical axis passes within ``tol_deg`` of a landmark."""
    to_landmark = landmarks[None] - poses[:, None, :3, 3]
    to_landmark /= np.linalg.norm(to_landmark, axis=2, keepdims=True)
    cos = np.einsum("fk,fmk->fm", poses[:, :3, 2], to_landmark).max(axis=1)
    return float((cos > np.cos(np.radians(tol_deg))).mean())


def _overlapping_share(queries: np.ndarray, mapping: np.ndarray) -> float:
    """Share of query poses with a mapping pose within 1 m and 30 degrees (the eval bounds)."""
    d = np.linalg.norm(queries[:, None, :3, 3] - mapping[None, :, :3, 3], axis=2)
    rel = np.einsum("qji,mjk->qmik", queries[:, :3, :3], mapping[:, :3, :3])
    cos = (np.trace(rel, axis1=2, axis2=3) - 1) / 2
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return float(((d <= 1.0) & (angle <= 30.0)).any(axis=1).mean())


@pytest.mark.parametrize("seed", [2001, 2002])
def test_a_revisiting_test_sequence_passes_over_the_mapped_area(seed):
    # Seeds whose independent test sequences hardly overlap the mapping ones (measured: 7 and
    # 1 of 100 frames within 1 m / 30 degrees); with ``revisit: test`` every query has a
    # mapping frame within the bounds, while the mapping sequences stay exactly as they were.
    cfg = RenderConfig(frames_per_sequence=100, trajectory=TrajectoryConfig(fps=10.0))
    scene = generate_scene(seed, cfg.scene)
    independent = sequence_poses(scene, cfg, seed)
    revisiting = sequence_poses(scene, dataclasses.replace(cfg, revisit="test"), seed)
    for before, after in zip(independent[:3], revisiting[:3], strict=True):
        np.testing.assert_array_equal(before, after)
    mapping = np.concatenate(revisiting[:3])
    assert _overlapping_share(independent[3], mapping) < 0.2
    assert _overlapping_share(revisiting[3], mapping) > 0.9
    query = revisiting[3]
    assert not np.array_equal(query, independent[3])
    # Still a hand-held camera: free space, walking speed, upright, deterministic.
    t = TrajectoryConfig()
    assert scene.clearance(query[:, :3, 3]).min() >= t.clearance - 0.05
    step = np.linalg.norm(np.diff(query[:, :3, 3], axis=0), axis=1)
    assert step.max() < t.speed[1] * 1.3 / 10.0 + 1e-6
    assert np.all(query[:, 2, 1] < -0.5)
    np.testing.assert_array_equal(
        query, sequence_poses(scene, dataclasses.replace(cfg, revisit="test"), seed)[3]
    )


def test_revisit_all_makes_every_later_sequence_revisit():
    cfg = RenderConfig(frames_per_sequence=60, revisit="all", trajectory=TrajectoryConfig(fps=10.0))
    scene = generate_scene(2002, cfg.scene)
    poses = sequence_poses(scene, cfg, 2002)
    for s in range(1, 4):
        assert _overlapping_share(poses[s], np.concatenate(poses[:s])) > 0.9


def test_render_scene_writes_what_the_reader_loads(rendered_scene, small_render_config):
    cfg = small_render_config
    train = read_seven_scenes(rendered_scene, "train")
    test = read_seven_scenes(rendered_scene, "test")
    assert len(train) == cfg.frames_per_sequence and len(test) == cfg.frames_per_sequence
    assert {f.sequence for f in train} == {"seq-01"} and {f.sequence for f in test} == {"seq-02"}
    f = test[5]
    assert f.scene == "synth-007"
    assert f.intrinsics == cfg.intrinsics() == Intrinsics.seven_scenes(64, 48)
    assert f.intrinsics.fx == pytest.approx(585.0 * 64 / 640)
    rgb = image_io.read_rgb(f.image_path)
    assert rgb.shape == (48, 64, 3)
    # The written pose and depth are what the renderer produces for that frame.
    scene = generate_scene(7, cfg.scene)
    ref_rgb, ref_depth = Renderer(scene, cfg.intrinsics(), cfg.noise_std).render(
        f.world_from_cam, np.random.default_rng([7, 2, 5])
    )
    np.testing.assert_array_equal(rgb, ref_rgb)
    depth = image_io.read_depth(f.depth_path)
    np.testing.assert_allclose(depth, ref_depth, atol=0.0006)  # millimetre rounding


def test_render_scene_is_deterministic(tmp_path, rendered_scene, small_render_config):
    cfg = dataclasses.replace(
        small_render_config, num_sequences=1, frames_per_sequence=3, test_sequences=0
    )
    out = render_scene(cfg, tmp_path / "again", 7)
    assert (out / "TestSplit.txt").read_text() == ""
    for name in ("frame-000002.color.png", "frame-000002.depth.png", "frame-000002.pose.txt"):
        assert (out / "seq-01" / name).read_bytes() == (
            rendered_scene / "seq-01" / name
        ).read_bytes()


def test_an_interrupted_render_over_a_scene_never_reads_as_complete(tmp_path):
    """Rendering again into a scene's folder first removes its completion marker (the split
    files) and its old frames; a render stopped part-way leaves a folder the reader refuses."""
    cfg = RenderConfig(
        width=32, height=24, num_sequences=2, frames_per_sequence=4, test_sequences=1,
        scene=SceneConfig(texture_size=32), write_depth=False,
    )  # fmt: skip
    out = render_scene(cfg, tmp_path / "synth-003", 3)
    assert len(read_seven_scenes(out, "all")) == 8

    class StopRenderError(Exception):
        pass

    count = 0

    def stop_after_five() -> None:
        nonlocal count
        count += 1
        if count == 5:
            raise StopRenderError

    shorter = dataclasses.replace(cfg, frames_per_sequence=3)
    with pytest.raises(StopRenderError):
        render_scene(shorter, out, 4, on_frame=stop_after_five)
    assert not (out / "TrainSplit.txt").exists() and not (out / "TestSplit.txt").exists()
    for split in ("train", "test"):
        with pytest.raises(DataFormatError, match="split file not found"):
            read_seven_scenes(out, split)
    # a finished render in place holds only its own frames (none of the 4-frame render's)
    render_scene(shorter, out, 4)
    frames = read_seven_scenes(out, "all")
    assert len(frames) == 6
    assert sorted(p.name for p in (out / "seq-01").iterdir()) == [
        f"frame-{i:06d}.{kind}" for i in range(3) for kind in ("color.png", "pose.txt")
    ]


def test_a_render_never_writes_into_a_folder_of_other_files(tmp_path):
    """A user's 7-Scenes scene (``record-synthetic --keep-render`` aimed at it) is refused with
    every file as it was; it used to be overwritten frame by frame, its splits replaced. An
    empty folder, an earlier render and a render killed on the way (its mark only) are taken."""
    cfg = RenderConfig(
        width=32, height=24, num_sequences=1, frames_per_sequence=2, test_sequences=0,
        scene=SceneConfig(texture_size=32), write_depth=False,
    )  # fmt: skip
    theirs = tmp_path / "chess"
    (theirs / "seq-01").mkdir(parents=True)
    files = {
        theirs / "seq-01" / "frame-000000.color.png": b"their image",
        theirs / "seq-01" / "frame-000000.pose.txt": b"1 0 0 0\n",
        theirs / "TestSplit.txt": b"sequence3\n",
    }
    for path, data in files.items():
        path.write_bytes(data)
    with pytest.raises(FileExistsError, match="not a render of this project"):
        render_scene(cfg, theirs, 1)
    assert {p: p.read_bytes() for p in files} == files
    assert sorted(p.name for p in theirs.iterdir()) == ["TestSplit.txt", "seq-01"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert len(read_seven_scenes(render_scene(cfg, empty, 1), "all")) == 2
    assert len(read_seven_scenes(render_scene(cfg, empty, 2), "all")) == 2  # over a render
    (empty / SCENE_INFO_FILE).unlink()  # as a render killed before its end leaves it
    assert len(read_seven_scenes(render_scene(cfg, empty, 3), "all")) == 2


def test_every_frame_is_fsynced_before_the_split_files_mark_the_scene(tmp_path, monkeypatch):
    """Against a power loss: the split files (the completion marker, written atomically) come
    after an fsync of every frame file and folder; fsync is the real one, watched."""
    synced: list[str] = []
    real_fsync = os.fsync

    def watched(fd):
        real_fsync(fd)
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))

    monkeypatch.setattr(os, "fsync", watched)
    cfg = RenderConfig(
        width=32, height=24, num_sequences=2, frames_per_sequence=3, test_sequences=1,
        scene=SceneConfig(texture_size=32),
    )  # fmt: skip
    out = render_scene(cfg, tmp_path / "synth-004", 4).resolve()
    marker = min(i for i, p in enumerate(synced) if "Split.txt" in p)  # the first split file
    before = set(synced[:marker])
    frames = [str(p) for p in sorted(out.glob("seq-*/frame-*"))]
    assert len(frames) == 2 * 3 * 3  # colour, depth and pose of each frame
    assert [f for f in frames if f not in before] == []
    assert {str(out / "seq-01"), str(out / "seq-02"), str(out)} <= before


def test_cli_renders_with_overrides(tmp_path, capsys):
    config = tmp_path / "render.yaml"
    config.write_text("scene:\n  texture_size: 32\nnoise_std: 0.0\n")
    rc = render_main(
        [
            str(tmp_path / "out"),
            "--config",
            str(config),
            "--width",
            "32",
            "--height",
            "24",
            "--sequences",
            "2",
            "--frames",
            "2",
            "--seed",
            "5",
            "--num-scenes",
            "2",
            "--quiet",
            "--no-depth",
        ]
    )
    assert rc == 0
    for name in ("synth-005", "synth-006"):
        frames = read_seven_scenes(tmp_path / "out" / name, "all")
        assert len(frames) == 4 and frames[0].depth_path is None
        assert image_io.read_rgb(frames[0].image_path).shape == (24, 32, 3)
    config.write_text("widht: 3\n")
    assert render_main([str(tmp_path / "bad"), "--config", str(config), "--quiet"]) == 1
    assert "unknown key" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--num-scenes", "0"], "num_scenes must be >= 1"),
        (["--seed", "-1"], "seed >= 0"),
        (["--frames", "0"], "frames_per_sequence must be at least 1"),
        (["--sequences", "0"], "num_sequences and frames_per_sequence must be at least 1"),
        (["--sequences", "2", "--test-sequences", "5"], "at least one must stay for training"),
    ],
)
def test_render_refuses_bad_counts_in_one_line(tmp_path, capsys, args, message):
    """Before: exit 0 with nothing rendered (0 scenes), or a numpy traceback."""
    assert render_main([str(tmp_path / "out"), *args, "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("relformer-render: error: ") and message in err, err
    assert "Traceback" not in err


def test_render_refuses_no_scene_before_showing_a_progress_bar(tmp_path, capsys):
    assert render_main([str(tmp_path / "out"), "--num-scenes", "0"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("relformer-render: error: num_scenes must be >= 1"), err  # no 0frame


def test_render_refuses_an_output_that_is_a_file(tmp_path, capsys):
    out = tmp_path / "out"
    out.write_text("not a folder")
    assert render_main([str(out), "--frames", "2", "--sequences", "2", "--quiet"]) == 1
    assert "exists and is not a folder" in capsys.readouterr().err


def test_render_config_validates():
    with pytest.raises(ValueError, match="test_sequences"):
        render_scene(RenderConfig(num_sequences=1, test_sequences=2), "/nonexistent", 0)


def test_render_camera_has_square_pixels_and_4_3_sizes_keep_their_camera():
    # 4:3 sizes give exactly the camera written to camera.txt before (rendered caches stay valid)
    assert RenderConfig().intrinsics() == Intrinsics(320, 240, 292.5, 292.5, 160.0, 120.0)
    assert RenderConfig().intrinsics().to_line() == "320 240 292.5 292.5 160.0 120.0"
    full = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
    for w, h in [(64, 48), (80, 60), (96, 72), (400, 300), (1024, 768)]:
        assert RenderConfig(width=w, height=h).intrinsics() == full.scaled(w, h)
    # other shapes: one focal length for both axes (scaled to the width), centred
    square = RenderConfig(width=320, height=320).intrinsics()
    assert (square.fx, square.fy, square.cx, square.cy) == (292.5, 292.5, 160.0, 160.0)
    wide = RenderConfig(width=80, height=64).intrinsics()
    assert wide.fx == wide.fy == pytest.approx(73.125) and (wide.cx, wide.cy) == (40.0, 32.0)


def test_render_camera_can_be_given_in_the_config_and_on_the_command_line(tmp_path, capsys):
    from relformer_ros.config import ConfigError, from_dict
    from relformer_ros.tools.render import build_parser, config_from_args

    K = RenderConfig(width=64, height=48, focal=50.0, fy=52.0, cx=31.0).intrinsics()
    assert (K.fx, K.fy, K.cx, K.cy) == (50.0, 52.0, 31.0, 24.0)
    data = {"width": 64, "height": 48, "fx": 40, "fy": 41.5, "cx": 30, "cy": 25.5}
    assert from_dict(RenderConfig, data).intrinsics() == Intrinsics(64, 48, 40.0, 41.5, 30.0, 25.5)
    with pytest.raises(ConfigError, match=r"unknown key.*'fz'"):
        from_dict(RenderConfig, {"fz": 40.0})
    for bad in ({"focal": 0.0}, {"fx": -1.0}, {"fy": float("nan")}, {"cx": float("inf")}):
        with pytest.raises(ConfigError, match=f"{next(iter(bad))} must be"):
            from_dict(RenderConfig, bad)
    config = tmp_path / "render.yaml"
    config.write_text("width: 64\nheight: 48\ncy: 20.0\nfx: 40.0\n")
    args = build_parser().parse_args(["out", "--config", str(config), "--focal", "60"])
    K = config_from_args(args).intrinsics()
    # --focal sets both focal lengths, over the file's fx too; the file's cy stays
    assert (K.fx, K.fy, K.cx, K.cy) == (60.0, 60.0, 32.0, 20.0)
    args = build_parser().parse_args(["out", "--intrinsics", "100", "101", "150", "110"])
    assert config_from_args(args).intrinsics() == Intrinsics(320, 240, 100.0, 101.0, 150.0, 110.0)
    assert render_main([str(tmp_path / "bad"), "--focal", "0", "--quiet"]) == 1
    assert "focal must be" in capsys.readouterr().err
