"""relformer_localizer parameters: one declared list, validated at start-up and at run time,
documented in config/relocalizer.yaml and docs/node.md; auto-keyframing follows its parameter."""

from __future__ import annotations

import dataclasses
import pathlib
import re
import time

import numpy as np
import pytest
import yaml
from localizer_harness import Client, NodeProcess, module_ros_env
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.ros import conversions, qos
from relformer_ros.ros.parameters import (
    DEFAULTS,
    NODE_PARALLEL_GEOMETRY,
    NODE_THREADS,
    SPECS,
    SPECS_BY_NAME,
    NodeSettings,
    ParameterError,
    check_change,
    check_combination,
    check_value,
)

ROOT = pathlib.Path(__file__).resolve().parents[2]
GEOMETRY_PREFIX = "geometry."
READ_ONLY = {
    "model_path",
    "threads",
    "gil_switch_interval_ms",
    "feature_dtype",
    "inference_precision",
    "inference_backend",
    "model_cache_dir",
    "symmetric",
    "parallel_geometry",
    "buffer.capacity",
    "map_frame",
    # set by the operator: a service caller must not redirect the trusted anchor file
    "anchor_file",
    "anchor_directory",
    "use_compressed",
    "image_distortion",
    "image_reliability",
    "publish_tf",
    "odom_frame",
    "base_frame",
    "tf_broadcast_rate_hz",
    "depth_topic",
    # anchors are extracted with them
    "geometry.features",
    "geometry.max_keypoints",
    "geometry.working_size",
    # the anchor map is built with them: a change would apply only to the points recomputed
    # later, a map neither setting builds
    "geometry.ratio_test",
    "geometry.covisible_anchors",
    "geometry.covisible_pool",
    "geometry.covisible_max_angle_deg",
    "geometry.max_epipolar_error_px",
    "geometry.max_triangulation_error_px",
    "geometry.min_track_views",
    "geometry.min_triangulation_angle_deg",
    "geometry.depth_range_m",
    "geometry.keypoint_sigma_px",
    "geometry.floor_rotation_deg",  # the anchor points' σ are built with it
    "geometry.depth_sigma_ratio",
}


def test_every_parameter_has_a_description_a_valid_default_and_the_right_descriptor():
    assert len({s.name for s in SPECS}) == len(SPECS)
    for spec in SPECS:
        d = spec.descriptor()
        assert len(spec.description) > 20, spec.name
        assert check_value(spec.name, spec.default) is None, spec.name
        assert d.read_only == (spec.name in READ_ONLY), spec.name
        if isinstance(spec.default, tuple):  # ROS ranges are for scalars: stated in words
            assert f"each in [{spec.bounds[0]}, {spec.bounds[1]}]" in d.additional_constraints
        elif spec.bounds is not None:
            rng = d.integer_range or d.floating_point_range
            assert (rng[0].from_value, rng[0].to_value) == spec.bounds, spec.name
        if spec.choices:
            assert all(c in d.additional_constraints for c in spec.choices)


def test_a_range_the_descriptor_advertises_is_taken_or_its_rule_is_stated():
    """describe_parameters' ranges are inclusive: where the config refuses a value inside one
    (0 of a factor that must be above 0, working_size 2), additional_constraints says the rule.
    Before, covariance_scale advertised [0.0, 1e6] and refused 0.0 with nothing saying so."""
    for spec in SPECS:
        if spec.bounds is None or isinstance(spec.default, bool | tuple):
            continue
        field = spec.name.rsplit(".", 1)[-1]
        kind = type(spec.default)
        lo, hi = spec.bounds
        for value in {kind(lo), kind(hi), kind(lo + (hi - lo) * 1e-4), kind(lo) + kind(1)}:
            if not lo <= value <= hi:
                continue
            problems = check_combination({**DEFAULTS, spec.name: value})
            own = [p for p in problems if field in p]
            assert not own or spec.descriptor().additional_constraints, (spec.name, own)


