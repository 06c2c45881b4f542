"""7-Scenes reader on a tiny fixture written in the real on-disk format."""

from __future__ import annotations

import numpy as np
import pytest

from relformer_ros.data import image_io
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.seven_scenes import (
    find_scenes,
    read_camera_file,
    read_pose_file,
    read_seven_scenes,
    read_split_file,
    write_pose_file,
)


def _seven_scenes_style(T: np.ndarray) -> str:
    """A pose written like the 7-Scenes files: 3-digit exponents, tab-separated, trailing tab."""

    def num(v: float) -> str:
        mantissa, exp = f"{v:.7e}".split("e")
        return f"{mantissa}e{exp[0]}{int(exp[1:]):03d}"

    return "".join("\t".join(num(v) for v in row) + "\t\n" for row in T)


def _pose(i: int) -> np.ndarray:
    a = 0.1 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.1 * i, -0.2, 1.0 + i]
    return T


@pytest.fixture
def scene(tmp_path):
    root = tmp_path / "chess"
    for s in (1, 2, 3):
        seq = root / f"seq-{s:02d}"
        seq.mkdir(parents=True)
        for i in range(2):
            stem = seq / f"frame-{i:06d}"
            image_io.write_rgb(f"{stem}.color.png", np.full((6, 8, 3), 10 * s + i, np.uint8))
            depth = np.full((6, 8), 1.5, np.float32)
            depth[0, 0] = 0
            image_io.write_depth(f"{stem}.depth.png", depth)
            write_pose_file(f"{stem}.pose.txt", _pose(10 * s + i))
    (root / "TrainSplit.txt").write_text("sequence1\nsequence3\n\n")
    (root / "TestSplit.txt").write_text("sequence2\n")
    return root


def test_reads_train_and_test_splits(scene):
    train = read_seven_scenes(scene, "train")
    test = read_seven_scenes(scene, "test")
    assert [(f.sequence, f.image_path.name) for f in train] == [
        ("seq-01", "frame-000000.color.png"),
        ("seq-01", "frame-000001.color.png"),
        ("seq-03", "frame-000000.color.png"),
        ("seq-03", "frame-000001.color.png"),
    ]
    assert [f.sequence for f in test] == ["seq-02", "seq-02"]
    assert len(read_seven_scenes(scene, "all")) == 6
    f = train[3]
    np.testing.assert_allclose(f.world_from_cam, _pose(31), atol=1e-7)
    assert f.scene == "chess"
    assert f.depth_path is not None and f.depth_path.name == "frame-000001.depth.png"
    assert f.relative_image_path == "/seq-03/frame-000001.color.png"
    assert f.intrinsics == Intrinsics.seven_scenes()
    assert f.intrinsics.fx == 585.0 and f.intrinsics.cx == 320.0


def test_depth_png_is_millimetres_with_invalid_zero(scene):
    f = read_seven_scenes(scene, "train")[0]
    raw = __import__("cv2").imread(str(f.depth_path), -1)
    assert raw.dtype == np.uint16 and raw[1, 1] == 1500 and raw[0, 0] == 0
    depth = image_io.read_depth(f.depth_path)
    assert depth[1, 1] == pytest.approx(1.5) and depth[0, 0] == 0


def test_depth_65535_is_invalid(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "d.png"), np.array([[65535, 1000]], np.uint16))
    np.testing.assert_allclose(image_io.read_depth(tmp_path / "d.png"), [[0.0, 1.0]])


def test_seven_scenes_style_pose_text_parses(tmp_path):
    text = _seven_scenes_style(_pose(3))
    assert "e-001" in text and text.splitlines()[0].endswith("\t")
    (tmp_path / "p.pose.txt").write_text(text)
    np.testing.assert_allclose(read_pose_file(tmp_path / "p.pose.txt"), _pose(3), atol=1e-7)


