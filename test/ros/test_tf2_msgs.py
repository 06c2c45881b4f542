"""The locally built tf2_msgs/TFMessage is ROS's: its type hash is Jazzy's, so real tf2
broadcasters and listeners (robot_state_publisher, AMCL, RViz) interoperate with it."""

import time

import rclpy
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

# `ros2 topic info /tf --verbose` on ROS 2 Jazzy (tf2_msgs 0.36), and the type_description_hash
# of /tf in Jazzy's rosbag2 metadata
JAZZY_TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def test_tf_message_type_hash_is_jazzys(ros_env):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("tf2_msgs_hash_check", context=context)
    try:
        node.create_publisher(TFMessage, "/tf", 10)
        deadline = time.monotonic() + 5.0
        infos = []
        while not infos and time.monotonic() < deadline:
            infos = node.get_publishers_info_by_topic("/tf")
            time.sleep(0.05)
        assert infos, "the publisher never showed in the graph"
        assert infos[0].topic_type == "tf2_msgs/msg/TFMessage"
        assert str(infos[0].topic_type_hash) == JAZZY_TF_MESSAGE_HASH
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_tf_message_holds_transforms():
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "map", "odom"
    t.transform.rotation.w = 1.0
    msg = TFMessage(transforms=[t])
    assert msg.get_fields_and_field_types() == {
        "transforms": "sequence<geometry_msgs/TransformStamped>"
    }
    assert msg.transforms[0].child_frame_id == "odom"