@pytest.mark.parametrize(
    ("name", "value", "expected"),
    [
        ("top_k", 0, "top_k: 0 is out of range [1, 64]"),
        ("top_k", "3", "top_k: expected type integer, got '3' (str)"),
        ("min_similarity", 1, "write doubles with a decimal point"),
        ("min_similarity", 1.5, "out of range [-1.0, 1.0]"),
        ("fusion.mode", "median", "'median' is not one of auto, mean, rays"),
        ("feature_dtype", "bfloat16", "is not one of float16, float32"),
        ("precision", "float32", "parameter 'precision' is now 'feature_dtype'"),
        ("max_anchors", 10, "parameter 'max_anchors' is now 'buffer.capacity'"),
        ("map_frame", " ", "map_frame: must not be empty"),
        ("camera_frame", "  ", "camera_frame: '  ' is not a TF frame name (no spaces"),
        ("base_frame", "/base_link", "no leading '/', which tf2 refuses"),
        ("odom_frame", "odom frame", "odom_frame: 'odom frame' is not a TF frame name"),
        ("model_path", "/no/such/model.pt", "model_path: no such file /no/such/model.pt"),
        ("keyframe_angle_deg", 200.0, "out of range [0.0, 180.0]"),
        ("topk", 3, "unknown parameter 'topk'"),
        ("geometry.mode", "pnp", "geometry.mode: 'pnp' is not one of hybrid, geometric, relformer"),
        ("geometry.features", "superpoint", "'superpoint' is not one of orb, sift"),
        ("geometry.min_inliers", 3, "geometry.min_inliers: 3 is out of range [6, 100000]"),
        ("geometry.ratio_test", 1.5, "out of range [0.0, 1.0]"),
        ("geometry.depth_range_m", [1, 20], "expected 2 doubles, e.g. [0.1, 20.0]"),
        ("geometry.depth_range_m", [0.1, 2000.0], "2000.0 is out of range [0.0, 1000.0]"),
        ("geometry.depth_range_m", [0.1], "expected 2 doubles"),
        ("geometry.modes", "hybrid", "unknown parameter 'geometry.modes'"),
        ("qos_overrides./pose.publisher.reliability", "best_effort", "takes no QoS overrides"),
        ("depth_topic", "depth image", "depth_topic: 'depth image' is not a valid topic name"),
        ("max_image_pixels", 100, "max_image_pixels: 100 is out of range [256, 1073741824]"),
        ("max_image_pixels", 1e7, "max_image_pixels: expected type integer"),
        ("max_coordinate_m", 0.5, "max_coordinate_m: 0.5 is out of range [1.0, 1000000000.0]"),
    ],
)
def test_invalid_values_are_rejected_with_a_clear_message(name, value, expected):
    assert expected in check_value(name, value)


def test_the_input_limits_default_to_4k_and_100_km():
    # 4K UHD fits with 10 % to spare; the 20000 x 20000 PNG of issue 21 does not
    assert 3840 * 2160 * 1.09 < DEFAULTS["max_image_pixels"] <= 3840 * 2160 * 1.1 < 20000**2
    assert DEFAULTS["max_coordinate_m"] == 1e5
    assert not SPECS_BY_NAME["max_image_pixels"].read_only


def test_every_geometry_setting_is_a_parameter_with_the_configs_default():
    geometry = {s.name for s in SPECS if s.name.startswith(GEOMETRY_PREFIX)}
    fields = {f.name for f in dataclasses.fields(GeometryConfig)}
    assert geometry == {GEOMETRY_PREFIX + f for f in fields}
    for field in fields:
        assert DEFAULTS[GEOMETRY_PREFIX + field] == getattr(GeometryConfig(), field), field


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"geometry.depth_range_m": (5.0, 1.0)}, "depth_range_m"),
        ({"geometry.ransac_min_iterations": 3000}, "ransac_max_iterations"),
        ({"geometry.working_size": 32}, "working_size"),
        ({"geometry.ratio_test": 0.0}, "ratio_test"),
    ],
)
def test_geometry_combinations_the_config_refuses_are_refused(changes, expected):
    """Each value is in its range, but GeometryConfig's own rules refuse it: so does the node
    (before applying it, which would raise)."""
    assert all(check_value(n, v) is None for n, v in changes.items())
    problem = check_change(changes, DEFAULTS)
    assert problem is not None and expected in problem, problem


