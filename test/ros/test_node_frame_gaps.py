"""The node as a process warns on /diagnostics when frames go missing: a 30 Hz stream with
half its stamps skipped at the source (so the count is known, whatever the transport does)."""

import time

import numpy as np
from localizer_harness import Client, NodeProcess, module_ros_env

from relformer_ros.ros import conversions
from relformer_ros.ros.frame_gaps import LARGE_FRAME_BYTES

WIDTH, HEIGHT = 320, 300  # 288 kB: "large" for the warning, small enough for default transports
PERIOD_NS = 33_333_333
STAMPS = 150  # 5 s at 30 Hz


def test_frames_missing_by_their_stamps_warn_and_name_the_profile(tmp_path):
    assert WIDTH * HEIGHT * 3 >= LARGE_FRAME_BYTES
    rng = np.random.default_rng(21)
    kept = [i for i in range(STAMPS) if i == 0 or rng.random() < 0.5]
    rgb = rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    params = {"threads": 1, "max_image_age_s": 0.0, "max_future_s": 0.0}
    with module_ros_env(tmp_path) as env:
        node, client = NodeProcess(params, env, tmp_path / "node.log"), Client()
        try:
            client.wait_for_services(node)
            client.wait_until(
                lambda: client.image_pub.get_subscription_count() > 0, 10.0, "the node's image sub"
            )
            start = time.monotonic()
            for i in kept:  # the source's clock: stamp i at i periods; skipped stamps never sent
                delay = start + i * PERIOD_NS / 1e9 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                client.image_pub.publish(conversions.rgb_to_image(rgb, i * PERIOD_NS, "camera"))
            sent = time.monotonic()
            diag = client.wait_for_diagnostics(lambda d: True, timeout=5.0, newer_than=sent)
            with client._lock:
                during = [m for t, m in client.status_log if start + 2.0 < t < sent]
        finally:
            client.close()
            node.stop()
    skipped = kept[-1] + 1 - len(kept)
    received = int(diag["frames_received"])
    print(f"sent {len(kept)}, skipped {skipped}, received {received}, diag {diag}")
    assert received >= 0.9 * len(kept), "the stream itself lost frames"
    missing = int(diag["frames_missing_estimate"])
    # the node's own losses (if any) are missing frames too
    assert 0.8 * skipped <= missing <= skipped + (len(kept) - received) + 5
    assert diag["frame_bytes"] == str(WIDTH * HEIGHT * 3)
    assert abs(float(diag["frame_period_ms"]) - 33.3) < 3
    assert during and "missing" in during[-1], during
    assert (
        "fastdds_large_images.xml" in during[-1] and "FASTRTPS_DEFAULT_PROFILES_FILE" in during[-1]
    )
