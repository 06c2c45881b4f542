"""config/relformer.rviz shows what the node publishes, with QoS that matches it."""

import yaml

from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.resources import config_path
from relformer_ros.ros import qos

POLICY = {"Reliable": "RELIABLE", "Best Effort": "BEST_EFFORT"}
DURABILITY = {"Volatile": "VOLATILE", "Transient Local": "TRANSIENT_LOCAL"}


def _displays():
    cfg = yaml.safe_load(config_path("relformer.rviz").read_text())
    manager = cfg["Visualization Manager"]
    return (
        cfg,
        manager,
        {d["Class"].split("/")[-1] + ":" + d["Name"]: d for d in manager["Displays"]},
    )


def test_rviz_layout_shows_the_node_topics_in_the_map_frame_with_matching_qos():
    _, manager, displays = _displays()
    assert manager["Global Options"]["Fixed Frame"] == LocalizerConfig().map_frame
    topics = {d["Topic"]["Value"]: d["Topic"] for d in displays.values() if "Topic" in d}
    assert set(topics) == {
        "/anchors",
        "/pose_with_covariance",
        "/base_pose_with_covariance",
        "/image",
    }
    expected = {
        "/anchors": qos.LATCHED_QOS,
        "/pose_with_covariance": qos.POSE_QOS,
        "/base_pose_with_covariance": qos.BASE_POSE_QOS,
        "/image": qos.SENSOR_QOS,
    }
    for name, profile in expected.items():
        t = topics[name]
        assert POLICY[t["Reliability Policy"]] == profile.reliability.name, name
        assert DURABILITY[t["Durability Policy"]] == profile.durability.name, name
    assert any(k.startswith("TF:") for k in displays)
    tools = {t["Class"]: t for t in manager["Tools"]}
    assert tools["rviz_default_plugins/SetInitialPose"]["Topic"]["Value"] == "/initialpose"