def test_a_double_array_parameter_round_trips_as_a_tuple():
    spec = SPECS_BY_NAME["geometry.depth_range_m"]
    assert spec.type_name == "double_array"
    assert spec.normalize([0.2, 5.0]) == (0.2, 5.0)
    values = {**DEFAULTS, "geometry.depth_range_m": [0.2, 5.0]}
    settings = NodeSettings.from_values(values)
    assert settings.geometry.depth_range_m == (0.2, 5.0)
    assert settings.values()["geometry.depth_range_m"] == (0.2, 5.0)


def test_save_on_shutdown_needs_an_anchor_file():
    assert "anchor_file is empty" in check_change({"save_on_shutdown": True}, DEFAULTS)
    assert check_change({"save_on_shutdown": True, "anchor_file": "/tmp/a.pt"}, DEFAULTS) is None
    assert "top_k" in str(ParameterError(["top_k: bad", "x: worse"]))


def test_settings_map_onto_the_localizer_config():
    # the node's defaults are the localizer's, except its threads (measured under a stream)
    expected = dataclasses.replace(
        LocalizerConfig(), threads=NODE_THREADS, parallel_geometry=NODE_PARALLEL_GEOMETRY
    )
    assert NodeSettings.from_values(DEFAULTS).localizer_config() == expected
    assert NODE_THREADS == 1 and NODE_PARALLEL_GEOMETRY is False
    values = {
        **DEFAULTS,
        "top_k": 5,
        "min_similarity": 0.25,
        "fusion.mode": "rays",
        "fusion.floor_position_m": 0.1,
        "fusion.floor_rotation_deg": 2.0,
        "buffer.capacity": 50,
        "feature_dtype": "float32",
        "threads": 3,
        "inference_precision": "int8",
        "symmetric": False,
        "parallel_geometry": True,
        "map_frame": "world",
        "keyframe_distance_m": 1.0,
        "keyframe_angle_deg": 30.0,
        "geometry.mode": "geometric",
        "geometry.features": "sift",
        "geometry.max_keypoints": 500,
        "geometry.min_inliers": 30,
        "geometry.depth_range_m": (0.3, 8.0),
        "geometry.ransac_min_iterations": 50,
        "geometry.ransac_max_iterations": 500,
    }
    cfg = NodeSettings.from_values(values).localizer_config()
    assert (cfg.top_k, cfg.min_similarity, cfg.threads, cfg.map_frame) == (5, 0.25, 3, "world")
    assert cfg.inference_precision == "int8" and cfg.symmetric is False
    assert cfg.parallel_geometry is True
    assert (cfg.feature_dtype, cfg.buffer.capacity) == ("float32", 50)
    assert (cfg.keyframe_distance_m, cfg.keyframe_angle_deg) == (1.0, 30.0)
    assert (cfg.fusion.mode, cfg.fusion.floor_position_m, cfg.fusion.floor_rotation_deg) == (
        "rays",
        0.1,
        2.0,
    )
    geo = cfg.geometry
    assert (geo.mode, geo.features, geo.max_keypoints, geo.min_inliers) == (
        "geometric",
        "sift",
        500,
        30,
    )
    assert geo.depth_range_m == (0.3, 8.0)
    assert (geo.ransac_min_iterations, geo.ransac_max_iterations) == (50, 500)
    assert geo.ratio_test == GeometryConfig().ratio_test  # the others at the defaults
    assert NodeSettings.from_values(values).values() == values


def _flatten(params: dict, prefix: str = "") -> dict:
    """Nested params-file keys as ROS names (``geometry: {mode: x}`` -> ``geometry.mode``);
    lists as tuples, as the settings hold double arrays."""
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = tuple(value) if isinstance(value, list) else value
    return out


