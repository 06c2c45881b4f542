"""What /diagnostics says about the methods, the stamped histories the node matches inputs with,
and the command line the node is started with (no ROS graph)."""

from __future__ import annotations

import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostics_status import status_of as _status

from relformer_ros.ros.diagnostics import METHODS, FrameStats
from relformer_ros.ros.localizer_process import ros_args
from relformer_ros.ros.stamped_history import StampedHistory


def test_refused_input_other_than_frames_is_counted_apart_with_the_last_error():
    stats = FrameStats()
    stats.on_received(0.0)
    stats.on_rejected("image: image 250x200 = 50000 px is above the pixel budget")
    stats.on_refused("camera_info: principal point cx = -5000 (K) lies outside")
    _, values = _status(stats, 0.5)
    assert values["frames_rejected"] == "1" and values["inputs_refused"] == "1"
    assert values["last_input_error"].startswith("camera_info: principal point")
    stats.on_refused("anchor_pose: PoseStamped: position x = 1e+12 m is beyond max_coordinate_m")
    _, values = _status(stats, 0.6)
    assert values["inputs_refused"] == "2" and values["frames_rejected"] == "1"
    assert values["last_input_error"].startswith("anchor_pose: ")


def test_method_counts_shares_and_the_last_frame():
    stats = FrameStats()
    frames = [
        ("absolute", 120, 150, ""),
        ("absolute", 90, 130, ""),
        ("relative", 40, 70, ""),
        ("relformer", 12, 60, "absolute: 12 inliers < 20; relative: no pose"),
    ]
    for t, (method, inliers, matches, why) in enumerate(frames):
        stats.on_received(float(t))
        kwargs = dict(method=method, inliers=inliers, matches=matches, geometric_reason=why)
        stats.on_processed(True, "", 10.0, 5.0, now=float(t), **kwargs)
    stats.on_received(4.0)
    stats.on_processed(False, "geometry: ...; relformer: no anchors", 0.0, 1.0, now=4.0)
    _, values = _status(stats, 4.0)
    assert [values[f"frames_{m}"] for m in METHODS] == ["2", "1", "1"]
    assert values["frames_localized"] == "4" and values["frames_not_localized"] == "1"
    assert [values[f"share_{m}"] for m in METHODS] == ["0.400", "0.200", "0.200"]
    assert values["share_not_localized"] == "0.200"
    # the last frame was not localized: no method, its reason
    assert values["method"] == "" and values["reason"].startswith("geometry: ")
    assert values["depth"] == "off"

    stats.on_received(5.0)
    stats.on_processed(
        True, "", 10.0, 5.0, now=5.0, method="relformer", inliers=8, geometric_reason="why"
    )
    status, values = _status(stats, 5.0)
    assert status.level == DiagnosticStatus.OK and status.message == "localized (relformer)"
    assert (values["method"], values["inliers"], values["geometric_reason"]) == (
        "relformer",
        "8",
        "why",
    )


def _localized_then(stats: FrameStats, t: float = 0.0) -> None:
    """One frame taken and localized at ``t``."""
    stats.on_received(t)
    stats.on_taken(t)
    stats.on_processed(True, "", 10.0, 5.0, t, method="absolute")


def test_every_frame_rejected_after_a_fix_warns_at_once_not_after_lost_timeout():
    """Frames that keep arriving but are all rejected (a driver's clock stepped back, a wrong
    frame_id): WARN after REJECTING_S, naming the rejection; it said "localized" until
    lost_timeout_s had passed."""
    stats = FrameStats()
    _localized_then(stats)
    for i in range(1, 40):  # 30 Hz, every frame rejected
        stats.on_received(i / 30)
        stats.on_rejected("image: stale stamp: 12.000 s older than the node clock")
    status, values = _status(stats, 40 / 30, lost_timeout_s=5.0)
    assert status.level == DiagnosticStatus.WARN, status.message
    assert status.message.startswith("every frame rejected for 1.3 s (39 frames): image: stale")
    assert values["localized"] == "true"  # the last frame processed still was
    for i in range(40, 180):
        stats.on_received(i / 30)
        stats.on_rejected("image: stale stamp: 12.000 s older than the node clock")
    later, _ = _status(stats, 6.0, lost_timeout_s=5.0)  # then lost, still naming why
    assert "every frame rejected for 6.0 s" in later.message and "no fix for 6.0 s" in later.message


def test_a_twin_rejected_after_each_taken_frame_keeps_the_status_ok():
    """One stream on image and image/compressed: each frame's twin is rejected (same stamp)
    right after the frame is taken; at 1 Hz too, the status stays OK. A twin never counts: one
    stale camera frame on both topics is one rejection, not "every frame"."""
    stats = FrameStats()
    for i in range(10):
        _localized_then(stats, float(i))
        stats.on_received(i + 0.01)
        stats.on_rejected("compressed image: the stamp of a frame taken already", twin=True)
        status, _ = _status(stats, i + 0.99)
        assert status.level == DiagnosticStatus.OK, status.message
    stats.on_received(10.0)
    stats.on_rejected("image: stale stamp: 12.000 s older than the node clock")
    stats.on_received(10.01)
    stats.on_rejected("compressed image: the stamp of a frame taken already", twin=True)
    one_rejected, _ = _status(stats, 11.5)  # two rejections are needed, not only time
    assert "every frame rejected" not in one_rejected.message


