"""relformer_localizer parameters: one declared list, validated at start-up and at run time,
documented in config/relocalizer.yaml and the README; auto-keyframing follows its parameter."""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
import pytest
import yaml
from localizer_harness import Client, NodeProcess, module_ros_env
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from std_srvs.srv import Trigger

from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.ros import conversions
from relformer_ros.ros.parameters import (
    DEFAULTS,
    NODE_THREADS,
    SPECS,
    NodeSettings,
    ParameterError,
    check_change,
    check_value,
)

ROOT = pathlib.Path(__file__).resolve().parents[2]
READ_ONLY = {
    "model_path",
    "threads",
    "precision",
    "inference_precision",
    "symmetric_inference",
    "max_anchors",
    "map_frame",
    "use_compressed",
}


def test_every_parameter_has_a_description_a_valid_default_and_the_right_descriptor():
    assert len({s.name for s in SPECS}) == len(SPECS)
    for spec in SPECS:
        d = spec.descriptor()
        assert len(spec.description) > 20, spec.name
        assert check_value(spec.name, spec.default) is None, spec.name
        assert d.read_only == (spec.name in READ_ONLY), spec.name
        if spec.bounds is not None:
            rng = d.integer_range or d.floating_point_range
            assert (rng[0].from_value, rng[0].to_value) == spec.bounds, spec.name
        if spec.choices:
            assert all(c in d.additional_constraints for c in spec.choices)


@pytest.mark.parametrize(
    ("name", "value", "expected"),
    [
        ("top_k", 0, "top_k: 0 is out of range [1, 64]"),
        ("top_k", "3", "top_k: expected type integer, got '3' (str)"),
        ("min_similarity", 1, "write doubles with a decimal point"),
        ("min_similarity", 1.5, "out of range [-1.0, 1.0]"),
        ("fusion_mode", "median", "'median' is not one of auto, mean, rays"),
        ("precision", "bfloat16", "is not one of float16, float32"),
        ("map_frame", " ", "map_frame: must not be empty"),
        ("model_path", "/no/such/model.pt", "model_path: no such file /no/such/model.pt"),
        ("keyframe_angle_deg", 200.0, "out of range [0.0, 180.0]"),
        ("topk", 3, "unknown parameter 'topk'"),
    ],
)
def test_invalid_values_are_rejected_with_a_clear_message(name, value, expected):
    assert expected in check_value(name, value)


def test_save_on_shutdown_needs_an_anchor_file():
    assert "anchor_file is empty" in check_change({"save_on_shutdown": True}, DEFAULTS)
    assert check_change({"save_on_shutdown": True, "anchor_file": "/tmp/a.pt"}, DEFAULTS) is None
    assert "top_k" in str(ParameterError(["top_k: bad", "x: worse"]))


def test_settings_map_onto_the_localizer_config():
    # the node's defaults are the localizer's, except its thread count (measured under a stream)
    expected = dataclasses.replace(LocalizerConfig(), threads=NODE_THREADS)
    assert NodeSettings.from_values(DEFAULTS).localizer_config() == expected
    assert NODE_THREADS == 1
    values = {
        **DEFAULTS,
        "top_k": 5,
        "min_similarity": 0.25,
        "fusion_mode": "rays",
        "covariance_floor_position_m": 0.1,
        "covariance_floor_rotation_deg": 2.0,
        "max_anchors": 50,
        "precision": "float32",
        "threads": 3,
        "inference_precision": "int8",
        "symmetric_inference": False,
        "map_frame": "world",
        "keyframe_distance_m": 1.0,
        "keyframe_angle_deg": 30.0,
    }
    cfg = NodeSettings.from_values(values).localizer_config()
    assert (cfg.top_k, cfg.min_similarity, cfg.threads, cfg.map_frame) == (5, 0.25, 3, "world")
    assert cfg.inference_precision == "int8" and cfg.symmetric is False
    assert (cfg.feature_dtype, cfg.buffer.capacity) == ("float32", 50)
    assert (cfg.keyframe_distance_m, cfg.keyframe_angle_deg) == (1.0, 30.0)
    assert (cfg.fusion.mode, cfg.fusion.floor_position_m, cfg.fusion.floor_rotation_deg) == (
        "rays",
        0.1,
        2.0,
    )
    assert dataclasses.asdict(NodeSettings.from_values(values)) == values