def test_the_params_file_and_the_readme_document_every_parameter():
    text = (ROOT / "config" / "relocalizer.yaml").read_text()
    params = yaml.safe_load(text)["relformer_localizer"]["ros__parameters"]
    assert _flatten(params) == DEFAULTS
    lines = text.splitlines()
    for spec in SPECS:  # a comment right above each parameter
        key = spec.name.rpartition(".")[2]
        i = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{key}:"))
        assert lines[i - 1].strip().startswith("#"), spec.name
    readme = (ROOT / "docs" / "node.md").read_text()
    for spec in SPECS:
        assert f"| `{spec.name}` |" in readme, spec.name


@pytest.fixture(scope="module")
def env_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("params")
    with module_ros_env(tmp) as env:
        yield env, tmp


def test_invalid_values_at_start_up_stop_the_node_with_every_problem_listed(env_dir):
    env, tmp = env_dir
    params = {
        "top_k": 0,
        "fusion.mode": "median",
        "min_similarity": 1,
        "model_path": "/no/such/model.pt",
        "keyframe_distance": 1.0,
        "save_on_shutdown": True,
        "geometry.mode": "pnp",
        "symmetric_inference": False,  # renamed: the refusal names the new name
    }
    node = NodeProcess(params, env, tmp / "invalid.log")
    assert node.wait(timeout=60) == 2
    log = node.log()
    for expected in (
        "invalid parameters (8)",
        "parameter 'symmetric_inference' is now 'symmetric'",
        "geometry.mode: 'pnp' is not one of hybrid, geometric, relformer",
        "top_k: 0 is out of range [1, 64]",
        "fusion.mode: 'median' is not one of auto, mean, rays",
        "min_similarity: expected type double, got 1",
        "model_path: no such file /no/such/model.pt",
        "unknown parameter 'keyframe_distance'",
        "save_on_shutdown is true but anchor_file is empty",
    ):
        assert expected in log, log


def test_a_geometry_combination_the_config_refuses_stops_the_node(env_dir):
    env, tmp = env_dir
    params = {"geometry.depth_range_m": [5.0, 1.0]}  # a double array on the command line
    node = NodeProcess(params, env, tmp / "depth_range.log")
    assert node.wait(timeout=60) == 2
    assert "geometry: depth_range_m = (5.0, 1.0) must be [near, far] with 0 <= near < far" in (
        node.log()
    ), node.log()


def test_frame_parameters_naming_one_frame_twice_stop_the_node(env_dir):
    """odom_frame = map_frame (nav2's global_frame and odom_frame_id mixed up): map -> odom
    could never be published, and the node started as if all were well."""
    env, tmp = env_dir
    node = NodeProcess({"odom_frame": "map", "base_frame": "odom"}, env, tmp / "frames.log")
    assert node.wait(timeout=60) == 2
    log = node.log()
    assert "invalid parameters (1)" in log, log
    assert "map_frame and odom_frame are both 'map': map -> odom -> base -> camera are " in log


def test_an_unloadable_model_stops_the_node(env_dir):
    env, tmp = env_dir
    (tmp / "garbage.pt").write_bytes(b"not a checkpoint")
    node = NodeProcess({"model_path": str(tmp / "garbage.pt")}, env, tmp / "model.log")
    assert node.wait(timeout=60) == 1
    assert f"cannot load the model {tmp / 'garbage.pt'}" in node.log(), node.log()


PARAMS_FILE = ROOT / "config" / "relocalizer.yaml"
# an empty string too: rcl must read it as one (the command line quotes it)
OVERRIDES = {"threads": 1, "depth_topic": "depth", "camera_frame": ""}


@pytest.fixture(scope="module")
def running(env_dir):
    """The node started from the shipped params file (nested geometry: names, a double array)
    with ``OVERRIDES``."""
    env, tmp = env_dir
    node = NodeProcess(OVERRIDES, env, tmp / "node.log", params_file=PARAMS_FILE)
    client = Client()
    try:
        client.wait_for_services(node)
        setter = client.node.create_client(SetParameters, "/relformer_localizer/set_parameters")
        getter = client.node.create_client(GetParameters, "/relformer_localizer/get_parameters")
        client.clients.update(set_parameters=setter, get_parameters=getter)
        assert setter.wait_for_service(timeout_sec=10) and getter.wait_for_service(timeout_sec=10)
        yield node, client
    finally:
        client.close()
        node.stop()


