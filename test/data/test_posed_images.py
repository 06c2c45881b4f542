"""Posed-image CSV reader on tiny sets in the real on-disk format (poses.csv, intrinsics.csv)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relformer_ros.data import image_io
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.posed_images import find_posed_image_sets, read_posed_images

POSES_HEADER = "image,tx,ty,tz,qw,qx,qy,qz\n"
INTRINSICS_HEADER = "image,fx,fy,cx,cy,width,height\n"
NAMES = ("images/2.png", "images/1.png", "images/10.png")  # listed out of name order


def _world_from_cam_quat(seed: int) -> tuple[np.ndarray, np.ndarray]:
    R = Rotation.random(random_state=seed)
    x, y, z, w = R.as_quat()
    return R.as_matrix(), np.array([w, x, y, z])


def _pose_row(name: str, seed: int) -> str:
    _, q = _world_from_cam_quat(seed)
    t = [seed, -2.0 * seed, 0.5]
    return f"{name}," + ",".join(f"{v:.9f}" for v in [*t, *q]) + "\n"


def _write_set(root, names=NAMES, depth=()):
    (root / "images").mkdir(parents=True)
    for name in names:
        image_io.write_rgb(root / name, np.zeros((4, 6, 3), np.uint8))
    (root / "poses.csv").write_text(
        POSES_HEADER + "".join(_pose_row(n, i) for i, n in enumerate(names))
    )
    (root / "intrinsics.csv").write_text(
        INTRINSICS_HEADER + "".join(f"{n},520.0,521.0,319.5,239.5,640,480\n" for n in names)
    )
    if depth:
        (root / "depth").mkdir()
    for name in depth:
        # uint16 millimetres, as PNG or (slambook2) 16-bit PGM
        cv2.imwrite(str(root / "depth" / name), np.full((4, 6), 1500, np.uint16))
    return root


@pytest.fixture
def posed_set(tmp_path):
    return _write_set(tmp_path / "room-rgbd", depth=("1.pgm", "10.png"))


def test_reads_frames_in_name_order_with_poses_and_cameras(posed_set):
    frames = read_posed_images(posed_set)
    assert [f.image_path.relative_to(posed_set).as_posix() for f in frames] == [
        "images/1.png",
        "images/10.png",
        "images/2.png",
    ]
    assert {(f.scene, f.sequence, f.scene_dir) for f in frames} == {("room-rgbd", "", posed_set)}
    # images/1.png is the second row of poses.csv (seed 1)
    R, _ = _world_from_cam_quat(1)
    T = frames[0].world_from_cam
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-8)  # camera -> world
    np.testing.assert_allclose(T[:3, 3], [1.0, -2.0, 0.5])  # the camera centre
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    # OpenCV's principal point (pixel centre at 0) moves by half a pixel to the pixel corner
    assert frames[0].intrinsics == Intrinsics(640, 480, 520.0, 521.0, 320.0, 240.0)
    assert isinstance(frames[0].intrinsics.fx, float) and isinstance(
        frames[0].intrinsics.width, int
    )


def test_depth_pairs_by_name_below_depth_folder(posed_set):
    frames = {f.image_path.name: f for f in read_posed_images(posed_set)}
    assert frames["1.png"].depth_path == posed_set / "depth" / "1.pgm"
    assert frames["10.png"].depth_path == posed_set / "depth" / "10.png"
    assert frames["2.png"].depth_path is None
    depth = image_io.read_depth(frames["1.png"].depth_path)
    np.testing.assert_allclose(depth, 1.5)  # 16-bit PGM millimetres read as metres


def test_no_depth_folder_gives_no_depth(tmp_path):
    frames = read_posed_images(_write_set(tmp_path / "facade"))
    assert [f.depth_path for f in frames] == [None] * len(NAMES)


def test_quaternion_is_normalised_within_tolerance(posed_set):
    lines = (posed_set / "poses.csv").read_text().splitlines(keepends=True)
    lines[1] = "images/2.png,0,0,0,1.0005,0,0,0\n"
    (posed_set / "poses.csv").write_text("".join(lines))
    T = {f.image_path.name: f for f in read_posed_images(posed_set)}["2.png"].world_from_cam
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


def test_column_order_and_extra_columns_do_not_matter(posed_set):
    (posed_set / "intrinsics.csv").write_text(
        "width,height,image,fx,fy,cx,cy,note\n"
        + "".join(f"640,480,{n},520,521,319.5,239.5,x\n" for n in NAMES)
    )
    assert read_posed_images(posed_set)[0].intrinsics.cx == 320.0


def test_finds_sets_under_a_root(tmp_path, posed_set):
    _write_set(tmp_path / "facade")
    (tmp_path / "not-a-set").mkdir()
    assert find_posed_image_sets(tmp_path) == [tmp_path / "facade", posed_set]
    assert find_posed_image_sets(posed_set) == [posed_set]
    with pytest.raises(DataFormatError, match="not found"):
        find_posed_image_sets(tmp_path / "missing")


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("images/10.png,1,2,3,1,0,0\n", "expected 8 fields"),
        ("images/10.png,1,2,3,0.9,0,0,0\n", "quaternion norm 0.900000 is not 1"),
        ("images/10.png,1,nan,3,1,0,0,0\n", "ty: non-finite"),
        ("images/10.png,1,2,3,1,0,0,zero\n", "qz: not a number: 'zero'"),
        ("images/9.png,1,2,3,1,0,0,0\n", "image .*images/9.png not found"),
        ("images/2.png,1,2,3,1,0,0,0\n", "images/2.png listed again \\(first on line 2\\)"),
    ],
)
def test_malformed_pose_rows_name_file_and_line(posed_set, line, fragment):
    path = posed_set / "poses.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:3]) + line)
    with pytest.raises(DataFormatError, match=fragment) as err:
        read_posed_images(posed_set)
    assert err.value.path == path and err.value.line == 4
    assert str(err.value).startswith(f"{path}:4: ")


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("images/1.png,520,521,319.5,239.5,640\n", "expected 7 fields"),
        ("images/1.png,0,521,319.5,239.5,640,480\n", "focal lengths must be positive"),
        ("images/1.png,520,521,319.5,239.5,640.5,480\n", "positive integers"),
        ("images/1.png,520,521,cx,239.5,640,480\n", "cx: not a number"),
    ],
)
def test_malformed_intrinsics_rows_name_file_and_line(posed_set, line, fragment):
    path = posed_set / "intrinsics.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2]) + line)
    with pytest.raises(DataFormatError, match=fragment) as err:
        read_posed_images(posed_set)
    assert err.value.path == path and err.value.line == 3


@pytest.mark.parametrize("csv_name", ["poses.csv", "intrinsics.csv"])
def test_missing_column_names_the_header_line(posed_set, csv_name):
    path = posed_set / csv_name
    text = path.read_text()
    path.write_text(text.replace(",fy,", ",f_y,", 1).replace(",qy,", ",q_y,", 1))
    missing = "fy" if csv_name == "intrinsics.csv" else "qy"
    with pytest.raises(DataFormatError, match=f"missing column\\(s\\) {missing}") as err:
        read_posed_images(posed_set)
    assert err.value.path == path and err.value.line == 1


def test_image_without_intrinsics_names_the_pose_line(posed_set):
    path = posed_set / "intrinsics.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(line for line in lines if not line.startswith("images/1.png")))
    with pytest.raises(
        DataFormatError, match=r"images/1.png has no row in .*intrinsics.csv"
    ) as err:
        read_posed_images(posed_set)
    assert err.value.path == posed_set / "poses.csv" and err.value.line == 3


@pytest.mark.parametrize("csv_name", ["poses.csv", "intrinsics.csv"])
def test_missing_csv_is_named(posed_set, csv_name):
    (posed_set / csv_name).unlink()
    with pytest.raises(DataFormatError, match="file not found") as err:
        read_posed_images(posed_set)
    assert err.value.path == posed_set / csv_name


def test_missing_image_can_be_allowed(posed_set):
    (posed_set / "images" / "2.png").unlink()
    assert len(read_posed_images(posed_set, check_images=False)) == len(NAMES)


def test_depth_without_colour_image_is_named(posed_set):
    image_io.write_depth(posed_set / "depth" / "7.png", np.ones((4, 6), np.float32))
    with pytest.raises(DataFormatError, match="depth image has no colour image") as err:
        read_posed_images(posed_set)
    assert err.value.path == posed_set / "depth" / "7.png"


def test_two_depth_images_for_one_frame_are_refused(posed_set):
    image_io.write_depth(posed_set / "depth" / "1.png", np.ones((4, 6), np.float32))
    with pytest.raises(DataFormatError, match="a second depth image for 1"):
        read_posed_images(posed_set)


def test_missing_set_folder(tmp_path):
    with pytest.raises(DataFormatError, match="set folder not found"):
        read_posed_images(tmp_path / "nope")
