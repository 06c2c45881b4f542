"""relformer_interfaces works over a real ROS graph: a service in another process is called."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from relformer_interfaces.msg import LocalizationInfo
from relformer_interfaces.srv import AddAnchor, LoadAnchors, RemoveAnchor, SaveAnchors

SERVER = Path(__file__).with_name("add_anchor_server.py")


def test_service_definitions_have_the_documented_fields():
    req, res = AddAnchor.Request(), AddAnchor.Response()
    assert type(req.image).__name__ == "Image" and type(req.pose).__name__ == "PoseStamped"
    # the optional depth image: a default (empty) Image means none
    assert type(req.depth).__name__ == "Image" and (req.depth.width, req.depth.height) == (0, 0)
    assert {"success", "message", "anchor_id", "num_anchors"} <= set(
        res.get_fields_and_field_types()
    )
    assert "anchor_id" in RemoveAnchor.Request.get_fields_and_field_types()
    assert SaveAnchors.Request.get_fields_and_field_types() == {"path": "string"}
    # reencode: a file of another model is re-encoded from the images its anchors kept
    want = {"path": "string", "reencode": "boolean"}
    assert LoadAnchors.Request.get_fields_and_field_types() == want
    for srv in (SaveAnchors, LoadAnchors):
        assert {"success", "message", "path", "num_anchors"} <= set(
            srv.Response.get_fields_and_field_types()
        )


def test_the_localization_info_message_has_the_documented_fields():
    assert LocalizationInfo.get_fields_and_field_types() == {
        "header": "std_msgs/Header",
        "localized": "boolean",
        "method": "string",
        "num_inliers": "uint32",
        "num_matches": "uint32",
        "reason": "string",
        "anchor_ids": "sequence<uint32>",
        "similarities": "sequence<float>",
        "inference_ms": "float",
    }


def _call(node, client, request, timeout=10.0):
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    assert future.done(), "service did not answer"
    return future.result()


def _wait_until_answering(node, client, tries=10):
    """``wait_for_service`` can return before DDS discovery has matched the response path (a
    first request then goes unanswered, seen once in CI): resend a request the server rejects
    without counting it until one is answered, so the real calls below start from a known
    state."""
    probe = AddAnchor.Request()
    probe.pose.header.frame_id = "probe (not the map frame)"
    for _ in range(tries):
        future = client.call_async(probe)
        rclpy.spin_until_future_complete(node, future, timeout_sec=2.0)
        if future.done():
            res = future.result()
            assert not res.success and res.num_anchors == 0, res.message
            return
        client.remove_pending_request(future)
    raise AssertionError(f"add_anchor never answered {tries} probes")


def test_add_anchor_service_round_trip_across_processes(ros_env):
    server = subprocess.Popen(
        [sys.executable, str(SERVER)],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    rclpy.init()
    node = rclpy.create_node("add_anchor_test_client")
    try:
        client = node.create_client(AddAnchor, "add_anchor")
        deadline = time.monotonic() + 30.0
        while not client.wait_for_service(timeout_sec=0.5):
            assert server.poll() is None, f"server died:\n{server.stdout.read()}"
            assert time.monotonic() < deadline, "add_anchor service never appeared"
        _wait_until_answering(node, client)

        req = AddAnchor.Request()
        req.image.width, req.image.height, req.image.encoding = 4, 2, "rgb8"
        req.image.step = 12
        req.image.data = bytes(range(24))
        req.pose.header.frame_id = "map"
        req.pose.pose.orientation.w = 1.0
        res = _call(node, client, req)
        assert res.success, res.message
        assert (res.anchor_id, res.num_anchors) == (1, 1)
        assert "4x2" in res.message

        req.pose.header.frame_id = "odom"
        res = _call(node, client, req)
        assert not res.success and "odom" in res.message and res.num_anchors == 1

        req.pose.header.frame_id = "map"
        req.pose.pose.orientation.w = 2.0
        res = _call(node, client, req)
        assert not res.success and "unit quaternion" in res.message

        req.pose.pose.orientation.w = 1.0
        res = _call(node, client, req)
        assert res.success and (res.anchor_id, res.num_anchors) == (2, 2)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        server.stdout.close()