def _set(client, **values):
    req = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    )
    res, _ = client.call("set_parameters", req)
    return res.results[0]


def _get(client, name):
    res, _ = client.call("get_parameters", GetParameters.Request(names=[name]))
    return parameter_value_to_python(res.values[0])


def test_every_parameter_is_declared_with_the_params_files_value(running):
    node, client = running
    names = [s.name for s in SPECS]
    res, _ = client.call("get_parameters", GetParameters.Request(names=names))
    got = {
        n: SPECS_BY_NAME[n].normalize(parameter_value_to_python(v))
        for n, v in zip(names, res.values, strict=True)
    }
    assert got == {**DEFAULTS, **OVERRIDES}
    assert "geometry.mode hybrid (orb features)" in node.log()


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"top_k": 0}, "out of range"),
        ({"fusion.mode": "median"}, "'median' is not one of auto, mean, rays"),
        ({"map_frame": "odom"}, "read-only"),
        ({"use_compressed": True}, "read-only"),
        ({"save_on_shutdown": True}, "save_on_shutdown is true but anchor_file is empty"),
        ({"lost_error_s": 2.0}, "lost_error_s (2.0) is below lost_timeout_s (5.0)"),
        ({"camera_frame": "odom"}, "odom_frame and camera_frame are both 'odom'"),
        ({"min_similarity": 1}, "Wrong parameter type"),
        ({"geometry.mode": "pnp"}, "geometry.mode: 'pnp' is not one of hybrid, geometric"),
        ({"geometry.features": "sift"}, "read-only"),
        ({"geometry.working_size": 320}, "read-only"),
        ({"depth_topic": "other"}, "read-only"),
        ({"geometry.min_inliers": 2}, "out of range"),  # rclpy checks the range first
        ({"geometry.depth_range_m": [0.2, 8.0]}, "read-only"),  # the map is built with it
        ({"geometry.min_track_views": 3}, "read-only"),
        # the field changed is named, with the rule it breaks (before: the other one, no rule)
        (
            {"geometry.ransac_min_iterations": 5000},
            "ransac_min_iterations = 5000 must be >= 1 and <= ransac_max_iterations (2000)",
        ),
    ],
)
def test_run_time_changes_are_validated(running, values, expected):
    node, client = running
    result = _set(client, **values)
    assert not result.successful and expected in result.reason, result.reason
    assert node.alive()


def test_a_valid_run_time_change_is_applied(running):
    node, client = running
    start = len(node.log())
    assert _set(client, **{"top_k": 5, "fusion.mode": "mean"}).successful
    assert _get(client, "top_k") == 5
    node.wait_for_log("parameters changed: top_k=5", start=start)
    node.wait_for_log("parameters changed: fusion.mode='mean'", start=start)
    assert _set(client, **{"top_k": 3, "fusion.mode": "mean"}).successful


def test_valid_geometry_changes_are_applied(running):
    node, client = running
    start = len(node.log())
    assert _get(client, "geometry.mode") == "hybrid"
    changes = {"geometry.mode": "relformer", "geometry.min_inliers": 25}
    try:
        for name, value in changes.items():
            assert _set(client, **{name: value}).successful, name
            assert _get(client, name) == value
        node.wait_for_log("parameters changed: geometry.mode='relformer'", start=start)
        node.wait_for_log("parameters changed: geometry.min_inliers=25", start=start)
        assert node.alive()
    finally:
        defaults = {n: DEFAULTS[n] for n in changes}
        for name, value in defaults.items():
            value = list(value) if isinstance(value, tuple) else value
            assert _set(client, **{name: value}).successful, name