def test_the_params_file_and_the_readme_document_every_parameter():
    text = (ROOT / "config" / "relocalizer.yaml").read_text()
    params = yaml.safe_load(text)["relformer_localizer"]["ros__parameters"]
    assert params == DEFAULTS
    lines = text.splitlines()
    for spec in SPECS:  # a comment right above each parameter
        i = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{spec.name}:"))
        assert lines[i - 1].strip().startswith("#"), spec.name
    readme = (ROOT / "README.md").read_text()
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
        "fusion_mode": "median",
        "min_similarity": 1,
        "model_path": "/no/such/model.pt",
        "keyframe_distance": 1.0,
        "save_on_shutdown": True,
    }
    node = NodeProcess(params, env, tmp / "invalid.log")
    assert node.wait(timeout=60) == 2
    log = node.log()
    for expected in (
        "invalid parameters (6)",
        "top_k: 0 is out of range [1, 64]",
        "fusion_mode: 'median' is not one of auto, mean, rays",
        "min_similarity: expected type double, got 1",
        "model_path: no such file /no/such/model.pt",
        "unknown parameter 'keyframe_distance'",
        "save_on_shutdown is true but anchor_file is empty",
    ):
        assert expected in log, log


def test_an_unloadable_model_stops_the_node(env_dir):
    env, tmp = env_dir
    (tmp / "garbage.pt").write_bytes(b"not a checkpoint")
    node = NodeProcess({"model_path": str(tmp / "garbage.pt")}, env, tmp / "model.log")
    assert node.wait(timeout=60) == 1
    assert f"cannot load the model {tmp / 'garbage.pt'}" in node.log(), node.log()


@pytest.fixture(scope="module")
def running(env_dir):
    env, tmp = env_dir
    node = NodeProcess({"threads": 1}, env, tmp / "node.log")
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


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"top_k": 0}, "out of range"),
        ({"fusion_mode": "median"}, "'median' is not one of auto, mean, rays"),
        ({"map_frame": "odom"}, "read-only"),
        ({"use_compressed": True}, "read-only"),
        ({"save_on_shutdown": True}, "save_on_shutdown is true but anchor_file is empty"),
        ({"min_similarity": 1}, "Wrong parameter type"),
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
    assert _set(client, top_k=5, fusion_mode="mean").successful
    assert _get(client, "top_k") == 5
    node.wait_for_log("parameters changed: top_k=5", start=start)
    node.wait_for_log("parameters changed: fusion_mode='mean'", start=start)
    assert _set(client, top_k=3, fusion_mode="auto").successful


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


def test_run_time_changes_keep_the_model_calibration_in_the_covariance(running):
    """The node swaps in new localizer settings on every change; the covariance it publishes
    must still use the shipped model's calibrated error, not the parameters' default."""
    from relformer_ros.localizer.fusion import FusionConfig
    from relformer_ros.model.calibration import read_calibration
    from relformer_ros.model.checkpoint import load_checkpoint
    from relformer_ros.models import default_model_path

    node, client = running
    cal = read_calibration(load_checkpoint(default_model_path())[2]["extra"])
    assert cal is not None and cal.position_sigma_m != FusionConfig().model_position_sigma_m
    rgb = np.random.default_rng(11).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    assert client.call("clear_anchors", Trigger.Request())[0].success
    assert client.add_anchor(rgb, np.eye(4), "map").success
    # one candidate (top_k 1): the covariance is the model's error plus the floor, exactly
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
            DEFAULTS["covariance_floor_position_m"],
            np.deg2rad(DEFAULTS["covariance_floor_rotation_deg"]),
        )
        np.testing.assert_allclose(np.diag(cov)[:3], cal.position_sigma_m**2 + floor_p**2)
        np.testing.assert_allclose(
            np.diag(cov)[3:], np.deg2rad(cal.rotation_sigma_deg) ** 2 + floor_r**2
        )
        assert node.alive()
    finally:
        assert _set(client, top_k=3, min_similarity=DEFAULTS["min_similarity"]).successful
        client.call("clear_anchors", Trigger.Request())
