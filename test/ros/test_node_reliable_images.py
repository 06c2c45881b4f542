"""``image_reliability: reliable``, the alternative to the Fast DDS large-images profile: the node
as a process receives 640x480 frames (0.9 MB: over the default shared-memory segment, so best
effort loses about half of them, docs/performance.md) from a reliable publisher on Fast DDS's
defaults, and names a best-effort publisher it cannot match in /diagnostics.

At 10 Hz the node converts each frame before the next arrives; faster, its keep-last-1 history
would replace frames that did arrive (measured: 1280x720 at 30 Hz, 213 of 300), which is the
newest-frame policy, not a transport loss."""

import json
import subprocess
import sys
import time

import pytest
from localizer_harness import Client, NodeProcess, module_ros_env

from relformer_ros import fastdds_profile
from relformer_ros.ros import qos
from relformer_ros.ros.image_stream import TOPIC

WIDTH, HEIGHT, FRAMES, RATE_HZ = 640, 480, 40, 10.0


def _publish(env: dict[str, str], reliable: bool, frames: int, match_timeout_s: float) -> dict:
    code = (
        "import dataclasses, json; from relformer_ros.ros.image_stream import publish_images; "
        f"print(json.dumps(dataclasses.asdict(publish_images({WIDTH}, {HEIGHT}, {frames}, "
        f"{RATE_HZ}, match_timeout_s={match_timeout_s}, reliable_qos={reliable}, settle_s=1.0))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_sensor_qos_is_best_effort_or_reliable_keep_last_1():
    assert qos.sensor_qos("best_effort") == qos.SENSOR_QOS
    strict = qos.sensor_qos("reliable")
    assert strict.reliability == qos.ReliabilityPolicy.RELIABLE
    assert (strict.history, strict.depth, strict.durability) == (
        qos.SENSOR_QOS.history,
        1,
        qos.SENSOR_QOS.durability,
    )
    with pytest.raises(ValueError, match="not one of best_effort, reliable"):
        qos.sensor_qos("sometimes")


def test_reliable_inputs_take_full_frames_without_the_profile_and_name_a_best_effort_one(
    tmp_path,
):
    params = {
        "threads": 1,
        "max_image_age_s": 0.0,
        "max_future_s": 0.0,
        "image_reliability": "reliable",
    }
    with module_ros_env(tmp_path) as env:
        plain = {k: v for k, v in env.items() if k not in fastdds_profile.PROFILE_VARS}
        plain.pop("RMW_FASTRTPS_USE_QOS_FROM_XML", None)
        node = NodeProcess(params, plain, tmp_path / "node.log", remaps={"image": TOPIC})
        client = Client()
        try:
            client.wait_for_services(node)
            before = client.wait_for_diagnostics(lambda d: True, timeout=10.0)
            assert before["input_qos"] == "reliable"
            assert TOPIC not in before["qos_problem"]
            sent = _publish(plain, reliable=True, frames=FRAMES, match_timeout_s=10.0)
            assert sent["matched"] and sent["nbytes"] == WIDTH * HEIGHT * 3
            after = client.wait_for_diagnostics(
                lambda d: True, timeout=5.0, newer_than=time.monotonic() + 0.1
            )
            received = int(after["frames_received"]) - int(before["frames_received"])
            gaps = int(after["frames_missing_estimate"]) - int(before["frames_missing_estimate"])
            print(f"reliable, defaults: the node received {received} of {FRAMES} ({gaps} gaps)")
            # best effort on these defaults delivers about half (docs/performance.md); a loaded
            # machine may still lose the very first frames to a match not yet complete on the
            # node's side, never any in the stream (no gaps between the frames received)
            assert received >= 0.9 * FRAMES and gaps <= 1

            # a camera driver's best-effort publisher: DDS refuses the match (it waits for one in
            # vain, time enough for discovery), and the node says so
            unmatched = _publish(plain, reliable=False, frames=5, match_timeout_s=3.0)
            assert not unmatched["matched"]
            refused = client.wait_for_diagnostics(lambda d: TOPIC in d["qos_problem"], timeout=10.0)
            assert "RELIABILITY" in refused["qos_problem"]
            assert int(refused["frames_received"]) == int(after["frames_received"])
            log = node.wait_for_log(f"a publisher on {TOPIC} offers QoS incompatible")
            assert "image_reliability 'reliable'" in log
        finally:
            client.close()
            node.stop()


def test_a_matched_publisher_whose_frames_never_come_is_named_with_the_likely_cause(tmp_path):
    """Large best-effort frames from a publisher without the large-data transport are lost
    whole: the node said only "no image received yet", with nothing to go on."""
    with module_ros_env(tmp_path) as env:
        node = NodeProcess({"threads": 1}, env, tmp_path / "silent.log")
        client = Client()  # it has a best-effort publisher on image, and publishes nothing
        try:
            client.wait_for_services(node)
            client.wait_for_diagnostics(lambda d: True, timeout=15.0)
            client.wait_until(
                lambda: "publisher(s) of /image matched but no frame" in client.diagnostic_message,
                10.0,
                "the silent publisher named",
            )
        finally:
            client.close()
            node.stop()
    assert "no image received yet on /image" in client.diagnostic_message
    assert "Fast DDS large-images profile" in client.diagnostic_message