def test_auto_keyframe_adds_anchors_from_anchor_pose_when_the_camera_moved(running):
    node, client = running
    rng = np.random.default_rng(3)
    assert client.ping() == 0
    assert _set(client, auto_keyframe=True).successful

    def feed(x: float, count: int, seconds: float = 5.0) -> bool:
        """Send (anchor_pose, image) pairs at x until the anchor count is ``count``."""
        pose = np.eye(4)
        pose[0, 3] = x
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            stamp = time.time_ns()
            client.anchor_pose_pub.publish(conversions.matrix_to_pose_stamped(pose, "map", stamp))
            time.sleep(0.05)  # the pose before its image, as a slower pose source would not
            rgb = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
            client.image_pub.publish(conversions.rgb_to_image(rgb, stamp, "cam"))
            time.sleep(0.15)
            if client.ping() == count:
                return True
        return False

    try:
        assert feed(0.0, 1), node.log()  # no anchor yet: the first frame becomes one
        assert not feed(0.1, 2, seconds=1.0)  # 0.1 m < keyframe_distance_m (0.5): no new anchor
        assert client.ping() == 1
        assert feed(2.0, 2), node.log()
        assert "keyframe: anchor 2 added" in node.log()
        shown = client.wait_for_markers(2)
        assert shown[2][0, 3] == pytest.approx(2.0)
    finally:
        assert _set(client, auto_keyframe=False).successful


def test_auto_keyframe_takes_the_depth_image_of_the_frames_stamp(running):
    """depth_topic: the keyframe added from an (anchor_pose, image) pair carries the depth
    image with the same stamp: its keypoints get points (half of the view has readings)."""
    node, client = running
    depth_pub = client.node.create_publisher(Image, "depth", qos.SENSOR_QOS)
    rng = np.random.default_rng(5)
    metres = np.full((120, 160), 2.5)
    metres[:, :80] = 0.0

    def receiving(d: dict[str, str]) -> bool:
        depth_pub.publish(conversions.metres_to_depth(metres, 1, "cam", "16UC1"))
        return not d["depth"].startswith("/depth: 0 images")

    def idle(d: dict[str, str]) -> bool:
        """No frame of an earlier test is still in the node (it would make the keyframe)."""
        n = {k: int(d[f"frames_{k}"]) for k in ("received", "dropped", "rejected")}
        done = int(d["frames_localized"]) + int(d["frames_not_localized"])
        return n["received"] == n["dropped"] + n["rejected"] + done

    try:
        # the new publisher first matches the node's subscription (best effort: a depth image
        # sent before would be lost, and its frame made a keyframe without depth)
        client.wait_for_diagnostics(receiving, newer_than=time.monotonic())
        client.wait_for_diagnostics(idle, newer_than=time.monotonic())
        assert client.call("clear_anchors", Trigger.Request())[0].success
        assert _set(client, auto_keyframe=True).successful
        start = len(node.log())
        deadline = time.monotonic() + 10.0
        while client.ping() == 0 and time.monotonic() < deadline:
            stamp = time.time_ns()
            client.anchor_pose_pub.publish(
                conversions.matrix_to_pose_stamped(np.eye(4), "map", stamp)
            )
            for _ in range(2):  # best effort: twice (the node keeps one per stamp)
                depth_pub.publish(conversions.metres_to_depth(metres, stamp, "cam", "16UC1"))
            time.sleep(0.05)
            rgb = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
            client.image_pub.publish(conversions.rgb_to_image(rgb, stamp, "cam"))
            time.sleep(0.2)
        log = node.wait_for_log("keyframe: anchor", start=start)
        found = re.search(
            r"keyframe: anchor \d+ added \(1 anchors; depth (\d+)/(\d+) keypoints with a depth "
            r"point from /depth at \d+ \(160x120 16UC1\)\)",
            log,
        )
        assert found, log
        with_depth, keypoints = int(found.group(1)), int(found.group(2))
        assert keypoints >= 20 and 0.3 * keypoints < with_depth < 0.7 * keypoints, log
        diag = client.wait_for_diagnostics(
            lambda d: "1 keyframes with depth" in d["depth"], newer_than=time.monotonic()
        )
        assert diag["depth"].startswith("/depth: ") and "images received" in diag["depth"]
    finally:
        assert _set(client, auto_keyframe=False).successful
        client.call("clear_anchors", Trigger.Request())
        client.node.destroy_publisher(depth_pub)