def test_camera_sidecar_overrides_default(scene):
    (scene / "camera.txt").write_text("320 240 292.5 292.5 160 120\n")
    f = read_seven_scenes(scene, "test")[0]
    assert f.intrinsics == Intrinsics.seven_scenes(320, 240)
    assert read_camera_file(scene / "camera.txt").K[0, 0] == 292.5
    given = Intrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)
    assert read_seven_scenes(scene, "test", intrinsics=given)[0].intrinsics == given


@pytest.mark.parametrize("line", ["640 480 585 585 nan 240", "640 480 inf 585 320 240"])
def test_camera_sidecar_with_non_finite_values_is_refused(scene, line):
    (scene / "camera.txt").write_text(line + "\n")
    with pytest.raises(DataFormatError, match=r"camera.txt.*(finite|positive)"):
        read_camera_file(scene / "camera.txt")


def test_find_scenes(scene):
    assert find_scenes(scene.parent) == [scene]
    assert find_scenes(scene) == [scene]


@pytest.mark.parametrize(
    ("text", "fragment", "line"),
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "expected 4 rows", None),
        ("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", "expected 4 numbers", 2),
        ("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", "non-finite", 3),
        ("1 0 0 0\n0 1 0 x\n0 0 1 0\n0 0 0 1\n", "not a number", 2),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "last row", 4),
        ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not a proper rotation", None),
    ],
)
def test_bad_pose_file_names_file_and_line(tmp_path, text, fragment, line):
    path = tmp_path / "frame-000000.pose.txt"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=fragment) as err:
        read_pose_file(path)
    expected = f"{path}:{line}:" if line else f"{path}:"
    assert str(err.value).startswith(expected)
    assert err.value.line == line


def test_missing_pose_file(scene):
    (scene / "seq-01" / "frame-000001.pose.txt").unlink()
    with pytest.raises(DataFormatError, match=r"frame-000001\.pose\.txt: pose file not found"):
        read_seven_scenes(scene, "train")


def test_bad_split_line(scene):
    (scene / "TestSplit.txt").write_text("sequence2\nseq 4\n")
    with pytest.raises(DataFormatError, match=r"TestSplit\.txt:2: expected 'sequenceN'"):
        read_split_file(scene / "TestSplit.txt")


def test_split_lists_missing_sequence(scene):
    (scene / "TestSplit.txt").write_text("sequence7\n")
    with pytest.raises(DataFormatError, match=r"sequence7 but .*seq-07 does not exist"):
        read_seven_scenes(scene, "test")


def test_missing_split_file_and_scene(scene, tmp_path):
    (scene / "TrainSplit.txt").unlink()
    with pytest.raises(DataFormatError, match=r"TrainSplit\.txt: split file not found"):
        read_seven_scenes(scene, "train")
    with pytest.raises(DataFormatError, match="scene folder not found"):
        read_seven_scenes(tmp_path / "nope")
    with pytest.raises(ValueError, match="split must be"):
        read_seven_scenes(scene, "val")


def test_intrinsics_scaling():
    K = Intrinsics.seven_scenes(320, 240)
    assert (K.fx, K.fy, K.cx, K.cy) == (292.5, 292.5, 160.0, 120.0)
    np.testing.assert_allclose(K.K, [[292.5, 0, 160], [0, 292.5, 120], [0, 0, 1]])
    assert K.scaled(640, 480) == Intrinsics.seven_scenes()
    assert K.to_line() == "320 240 292.5 292.5 160.0 120.0"


@pytest.mark.parametrize("left", [("pose.txt",), ("pose.txt", "depth.png"), ("depth.png",)])
def test_a_frame_without_its_colour_image_names_the_missing_image(scene, left):
    # frames are found by their colour images: a lost image must not drop the frame silently
    seq = scene / "seq-03"
    (seq / "frame-000001.color.png").unlink()
    for kind in {"pose.txt", "depth.png"} - set(left):
        (seq / f"frame-000001.{kind}").unlink()
    for split in ("train", "all"):
        with pytest.raises(DataFormatError, match="colour image not found") as err:
            read_seven_scenes(scene, split)
        assert err.value.path == seq / "frame-000001.color.png"
        assert all(f"frame-000001.{kind}" in str(err.value) for kind in left)
    # the other split does not read seq-03
    assert len(read_seven_scenes(scene, "test")) == 2


