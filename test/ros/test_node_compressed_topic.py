"""The node's compressed subscription follows the image topic as image_transport names it: with
``-r image:=/camera/image_raw`` it takes ``/camera/image_raw/compressed`` (before, it stayed on
``/image/compressed`` while its log said otherwise, and a camera's compressed frames were never
received); a remap of ``image/compressed`` itself still wins."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env
from sensor_msgs.msg import CompressedImage

from relformer_ros.ros import conversions, qos

RGB = np.random.default_rng(3).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def _jpeg(stamp_ns: int) -> CompressedImage:
    msg = CompressedImage(format="jpeg")
    msg.header.stamp = conversions.ns_to_time(stamp_ns)
    msg.header.frame_id = "camera_optical_frame"
    msg.data = cv2.imencode(".jpg", RGB[:, :, ::-1])[1].tobytes()
    return msg


@pytest.mark.parametrize(
    ("remaps", "topic"),
    [
        ({"image": "/camera/image_raw"}, "/camera/image_raw/compressed"),
        (
            {"image": "/camera/image_raw", "image/compressed": "/cam/jpeg"},
            "/cam/jpeg",
        ),
    ],
    ids=["follows-the-image-topic", "its-own-remap-wins"],
)
def test_compressed_frames_arrive_where_the_log_says(tmp_path, remaps, topic):
    params = {"threads": 1, "use_compressed": True, "max_image_age_s": 0.0}
    with module_ros_env(tmp_path) as env:
        node = NodeProcess(params, env, tmp_path / "node.log", remaps=remaps)
        client = Client("compressed_topic_client")
        try:
            client.wait_for_services(node)
            node.wait_for_log(f"listening on /camera/image_raw and {topic}", timeout=10.0)
            pub = client.node.create_publisher(CompressedImage, topic, qos.SENSOR_QOS)
            client.wait_until(lambda: pub.get_subscription_count() > 0, 10.0, f"a sub on {topic}")
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline:
                pub.publish(_jpeg(time.time_ns()))
                time.sleep(0.2)
                if int(client.diagnostics.get("frames_received", "0")) > 0:
                    break
            assert int(client.diagnostics.get("frames_received", "0")) > 0, node.log()
        finally:
            client.close()
            node.stop()