def test_auto_keyframe_takes_a_frame_whose_pose_comes_after_it(running):
    """A bag writes each frame's pose after its image, and SLAM publishes a pose after it has
    seen the image: the frame is processed before its anchor_pose arrives. Before, no keyframe
    was made that way (a probe's real-image bags: 0 of 4 and 0 of 10), or one with the previous
    frame's pose, within time_tolerance_s (50 ms) of a 30 Hz frame."""
    from std_srvs.srv import Trigger

    node, client = running
    client.call("clear_anchors", Trigger.Request())
    assert client.ping() == 0
    assert _set(client, auto_keyframe=True).successful
    rng = np.random.default_rng(5)

    def pose_at(x: float, stamp: int) -> None:
        pose = np.eye(4)
        pose[0, 3] = x
        client.anchor_pose_pub.publish(conversions.matrix_to_pose_stamped(pose, "map", stamp))

    try:
        stamp = time.time_ns()
        pose_at(-3.0, stamp - 33_000_000)  # the previous frame's pose, 33 ms before
        time.sleep(0.2)
        rgb = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
        client.image_pub.publish(conversions.rgb_to_image(rgb, stamp, "cam"))
        client.wait_until(lambda: stamp in client.infos, 10.0, "the frame processed")
        start = len(node.log())
        pose_at(0.0, stamp)  # its own pose, after it
        deadline = time.monotonic() + 10.0
        while "keyframe: anchor" not in node.log()[start:]:  # frames without a pose of their own
            assert time.monotonic() < deadline, node.log()[start:]
            later = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
            client.image_pub.publish(conversions.rgb_to_image(later, time.time_ns(), "cam"))
            time.sleep(0.3)
        shown = client.wait_for_markers(1)
        assert [pose[0, 3] for pose in shown.values()] == [pytest.approx(0.0)]
    finally:
        assert _set(client, auto_keyframe=False).successful


def test_run_time_changes_keep_the_model_calibration_in_the_covariance(running):
    """The node swaps in new localizer settings on every change; the covariance it publishes
    must still use the shipped model's calibrated error, not the parameters' default."""
    from relformer_ros.localizer.fusion import FusionConfig, similarity_factor
    from relformer_ros.localizer.geometric.config import GeometryConfig
    from relformer_ros.model.calibration import read_calibration
    from relformer_ros.model.checkpoint import load_checkpoint
    from relformer_ros.weights import default_model_path

    node, client = running
    cal = read_calibration(load_checkpoint(default_model_path())[2]["extra"])
    assert cal is not None and cal.position_sigma_m != FusionConfig().model_position_sigma_m
    rgb = np.random.default_rng(11).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    assert client.call("clear_anchors", Trigger.Request())[0].success
    assert client.add_anchor(rgb, np.eye(4), "map").success
    # one candidate (top_k 1): the covariance is the model's error (times the similarity factor)
    # plus the floor, exactly, times the fallback scale (the geometric stage cannot verify here)
    assert _set(client, top_k=1, min_similarity=0.5).successful
    try:
        stamp = time.time_ns()
        client.image_pub.publish(conversions.rgb_to_image(rgb, stamp, "cam"))

        def published() -> list:
            stamps = [conversions.time_to_ns(m.header.stamp) for m in client.poses_cov]
            return [m for m, s in zip(client.poses_cov, stamps, strict=True) if s == stamp]

        client.wait_until(lambda: bool(published()), 10.0, "the frame's pose with covariance")
        cov = np.asarray(published()[0].pose.covariance).reshape(6, 6)
        floor_p, floor_r = (
            DEFAULTS["fusion.floor_position_m"],
            np.deg2rad(DEFAULTS["fusion.floor_rotation_deg"]),
        )
        client.wait_until(lambda: stamp in client.infos, 2.0, "the frame's info")
        info = client.infos[stamp]
        assert info.method == "relformer", info.reason
        f = similarity_factor(np.asarray(info.similarities, np.float64), FusionConfig())
        k = GeometryConfig().fallback_covariance_scale
        np.testing.assert_allclose(
            np.diag(cov)[:3], k * ((f * cal.position_sigma_m) ** 2 + floor_p**2), rtol=1e-5
        )
        np.testing.assert_allclose(
            np.diag(cov)[3:],
            k * (np.deg2rad(f * cal.rotation_sigma_deg) ** 2 + floor_r**2),
            rtol=1e-5,
        )
        assert node.alive()
    finally:
        assert _set(client, top_k=3, min_similarity=DEFAULTS["min_similarity"]).successful
        client.call("clear_anchors", Trigger.Request())