def test_a_split_sequence_without_frames_names_split_file_line_and_folder(scene):
    for f in (scene / "seq-03").iterdir():
        f.unlink()
    with pytest.raises(DataFormatError, match=r"seq-03, which holds no frames") as err:
        read_seven_scenes(scene, "train")
    assert str(err.value).startswith(f"{scene / 'TrainSplit.txt'}:2:")
    assert err.value.line == 2
    # ``all`` has no split line to blame: an empty folder just gives no frames
    assert [f.sequence for f in read_seven_scenes(scene, "all")].count("seq-03") == 0


def test_split_lists_missing_sequence_with_its_line(scene):
    (scene / "TestSplit.txt").write_text("sequence2\n\nsequence7\n")
    with pytest.raises(DataFormatError, match="seq-07 does not exist") as err:
        read_seven_scenes(scene, "test")
    assert err.value.line == 3


def test_find_scenes_on_a_missing_root_names_it(tmp_path):
    with pytest.raises(DataFormatError, match="dataset root not found") as err:
        find_scenes(tmp_path / "nope")
    assert err.value.path == tmp_path / "nope"
    (tmp_path / "file").write_text("")
    with pytest.raises(DataFormatError, match=r"file: dataset root not found"):
        find_scenes(tmp_path / "file")


def test_unreadable_or_wrongly_typed_depth_png_names_the_file(tmp_path):
    import cv2

    garbage = tmp_path / "garbage.depth.png"
    garbage.write_bytes(b"not a png")
    with pytest.raises(DataFormatError, match="not found or not readable") as err:
        image_io.read_depth(garbage)
    assert err.value.path == garbage
    with pytest.raises(DataFormatError, match="not found or not readable"):
        image_io.read_depth(tmp_path / "missing.depth.png")
    eight_bit = tmp_path / "8bit.depth.png"  # 7-Scenes depth is uint16 millimetres
    cv2.imwrite(str(eight_bit), np.full((4, 4), 200, np.uint8))
    with pytest.raises(DataFormatError, match="expected 1-channel uint16, got uint8") as err:
        image_io.read_depth(eight_bit)
    assert str(err.value).startswith(f"{eight_bit}:")
    colour = tmp_path / "colour.depth.png"
    cv2.imwrite(str(colour), np.full((4, 4, 3), 1000, np.uint16))
    with pytest.raises(DataFormatError, match=r"uint16 \(4, 4, 3\)"):
        image_io.read_depth(colour)


@pytest.mark.parametrize(("width", "height"), [(320, 320), (640, 360), (100, 400), (1, 1)])
def test_seven_scenes_camera_has_square_pixels_and_a_centred_principal_point(width, height):
    K = Intrinsics.seven_scenes(width, height)
    assert (K.width, K.height) == (width, height)
    assert K.fx == K.fy == pytest.approx(585.0 * width / 640, rel=1e-15)
    assert K.cx == pytest.approx(width / 2, rel=1e-15) and K.cy == pytest.approx(height / 2)


def test_seven_scenes_camera_at_4_3_sizes_is_exactly_the_scaled_camera():
    # cameras written to camera.txt (and rendered caches) before square pixels stay bit for bit
    full = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
    for width in range(4, 4001, 4):
        height = width * 3 // 4
        assert Intrinsics.seven_scenes(width, height) == full.scaled(width, height), width
    assert Intrinsics.seven_scenes(96, 72).to_line() == full.scaled(96, 72).to_line()
