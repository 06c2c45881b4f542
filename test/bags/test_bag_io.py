"""Bag writing and reading with rosbags: standard rosbag2 layout, bit-exact round trips, TUM."""

import math
import re

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from relformer_ros.bags import layout, messages
from relformer_ros.bags.from_seven_scenes import ConvertOptions, convert_scene, convert_sequence
from relformer_ros.bags.odometry import OdometryDrift
from relformer_ros.bags.trajectory import Trajectory, iter_messages, read_segments, read_trajectory
from relformer_ros.bags.tum import format_stamp, parse_stamp, read_tum, write_tum
from relformer_ros.bags.writer import SequenceSource, write_posed_bag, write_raw_messages
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.lens import Lens, distorted, raw_camera
from relformer_ros.data.synthetic.writer import SevenScenesWriter
from relformer_ros.geometry import poses

INTR = Intrinsics(8, 6, 7.0, 7.5, 4.0, 3.0)


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return poses.pose_from_quat_translation(
        q / np.linalg.norm(q, axis=1, keepdims=True), rng.normal(size=(n, 3))
    )


def _sequence(n, seed):
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(n, INTR.height, INTR.width, 3), dtype=np.uint8)
    return images, _poses(n, seed)


@pytest.mark.parametrize("storage, suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_write_then_read_back_bit_exact(tmp_path, storage, suffix):
    images_a, poses_a = _sequence(4, 1)
    images_b, poses_b = _sequence(3, 2)
    bag = tmp_path / "bag"
    segments = write_posed_bag(
        bag,
        [
            SequenceSource("seq-01", "mapping", zip(images_a, poses_a, strict=True), 4),
            SequenceSource("seq-02", "query", zip(images_b, poses_b, strict=True)),
        ],
        INTR,
        storage=storage,
        gap_s=0.5,
    )
    start = layout.DEFAULT_START_NS
    stamps_a = start + np.rint(np.arange(4) * 1e9 / 30).astype(np.int64)
    start_b = stamps_a[-1] + 33_333_333 + 500_000_000
    stamps_b = start_b + np.rint(np.arange(3) * 1e9 / 30).astype(np.int64)
    assert segments == [
        layout.Segment("seq-01", "mapping", int(stamps_a[0]), int(stamps_a[-1]), 4),
        layout.Segment("seq-02", "query", int(stamps_b[0]), int(stamps_b[-1]), 3),
    ]
    assert read_segments(bag) == segments

    # a standard rosbag2 folder: metadata.yaml plus one storage file
    assert (bag / "metadata.yaml").is_file() and (bag / f"bag{suffix}").is_file()
    with Reader(bag) as reader:
        topics = {t: i.msgtype for t, i in reader.topics.items()}
        assert topics == {
            "/camera/image_raw": "sensor_msgs/msg/Image",
            "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
            "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
        }
        assert reader.message_count == 21

    images = np.concatenate([images_a, images_b])
    expected_poses = np.concatenate([poses_a, poses_b])
    expected_stamps = np.concatenate([stamps_a, stamps_b])
    seen = {"/camera/image_raw": 0, "/camera/camera_info": 0, "/ground_truth/pose": 0}
    for topic, _, receive_ns, msg in iter_messages(bag):
        i = seen[topic]
        seen[topic] += 1
        assert messages.stamp_ns_of(msg) == receive_ns == expected_stamps[i]
        if topic == "/camera/image_raw":
            assert (msg.encoding, msg.header.frame_id, msg.step) == (
                "rgb8",
                "camera_optical_frame",
                24,
            )
            np.testing.assert_array_equal(messages.rgb_from_image_message(msg), images[i])
        elif topic == "/camera/camera_info":
            assert msg.header.frame_id == "camera_optical_frame"
            assert messages.intrinsics_from_camera_info_message(msg) == INTR
        else:
            pose, frame, _ = messages.pose_from_message(msg)
            assert frame == "map"
            np.testing.assert_allclose(pose, expected_poses[i], atol=1e-12)
    assert set(seen.values()) == {7}

    trajectory = read_trajectory(bag, "/ground_truth/pose", expected_frame="map")
    np.testing.assert_array_equal(trajectory.stamps_ns, expected_stamps)
    np.testing.assert_array_equal(trajectory.receive_ns, expected_stamps)
    np.testing.assert_allclose(trajectory.world_from_cam, expected_poses, atol=1e-12)


def test_frame_stamps_are_30_hz_without_drift():
    stamps = layout.frame_stamps(30 * 60 + 1, 5)
    assert stamps[0] == 5 and stamps[1] == 5 + 33_333_333 and stamps[-1] == 5 + 60 * 10**9
    assert set(np.diff(stamps)) <= {33_333_333, 33_333_334}


def test_writer_rejects_bad_input(tmp_path):
    images, ps = _sequence(1, 3)
    with pytest.raises(ValueError, match="role must be one of"):
        source = SequenceSource("s", "train", zip(images, ps, strict=True))
        write_posed_bag(tmp_path / "a", [source], INTR)
    with pytest.raises(ValueError, match="does not match the camera 8x6"):
        small = [(np.zeros((2, 2, 3), np.uint8), np.eye(4))]
        write_posed_bag(tmp_path / "b", [SequenceSource("s", "query", small)], INTR)
    with pytest.raises(ValueError, match="storage must be one of"):
        write_posed_bag(tmp_path / "c", [], INTR, storage="bag")


def test_a_failed_bag_write_leaves_no_bag_and_an_existing_one_untouched(tmp_path):
    images, ps = _sequence(4, 5)
    frames = list(zip(images, ps, strict=True))
    frames[2] = (np.zeros((2, 2, 3), np.uint8), ps[2])  # fails after two frames were written
    with pytest.raises(ValueError, match="frame 2"):
        write_posed_bag(tmp_path / "bag", [SequenceSource("s", "query", frames)], INTR)
    assert list(tmp_path.iterdir()) == []  # neither a partial bag nor its staging folder
    good = tmp_path / "good"
    write_posed_bag(good, [SequenceSource("s", "query", zip(images, ps, strict=True))], INTR)
    before = {p: p.read_bytes() for p in good.rglob("*") if p.is_file()}
    with pytest.raises(FileExistsError, match="exists already"):
        write_posed_bag(good, [SequenceSource("s", "query", zip(images, ps, strict=True))], INTR)
    assert {p: p.read_bytes() for p in good.rglob("*") if p.is_file()} == before
    with pytest.raises(FileExistsError, match="exists already"):
        write_raw_messages(good, "/t", "std_msgs/msg/String", [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good"]


def test_read_trajectory_errors(tmp_path):
    images, ps = _sequence(2, 4)
    bag = tmp_path / "bag"
    write_posed_bag(bag, [SequenceSource("s", "query", zip(images, ps, strict=True))], INTR)
    with pytest.raises(ValueError, match=r"no topic \['/pose'\]"):
        read_trajectory(bag, "/pose")
    with pytest.raises(ValueError, match="has type sensor_msgs/msg/Image"):
        read_trajectory(bag, "/camera/image_raw")
    with pytest.raises(ValueError, match="in frame 'map', expected 'odom'"):
        read_trajectory(bag, "/ground_truth/pose", expected_frame="odom")


def test_raw_messages_bag_and_non_unit_quaternion_rejected(tmp_path):
    msg = messages.pose_message(np.eye(4), 10, "map")
    msg.pose.orientation.w = 2.0
    write_raw_messages(
        tmp_path / "bad", "/pose", messages.POSE_STAMPED, [(10, messages.serialize(msg))]
    )
    with pytest.raises(ValueError, match="not a unit quaternion"):
        read_trajectory(tmp_path / "bad", "/pose")


def _seven_scenes_folder(root, sequences=(3, 2), train=(1,), test=(2,)):
    with SevenScenesWriter(root, INTR, png_compression=1) as writer:
        for s, n in enumerate(sequences, 1):
            images, ps = _sequence(n, 10 + s)
            for i in range(n):
                writer.write_frame(s, i, images[i], None, ps[i])
        writer.write_splits(train, test)
    return root


def test_convert_scene_one_bag_with_roles(tmp_path):
    scene = _seven_scenes_folder(tmp_path / "scene")
    written = convert_scene(scene, tmp_path / "bag", options=ConvertOptions(storage="sqlite3"))
    (segments,) = written.values()
    assert [(s.name, s.role, s.count) for s in segments] == [
        ("seq-01", "mapping", 3),
        ("seq-02", "query", 2),
    ]
    images, _ = _sequence(3, 11)
    first = next(m for t, _, _, m in iter_messages(tmp_path / "bag", ("/camera/image_raw",)))
    np.testing.assert_array_equal(messages.rgb_from_image_message(first), images[0])


def test_convert_scene_separate_bags_share_a_time_line(tmp_path):
    scene = _seven_scenes_folder(tmp_path / "scene")
    written = convert_scene(scene, tmp_path / "out", separate_bags=True)
    mapping, query = written[tmp_path / "out" / "mapping"], written[tmp_path / "out" / "query"]
    assert [s.role for s in mapping] == ["mapping"] and [s.role for s in query] == ["query"]
    assert query[0].start_ns > mapping[-1].end_ns
    assert read_segments(tmp_path / "out" / "query") == query
    # the stamps of one bag of both (before: a frame period earlier)
    single = convert_scene(scene, tmp_path / "one")[tmp_path / "one"]
    assert [*mapping, *query] == single
    # an existing query bag: refused before the mapping bag is written (a new mapping bag
    # beside an old query bag of another split was left)
    (tmp_path / "half" / "query").mkdir(parents=True)
    with pytest.raises(FileExistsError, match="half/query exists already"):
        convert_scene(scene, tmp_path / "half", separate_bags=True)
    assert sorted(p.name for p in (tmp_path / "half").iterdir()) == ["query"]


def test_convert_one_sequence_with_stride(tmp_path):
    scene = _seven_scenes_folder(tmp_path / "scene", sequences=(5,), train=(1,), test=())
    segments = convert_sequence(
        scene / "seq-01", tmp_path / "bag", "mapping", ConvertOptions(stride=2, rate_hz=10)
    )
    assert [(s.role, s.count) for s in segments] == [("mapping", 3)]
    trajectory = read_trajectory(tmp_path / "bag", "/ground_truth/pose")
    assert np.all(np.diff(trajectory.stamps_ns) == 100_000_000)


def test_convert_sequence_names_the_folder_it_was_given(tmp_path, monkeypatch):
    scene = _seven_scenes_folder(tmp_path / "scene", sequences=(3,), train=(1,), test=())
    monkeypatch.chdir(scene / "seq-01")
    segments = convert_sequence(".", tmp_path / "bag", "query")  # "." is seq-01 itself
    assert [(s.name, s.count) for s in segments] == [("seq-01", 3)]
    renamed = scene / "sequence1"
    (scene / "seq-01").rename(renamed)
    with pytest.raises(ValueError, match="not a 7-Scenes sequence folder"):
        convert_sequence(renamed, tmp_path / "bag2")
    with pytest.raises(ValueError, match="sequence folder not found"):
        convert_sequence(scene / "seq-09", tmp_path / "bag3")
    assert not (tmp_path / "bag2").exists() and not (tmp_path / "bag3").exists()


def test_tum_format_and_quaternion_order(tmp_path):
    s = math.sqrt(0.5)
    yaw90 = poses.pose_from_quat_translation(np.array([s, 0, 0, s]), np.array([1.0, 2.0, 3.0]))
    trajectory = Trajectory(
        np.array([1_767_225_600_000_000_001, 1_767_225_600_033_333_333]),
        np.stack([np.eye(4), yaw90]),
    )
    path = write_tum(trajectory, tmp_path / "t.tum")
    lines = path.read_text().splitlines()
    assert lines[0] == "# timestamp tx ty tz qx qy qz qw"
    number = r"-?\d+\.\d{9}"
    assert all(re.fullmatch(" ".join([number] * 8), line) for line in lines[1:])
    assert lines[1].split()[0] == "1767225600.000000001"
    values = [float(v) for v in lines[2].split()[1:]]
    np.testing.assert_allclose(values, [1, 2, 3, 0, 0, s, s], atol=1e-9)  # x y z, qx qy qz qw
    back = read_tum(path)
    np.testing.assert_array_equal(back.stamps_ns, trajectory.stamps_ns)
    np.testing.assert_allclose(back.world_from_cam, trajectory.world_from_cam, atol=1e-8)


def test_tum_stamps_are_exact_and_bad_lines_named(tmp_path):
    assert format_stamp(1_500_000_000_000_000_007) == "1500000000.000000007"
    assert parse_stamp("1500000000.000000007") == 1_500_000_000_000_000_007
    assert parse_stamp("12.5") == 12_500_000_000
    assert parse_stamp("1e3") == 10**12
    assert parse_stamp("-0.5") == -500_000_000 and parse_stamp("-2.25") == -2_250_000_000
    path = tmp_path / "bad.tum"
    path.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad.tum:3: expected 8 values, got 7"):
        read_tum(path)


@pytest.mark.parametrize("stamp", ["inf", "nan", "1e30", "99999999999999999999"])
def test_a_tum_stamp_out_of_range_is_named_with_its_line(tmp_path, stamp):
    """Before: OverflowError (or a stamp past int64) out of the reader."""
    path = tmp_path / "far.tum"
    path.write_text(f"1.0 0 0 0 0 0 0 1\n{stamp} 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"far.tum:2: .*(out of range|not a time|NaN)"):
        read_tum(path)


def test_a_tum_file_that_is_no_text_is_named(tmp_path):
    path = tmp_path / "binary.tum"
    path.write_bytes(b"1.0 0 0 0 0 0 0 1\n\xff\xfe\x00")
    with pytest.raises(ValueError, match=r"binary.tum: not a text file"):
        read_tum(path)


@pytest.mark.parametrize(
    "text, match",
    [
        ("not json", "is not JSON"),
        ('{"name": "x"}', "must be a JSON list"),
        ("[1, 2]", "a segment has the keys"),
        (
            '[{"name": "s", "role": "query", "start_ns": "zz", "end_ns": 2, "count": 1}]',
            "start_ns must be int",
        ),
        (
            '[{"name": "s", "role": "other", "start_ns": 1, "end_ns": 2, "count": 1}]',
            "not a valid segment",
        ),
    ],
)
def test_malformed_segments_in_a_bags_metadata_are_named(text, match):
    """Before: TypeError or numpy's loop error out of read_segments (and `info` printed them)."""
    with pytest.raises(ValueError, match=match):
        layout.segments_from_json(text)


def test_odometry_in_a_bag_is_the_truth_through_the_drift_and_a_latched_extrinsic(tmp_path):
    intr = Intrinsics(4, 3, 3.0, 3.0, 2.0, 1.5)
    rng = np.random.default_rng(3)
    frames = []
    for i in range(5):
        pose = np.eye(4)
        a = 0.1 * i
        pose[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        pose[:3, 3] = (0.2 * i, 0.1, 1.0)
        frames.append((rng.integers(0, 256, (3, 4, 3), dtype=np.uint8), pose))
    drift = OdometryDrift(yaw_deg_per_s=10.0, velocity_m_per_s=(0.5, 0.0, 0.1))
    bag = tmp_path / "bag"
    write_posed_bag(bag, [SequenceSource("s", "query", frames)], intr, odometry=drift)
    start = layout.DEFAULT_START_NS
    tf = [(stamp, msg) for _, _, stamp, msg in iter_messages(bag, ("/tf",))]
    static = [msg for _, _, _, msg in iter_messages(bag, ("/tf_static",))]
    assert len(tf) == 5 and len(static) == 1
    (ext,) = static[0].transforms
    assert (ext.header.frame_id, ext.child_frame_id) == ("base_link", "camera_optical_frame")
    ext_pose = messages.transform_from_message(ext)
    np.testing.assert_allclose(ext_pose, drift.base_from_cam, atol=1e-12)
    for (stamp, msg), (_, map_from_cam) in zip(tf, frames, strict=True):
        (t,) = msg.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")
        odom_from_base = messages.transform_from_message(t)
        # composed back: the drift's inverse, the odometry and the extrinsic give the truth
        map_from_odom = np.linalg.inv(drift.odom_from_map((stamp - start) / 1e9))
        np.testing.assert_allclose(
            map_from_odom @ odom_from_base @ drift.base_from_cam, map_from_cam, atol=1e-9
        )
    with Reader(bag) as reader:
        profiles = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert profiles["/tf_static"][0].durability.name == "TRANSIENT_LOCAL"
    assert profiles["/tf"][0].durability.name == "VOLATILE"


def test_a_storage_file_that_lost_messages_is_an_error_not_a_shorter_trajectory(tmp_path):
    """A sqlite3 bag whose storage holds fewer messages than its metadata lists (a row lost,
    as a damaged file can): reading its poses is refused, naming the bag and the counts.
    Before, eval scored the 4 poses left as if they were all."""
    import sqlite3

    images, ps = _sequence(5, 6)
    bag = tmp_path / "bag"
    source = SequenceSource("s", "query", zip(images, ps, strict=True))
    write_posed_bag(bag, [source], INTR, storage="sqlite3")
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as con:
        (topic_id,) = con.execute(
            "SELECT id FROM topics WHERE name = ?", (layout.GROUND_TRUTH_TOPIC,)
        ).fetchone()
        con.execute(
            "DELETE FROM messages WHERE id = (SELECT MAX(id) FROM messages WHERE topic_id = ?)",
            (topic_id,),
        )
    with pytest.raises(
        ValueError, match=r"read 4 of the 5 messages its metadata lists on /ground_truth/pose"
    ):
        read_trajectory(bag, layout.GROUND_TRUTH_TOPIC)


def test_a_bag_that_cannot_be_opened_or_read_is_named_in_one_error(tmp_path):
    """No metadata.yaml, a ROS 1 file, no such path, an mcap cut in half (a killed recorder),
    a message whose CDR header is damaged: a ValueError (FileNotFoundError) naming the bag and
    the problem. Before, the storage plugin's own text without the bag ("File end magic is
    invalid."), or a SerdeError traceback."""
    import sqlite3

    images, ps = _sequence(3, 8)

    def source():
        return [SequenceSource("s", "query", zip(images, ps, strict=True))]

    write_posed_bag(tmp_path / "whole", source(), INTR)
    (tmp_path / "no_metadata").mkdir()
    (tmp_path / "old.bag").write_bytes(b"#ROSBAG V2.0\n")
    cut = tmp_path / "cut"
    write_posed_bag(cut, source(), INTR)
    (mcap,) = cut.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    cases = {
        tmp_path / "no_metadata": "not a rosbag2 bag: no metadata.yaml in it",
        tmp_path / "old.bag": "a ROS 1 bag; convert it to rosbag2 first (rosbags-convert",
        tmp_path / "missing": "no such bag",
        cut: "not a readable rosbag2 bag",
    }
    for bag, said in cases.items():
        for read in (read_segments, lambda b: read_trajectory(b, layout.GROUND_TRUTH_TOPIC)):
            with pytest.raises((ValueError, FileNotFoundError), match=re.escape(f"{bag}: {said}")):
                read(bag)
    serde = tmp_path / "serde"
    write_posed_bag(serde, source(), INTR, storage="sqlite3")
    (db,) = serde.glob("*.db3")
    with sqlite3.connect(db) as con:  # the first pose's CDR header: no encapsulation known
        con.execute("UPDATE messages SET data = X'FFFF0000' || substr(data, 5) WHERE id = 1")
    with pytest.raises(ValueError, match=f"{serde}: its storage cannot be read"):
        list(iter_messages(serde))
    assert len(read_trajectory(tmp_path / "whole", layout.GROUND_TRUTH_TOPIC)) == 3


def test_an_unknown_message_type_is_named(tmp_path):
    """A topic of a type this package has no definition of: a ValueError naming the type, not
    the typestore's KeyError."""
    from rosbags.rosbag2 import Writer

    with Writer(tmp_path / "odd", version=9) as writer:
        conn = writer.add_connection(
            "/odd", "my_pkg/msg/Foo", msgdef="int32 a", rihs01="RIHS01_" + "0" * 64
        )
        writer.write(conn, 10, b"\x00\x01\x00\x00\x07\x00\x00\x00")
    with pytest.raises(ValueError, match=r"\['my_pkg/msg/Foo'\] are not ROS 2 Jazzy types"):
        read_trajectory(tmp_path / "odd", "/odd")
    with pytest.raises(ValueError, match="unknown message type 'my_pkg/msg/Foo'"):
        messages.deserialize(b"\x00\x01\x00\x00", "my_pkg/msg/Foo")


def test_bag_images_of_camera_encodings_are_read_as_rgb():
    """A bag from a Bayer camera or a YUV 4:2:2 USB camera is read as the node reads it."""
    images, _ = _sequence(1, 3)
    rgb = images[0]
    msg = messages.image_message(rgb, 5, "cam")
    mosaic = rgb[:, :, 1].copy()  # bayer_rggb8: R G over G B
    mosaic[0::2, 0::2], mosaic[1::2, 1::2] = rgb[0::2, 0::2, 0], rgb[1::2, 1::2, 2]
    msg.encoding, msg.step, msg.data = "bayer_rggb8", INTR.width, mosaic.reshape(-1)
    out = messages.rgb_from_image_message(msg)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    # away from the border (copied from the next row or column) each sensor pixel keeps its own
    # colour
    inner = slice(2, -2, 2), slice(2, -2, 2)
    np.testing.assert_array_equal(out[(*inner, 0)], rgb[(*inner, 0)])
    inner = slice(3, -2, 2), slice(3, -2, 2)
    np.testing.assert_array_equal(out[(*inner, 2)], rgb[(*inner, 2)])
    msg.encoding = "nv21"
    with pytest.raises(ValueError, match=r"bag image encoding 'nv21' is not supported \(rgb8, "):
        messages.rgb_from_image_message(msg)
    msg.encoding, msg.step = "yuyv", 2 * INTR.width
    msg.data = np.zeros(2 * INTR.width * INTR.height, np.uint8)
    assert messages.rgb_from_image_message(msg).shape == rgb.shape


def test_a_bag_with_a_lens_holds_raw_frames_and_their_calibration(tmp_path):
    """``lens``: the renders become the raw frames of a camera with that lens, camera_info its
    K, model and D; read back as the node reads them, they undistort to that camera."""
    intr = Intrinsics(64, 48, 58.5, 58.5, 32.0, 24.0)
    rng = np.random.default_rng(5)
    renders = rng.integers(0, 256, size=(2, 48, 64, 3), dtype=np.uint8)
    lens = Lens.parse("plumb_bob:-0.25,0.06,0,0,0")
    bag = tmp_path / "bag"
    source = SequenceSource("seq-01", "query", zip(renders, _poses(2, 5), strict=True), 2)
    write_posed_bag(bag, [source], intr, lens=lens)
    raw = raw_camera(intr, lens)
    infos = [m for _, _, _, m in iter_messages(bag, (layout.CAMERA_INFO_TOPIC,))]
    images = [m for _, _, _, m in iter_messages(bag, (layout.IMAGE_TOPIC,))]
    assert infos[0].distortion_model == "plumb_bob"
    assert list(infos[0].d) == [-0.25, 0.06, 0.0, 0.0, 0.0]
    assert messages.intrinsics_from_camera_info_message(infos[0]) == raw
    for msg, render in zip(images, renders, strict=True):
        np.testing.assert_array_equal(
            messages.rgb_from_image_message(msg), distorted(render, intr, raw, lens)
        )
    camera, undistortion = messages.camera_from_camera_info_message(infos[0], "undistort")
    assert undistortion is not None and undistortion.raw == raw and camera == undistortion.target
    assert messages.camera_from_camera_info_message(infos[0], "rectified") == (raw, None)  # P


def test_the_header_stamp_is_read_from_the_cdr_bytes_of_any_stamped_message():
    pose = messages.pose_message(np.eye(4), 1_700_000_123_456_789_012 // 1000, "map")
    raw = messages.serialize(pose)
    assert messages.header_stamp_ns_of_cdr(raw) == 1_700_000_123_456_789
    assert messages.starts_with_header(messages.POSE_STAMPED)
    assert messages.starts_with_header(messages.IMAGE)
    assert not messages.starts_with_header(messages.TF_MESSAGE)
    assert messages.header_stamp_ns_of_cdr(raw[:8]) is None  # too short