def test_an_activation_starts_the_rejections_and_failures_afresh():
    """Rejections or a failure from before a deactivation: not "every frame rejected for
    300 s" (the time inactive counted) at the first rejection after it."""
    stats = FrameStats()
    _localized_then(stats)
    for _ in range(3):
        stats.on_rejected("image: stale stamp")
    stats.on_failed("internal error: boom")
    stats.resume(300.0)
    stats.on_received(300.1)
    stats.on_rejected("image: stale stamp")
    status, _ = _status(stats, 300.2)
    assert "every frame rejected" not in status.message and "failed" not in status.message
    for i in range(40):
        stats.on_received(300.2 + i / 30)
        stats.on_rejected("image: stale stamp")
    status, _ = _status(stats, 301.6)
    assert status.message.startswith("every frame rejected for 1.6 s (41 frames)"), status.message


def test_a_frame_whose_localizing_raised_is_said_until_one_is_processed():
    stats = FrameStats()
    _localized_then(stats)
    stats.on_received(0.1)
    stats.on_taken(0.1)
    stats.on_failed("internal error: boom")
    status, values = _status(stats, 0.2)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == "localizing a frame failed: internal error: boom"
    assert values["frames_rejected"] == "1"
    _localized_then(stats, 0.3)
    assert _status(stats, 0.4)[0].level == DiagnosticStatus.OK


def test_a_localized_node_whose_map_to_odom_is_not_published_warns():
    """Nav2 cannot run without map -> odom: with publish_tf on and none published, a localized
    node is WARN and says why; not yet localized, the other warnings stand alone."""
    missing = "map -> odom not published: no odom -> camera transform at the fix's stamp"
    stats = FrameStats()
    stats.on_received(0.0)
    status, _ = _status(stats, 0.1, tf_missing=missing)
    assert status.message == "no frame processed yet"
    stats.on_processed(True, "", 10.0, 5.0, now=0.2, method="absolute", inliers=80)
    status, _ = _status(stats, 0.3, tf_missing=missing)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == f"localized (absolute); {missing}"
    status, _ = _status(stats, 0.3)
    assert status.level == DiagnosticStatus.OK and status.message == "localized (absolute)"


def test_no_frame_processed_has_empty_shares_and_an_unknown_method_is_a_bug():
    _, values = _status(FrameStats(), 0.0)
    assert all(values[f"share_{m}"] == "" for m in METHODS) and values["method"] == ""
    with pytest.raises(ValueError, match="method must be one of"):
        FrameStats().on_processed(True, "", 1.0, 1.0, method="pnp")


def test_stamped_history_matches_the_nearest_stamp_within_the_tolerance_and_stays_bounded():
    history: StampedHistory[str] = StampedHistory(maxlen=3)
    for stamp in (100, 300, 200, 400):  # out of order; the oldest (100) is forgotten
        history.add(stamp, f"item {stamp}")
    assert len(history) == 3
    assert history.match(100, 10) is None
    assert history.match(290, 15) == ("item 300", 300)
    assert history.match(250, 49) is None
    history.add(300, "again")
    assert history.match(300, 0) == ("again", 300) and len(history) == 3
    with pytest.raises(ValueError, match="maxlen"):
        StampedHistory(0)


def test_a_match_can_wait_for_the_item_of_its_stamp():
    history: StampedHistory[str] = StampedHistory()
    start = time.monotonic()
    assert history.match(1000, 5, wait_s=0.05) is None
    assert time.monotonic() - start >= 0.05
    later = threading.Timer(0.05, lambda: history.add(1003, "depth"))
    later.start()
    try:
        assert history.match(1000, 5, wait_s=5.0) == ("depth", 1003)
        assert time.monotonic() - start < 2.0  # woken by the add, not the timeout
    finally:
        later.join()


@pytest.mark.parametrize(
    "value", ["", "true", "1.5", "null", "~", "a: b", "it's", " padded", "[x]", "x, y", "#c"]
)
def test_ros_args_quote_a_string_yaml_would_read_as_something_else(value):
    """Before, ``-p base_frame:=`` (the documented "empty: none") was written unquoted and rcl
    refused to parse the override: the node exited with a traceback."""
    import yaml

    (arg,) = ros_args({"camera_frame": value})[2:]
    assert arg.startswith("camera_frame:=")
    assert yaml.safe_load(arg.removeprefix("camera_frame:=")) == value
    assert ros_args({"camera_frame": "camera_optical_frame"})[2] == (
        "camera_frame:=camera_optical_frame"
    )


def test_ros_args_write_values_as_yaml_and_put_the_params_file_first():
    args = ros_args(
        {"auto_keyframe": True, "geometry.depth_range_m": (0.1, 20.0), "top_k": 3},
        {"image": "/camera/image_raw"},
        params_file="config/relocalizer.yaml",
    )
    assert args == [
        "--ros-args",
        "--params-file",
        "config/relocalizer.yaml",
        "-p",
        "auto_keyframe:=true",
        "-p",
        "geometry.depth_range_m:=[0.1, 20.0]",
        "-p",
        "top_k:=3",
        "-r",
        "image:=/camera/image_raw",
    ]


@pytest.mark.parametrize(
    ("what", "error", "said"),
    [
        ("camera_info", "camera_info: K has non-finite values", "K has non-finite values"),
        ("depth image", "depth image 400x300 = 120000 px is above", "400x300 = 120000 px is above"),
        ("image", "unsupported image encoding 'nv21'", "unsupported image encoding 'nv21'"),
        ("image", "imagery", "imagery"),
    ],
)
def test_a_refusal_names_its_input_once(what, error, said):
    from relformer_ros.ros.sensor_inputs import _without_subject

    assert _without_subject(what, error) == said
