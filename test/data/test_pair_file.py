"""Relformer pair CSV: reading published rows, writing, round trips and malformed input."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.pair_file import (
    HEADER,
    frames_from_record,
    read_pair_file,
    record_from_frames,
    write_pair_file,
)
from relformer_ros.geometry.rotations import quat_to_matrix

# The header and first two rows of Relformer's published NN_7scenes_fire.csv.
PUBLISHED = """img_path_a,img_path_b,scene_a,scene_b,scene_id_a,scene_id_b,,x1_a,x2_a,x3_a,q1_a,q2_a,q3_a,q4_a,x1_b,x2_b,x3_b,q1_b,q2_b,q3_b,q4_b
/seq-03/frame-000000.color.png,/seq-02/frame-000840.color.png,fire,fire,1,1,1,-0.026628,-0.401362,0.237611,0.98361,-0.137283,0.067364,0.095459,-0.357257,-0.309287,0.423018,0.983478,-0.160324,0.041595,0.072599
/seq-03/frame-000000.color.png,/seq-02/frame-000837.color.png,fire,fire,1,1,1,-0.026628,-0.401362,0.237611,0.98361,-0.137283,0.067364,0.095459,-0.410979,-0.300004,0.425342,0.983104,-0.156763,0.053166,0.077712
"""  # noqa: E501


@pytest.fixture
def published(tmp_path) -> pathlib.Path:
    path = tmp_path / "NN_7scenes_fire.csv"
    path.write_text(PUBLISHED)
    return path


def test_header_constant_matches_published():
    assert ",".join(HEADER) == PUBLISHED.splitlines()[0]


def test_reads_published_rows(published):
    rows = read_pair_file(published)
    assert len(rows) == 2
    r = rows[0]
    assert (r.path_a, r.path_b) == (
        "/seq-03/frame-000000.color.png",
        "/seq-02/frame-000840.color.png",
    )
    assert (r.scene_a, r.scene_b, r.scene_id_a, r.scene_id_b, r.unnamed) == (
        "fire",
        "fire",
        1,
        1,
        "1",
    )
    np.testing.assert_allclose(r.position_a, [-0.026628, -0.401362, 0.237611])
    np.testing.assert_allclose(np.linalg.norm(r.quat_b), 1.0)
    assert r.quat_a[0] == pytest.approx(0.98361, abs=1e-5)  # w first
    world_from_a, world_from_b = r.poses()
    np.testing.assert_allclose(world_from_a[:3, 3], r.position_a)
    np.testing.assert_allclose(world_from_b[:3, :3], quat_to_matrix(r.quat_b), atol=1e-12)
    _, b_cw = r.poses("cam_from_world")
    np.testing.assert_allclose(b_cw[:3, :3], quat_to_matrix(r.quat_b).T, atol=1e-12)


def test_round_trip(published, tmp_path):
    rows = read_pair_file(published)
    out = tmp_path / "out.csv"
    write_pair_file(out, rows)
    assert out.read_text().splitlines()[0] == PUBLISHED.splitlines()[0]
    again = read_pair_file(out)
    for a, b in zip(rows, again, strict=True):
        assert (a.path_a, a.path_b, a.unnamed, a.scene_id_b) == (
            b.path_a,
            b.path_b,
            b.unnamed,
            b.scene_id_b,
        )
        np.testing.assert_allclose(a.quat_a, b.quat_a, atol=1e-8)
        np.testing.assert_allclose(a.position_b, b.position_b, atol=1e-8)


def _touch_images(root: pathlib.Path, text: str = PUBLISHED) -> None:
    """Empty files at the images the rows of ``text`` name (enough for the existence check)."""
    for line in text.splitlines()[1:]:
        a, b, scene_a, scene_b = line.split(",")[:4]
        for scene, path in ((scene_a, a), (scene_b, b)):
            image = root / scene / path.lstrip("/")
            image.parent.mkdir(parents=True, exist_ok=True)
            image.touch()


def test_frames_from_and_to_records(published, tmp_path):
    row = read_pair_file(published)[1]
    query, ref = frames_from_record(row, tmp_path / "7Scenes", check_images=False)
    assert query.image_path == tmp_path / "7Scenes" / "fire" / "seq-03" / "frame-000000.color.png"
    assert ref.sequence == "seq-02" and ref.scene == "fire"
    assert query.relative_image_path == row.path_a
    back = record_from_frames(query, ref, {"fire": 1})
    assert (back.path_a, back.path_b, back.scene_id_a) == (row.path_a, row.path_b, 1)
    np.testing.assert_allclose(back.position_b, row.position_b)
    np.testing.assert_allclose(back.quat_a, row.quat_a, atol=1e-8)  # w >= 0 canonical sign
    cw = record_from_frames(query, ref, rotation="cam_from_world")
    np.testing.assert_allclose(cw.poses("cam_from_world")[0], query.world_from_cam, atol=1e-10)


def test_record_from_frames_converts_rotation():
    R = quat_to_matrix(np.array([0.5, 0.5, 0.5, 0.5]))
    T = np.eye(4)
    T[:3, :3] = R
    f = PosedFrame(
        pathlib.Path("/d/s/seq-01/frame-000000.color.png"), T, "s", "seq-01", pathlib.Path("/d/s")
    )
    r = record_from_frames(f, f)
    np.testing.assert_allclose(r.quat_a, [0.5, 0.5, 0.5, 0.5], atol=1e-12)


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda c: c.replace(",0.98361,", ",0.5,", 1), "q\\*_a has norm"),
        (lambda c: c.replace(",-0.401362,", ",nan,", 1), "non-finite"),
        (lambda c: c.replace(",0.983478,", ",abc,", 1), "bad number"),
        (lambda c: c.replace(",fire,1,1,1,", ",fire,1,1,", 1), "expected 21 columns, got 20"),
        (lambda c: c.replace(",fire,1,1,1,", ",fire,x,1,1,", 1), "bad number"),
        (lambda c: c.replace("/seq-03/frame-000000.color.png,", " ,", 1), "empty img_path_a"),
    ],
)
def test_bad_rows_name_file_and_line(published, edit, fragment):
    published.write_text(edit(PUBLISHED))
    with pytest.raises(DataFormatError, match=fragment) as err:
        read_pair_file(published)
    assert f"{published}:2:" in str(err.value)


def test_bad_header_and_missing_file(published, tmp_path):
    published.write_text(PUBLISHED.replace("q4_b", "q5_b", 1))
    with pytest.raises(DataFormatError, match=r":1: header lacks columns \['q4_b'\]"):
        read_pair_file(published)
    with pytest.raises(DataFormatError, match="pair file not found"):
        read_pair_file(tmp_path / "none.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(DataFormatError, match="empty file"):
        read_pair_file(tmp_path / "empty.csv")


def test_a_cambridge_pair_list_is_read_with_world_to_camera_rotations(published, tmp_path):
    # Cambridge lists copy the dataset's world-to-camera quaternion; 7-Scenes lists hold the
    # camera-to-world one: the dataset format picks the convention for training and evaluation
    from relformer_ros.data.datasets import DatasetConfig, load_pair_file_frames

    row = read_pair_file(published)[1]
    _touch_images(tmp_path)
    seven = load_pair_file_frames(DatasetConfig(root=str(tmp_path), pair_file=str(published)))
    cambridge = load_pair_file_frames(
        DatasetConfig(root=str(tmp_path), format="cambridge", pair_file=str(published))
    )
    R = quat_to_matrix(row.quat_a)
    np.testing.assert_allclose(seven[1][0].world_from_cam[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(cambridge[1][0].world_from_cam[:3, :3], R.T, atol=1e-12)
    np.testing.assert_allclose(cambridge[1][1].world_from_cam[:3, 3], row.position_b)


def test_records_remember_their_file_and_line(published):
    rows = read_pair_file(published)
    assert [(r.source, r.line) for r in rows] == [(published, 2), (published, 3)]
    made = record_from_frames(*frames_from_record(rows[0], "/d", check_images=False))
    assert (made.source, made.line) == (None, None)


def test_a_missing_image_names_the_pair_file_and_line(published, tmp_path):
    root = tmp_path / "7Scenes"
    _touch_images(root)
    rows = read_pair_file(published)
    assert frames_from_record(rows[1], root)[1].image_path.is_file()
    missing = root / "fire" / "seq-02" / "frame-000837.color.png"
    missing.unlink()
    frames_from_record(rows[0], root)  # row 2 names other images
    with pytest.raises(DataFormatError) as err:
        frames_from_record(rows[1], root)
    assert str(err.value) == f"{published}:3: image {missing} not found"
    assert (err.value.path, err.value.line) == (published, 3)
    # the training/evaluation loader checks when it resolves the rows against the root
    from relformer_ros.data.datasets import DatasetConfig, load_pair_file_frames

    with pytest.raises(DataFormatError, match=f"{published}:3: image"):
        load_pair_file_frames(DatasetConfig(root=str(root), pair_file=str(published)))
    # a record made in memory names the image itself
    made = record_from_frames(*frames_from_record(rows[1], root, check_images=False))
    with pytest.raises(DataFormatError, match="image of a pair record not found") as err:
        frames_from_record(made, root)
    assert err.value.path == missing


def test_a_byte_order_mark_is_not_part_of_the_header(published):
    # spreadsheet exports often start with a UTF-8 BOM; it would glue onto "img_path_a"
    published.write_text(PUBLISHED, encoding="utf-8-sig")
    assert published.read_bytes().startswith(b"\xef\xbb\xbfimg_path_a,")
    rows = read_pair_file(published)
    assert len(rows) == 2 and rows[0].path_a == "/seq-03/frame-000000.color.png"
    assert rows[1].line == 3