def test_wildcard_sections_tell_another_nodes_parameters_from_this_nodes_typos(tmp_path):
    from relformer_ros.ros.params_files import wildcard_only_names

    shared = tmp_path / "bringup.yaml"
    shared.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: false\n    global_frame: map\n"
        "    robot_base_frame: base_link\n    top_k: 3\n    topk: 4\n"
        "robot1:\n  loc:\n    ros__parameters:\n      robot_base_frame: base\n"
        "/**/other:\n  ros__parameters:\n    laser: {max_range: 10.0}\n"
        "/**/loc:\n  ros__parameters:\n    topk: 5\n"  # names this node: its typo stays one
    )
    args = ["--ros-args", "--params-file", str(shared), "-p", "loc:global_frame:=m"]
    assert wildcard_only_names(["x", *args, "--"], "/robot1/loc") == {"use_sim_time", "top_k"}
    assert wildcard_only_names(["x", *args], "/loc") == {
        "use_sim_time",
        "top_k",
        "robot_base_frame",
    }
    other_node = ["x", "--ros-args", "--params-file", str(shared), "-p", "amcl:top_k:=2"]
    assert "top_k" in wildcard_only_names(other_node, "/loc")  # -p for another node: not ours
    # a second --ros-args before a -- goes on with the same block, as rcl reads it
    two = ["x", "--ros-args", "--params-file", str(shared), "--ros-args", "-p", "top_k:=1"]
    assert "top_k" not in wildcard_only_names(two, "/loc")
    assert wildcard_only_names(["x", "--params-file", str(shared)], "/loc") == set()  # not ROS
    missing = ["x", "--ros-args", "--params-file", str(tmp_path / "gone.yaml")]
    assert wildcard_only_names(missing, "/loc") == set()
    # launch_ros writes a Node's dict parameters as a file of one /** section: this node's
    launch = tmp_path / "launch_params.yaml"
    launch.write_text("/**:\n  ros__parameters:\n    topk: 3\n")
    assert wildcard_only_names(["x", "--ros-args", "--params-file", str(launch)], "/loc") == set()


def test_a_shared_params_files_wildcard_section_does_not_stop_the_node(env_dir):
    """Before: ``/**: {global_frame: map}`` (a bringup's common section, meant for nav2's
    nodes) stopped the node: "unknown parameter 'global_frame' (a typo?)", exit 2. A typo in
    this node's own section still does."""
    env, tmp = env_dir
    shared = tmp / "bringup.yaml"
    shared.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: false\n    global_frame: map\n"
        "relformer_localizer:\n  ros__parameters:\n    topk: 3\n    threads: 1\n"
    )
    node = NodeProcess({}, env, tmp / "typo.log", params_file=shared)
    assert node.wait(timeout=60) == 2
    assert "unknown parameter 'topk'" in node.log()
    assert "invalid parameters (1)" in node.log()

    shared.write_text(shared.read_text().replace("topk", "top_k"))
    node = NodeProcess({}, env, tmp / "shared.log", params_file=shared)
    try:
        log = node.wait_for_log("active:", timeout=90.0)
    finally:
        node.stop()
    assert "ignoring global_frame from a wildcard section of the params file" in log
