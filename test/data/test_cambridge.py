"""Cambridge Landmarks reader on tiny ``dataset_*.txt`` fixtures in the real format."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relformer_ros.data import image_io
from relformer_ros.data.cambridge import cambridge_to_world_from_cam, read_cambridge
from relformer_ros.data.format_error import DataFormatError

HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


def _row(name: str, c: np.ndarray, q_wxyz: np.ndarray) -> str:
    return f"{name} " + " ".join(f"{v:.9f}" for v in [*c, *q_wxyz]) + "\n"


def _cam_from_world_quat(seed: int) -> tuple[np.ndarray, np.ndarray]:
    R = Rotation.random(random_state=seed)
    x, y, z, w = R.as_quat()
    return R.as_matrix(), np.array([w, x, y, z])


@pytest.fixture
def scene(tmp_path):
    root = tmp_path / "KingsCollege"
    rows = []
    for i, (seq, name) in enumerate([("seq1", "frame00001.png"), ("seq4", "frame00012.png")]):
        (root / seq).mkdir(parents=True, exist_ok=True)
        image_io.write_rgb(root / seq / name, np.zeros((4, 6, 3), np.uint8))
        _, q = _cam_from_world_quat(i)
        rows.append(_row(f"{seq}/{name}", np.array([10.0 * i, -3.0, 1.5]), q))
    (root / "dataset_train.txt").write_text(HEADER + rows[0] + rows[1])
    (root / "dataset_test.txt").write_text(HEADER + rows[1])
    return root


def test_reads_frames_and_converts_to_camera_to_world(scene):
    frames = read_cambridge(scene, "train")
    assert [f.image_path.relative_to(scene).as_posix() for f in frames] == [
        "seq1/frame00001.png",
        "seq4/frame00012.png",
    ]
    assert [f.sequence for f in frames] == ["seq1", "seq4"]
    assert frames[0].scene == "KingsCollege" and frames[0].intrinsics is None
    R_cw, _ = _cam_from_world_quat(1)
    T = frames[1].world_from_cam
    np.testing.assert_allclose(T[:3, 3], [10.0, -3.0, 1.5])  # the camera centre
    np.testing.assert_allclose(T[:3, :3], R_cw.T, atol=1e-8)
    # A world point maps into the camera as x_cam = R_cw (X - c).
    X = np.array([1.0, 2.0, 3.0])
    x_cam = np.linalg.inv(T) @ np.append(X, 1.0)
    np.testing.assert_allclose(x_cam[:3], R_cw @ (X - T[:3, 3]), atol=1e-8)
    assert len(read_cambridge(scene, "test")) == 1


def test_known_conversion():
    # R_cw = 90 degrees about z, so the camera x axis is world -y; the centre is the translation.
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    T = cambridge_to_world_from_cam(np.array([1.0, 2.0, 3.0]), q)
    np.testing.assert_allclose(T[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])


@pytest.mark.parametrize(
    ("row", "fragment"),
    [
        ("seq1/frame00001.png 1 2 3 1 0 0\n", "expected 'ImageFile X Y Z W P Q R', got 7"),
        ("seq1/frame00001.png 1 2 3 0.9 0 0 0\n", "quaternion norm 0.900000 is not 1"),
        ("seq1/frame00001.png 1 nan 3 1 0 0 0\n", "non-finite"),
        ("seq1/frame00001.png 1 2 3 1 0 0 zero\n", "not a number"),
        ("seq9/frame00001.png 1 2 3 1 0 0 0\n", "image .*seq9/frame00001.png not found"),
    ],
)
def test_malformed_rows_name_file_and_line(scene, row, fragment):
    good = (scene / "dataset_train.txt").read_text().splitlines(keepends=True)
    (scene / "dataset_train.txt").write_text("".join(good[:4]) + row)
    with pytest.raises(DataFormatError, match=fragment) as err:
        read_cambridge(scene, "train")
    assert "dataset_train.txt:5:" in str(err.value) and err.value.line == 5


def test_missing_list_and_unchecked_images(scene):
    (scene / "dataset_test.txt").unlink()
    with pytest.raises(DataFormatError, match=r"dataset_test\.txt: pose list not found"):
        read_cambridge(scene, "test")
    (scene / "seq1" / "frame00001.png").unlink()
    assert len(read_cambridge(scene, "train", check_images=False)) == 2


@pytest.mark.parametrize("lines", ["", "Visual Landmark Dataset V1\n", HEADER.rstrip("\n")])
def test_a_list_with_fewer_than_three_header_lines_is_refused(scene, lines):
    path = scene / "dataset_train.txt"
    path.write_text(lines)
    with pytest.raises(DataFormatError, match="expected 3 header lines") as err:
        read_cambridge(scene, "train")
    assert err.value.path == path and str(err.value).startswith(f"{path}")
