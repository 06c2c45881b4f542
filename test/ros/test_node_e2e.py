"""relformer_localizer end to end: the node as a process, anchors via its service, a query pass.

One node process serves the whole module (starting one costs seconds). A tiny synthetic scene
is rendered: one hand-held sequence whose even frames are the mapping pass (added with
add_anchor) and odd frames the query pass, so every query lies between known anchors. The
shipped model is interim (it does not beat the nearest anchor yet, docs/results.md), so the
error bounds are generous; the numbers are printed next to the nearest-anchor baseline.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env
from relformer_interfaces.srv import RemoveAnchor

from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene
from relformer_ros.data.synthetic.scene import SceneConfig
from relformer_ros.data.synthetic.trajectory import TrajectoryConfig
from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.localizer.persistence import read_anchor_file
from relformer_ros.ros import conversions

MAP = "test_map"
FRAMES = 48
STREAM_S = 3.0
PERIOD_S = 1 / 30
SERVICE_BOUND_S = 0.1
AGE_BOUND_S = 1.0


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(images, world_from_cam poses, intrinsics) of one 160x120 sequence at 10 Hz."""
    cfg = RenderConfig(
        width=160,
        height=120,
        num_sequences=1,
        frames_per_sequence=FRAMES,
        test_sequences=0,
        write_depth=False,
        scene=SceneConfig(texture_size=128),
        trajectory=TrajectoryConfig(fps=10.0),
    )
    out = render_scene(cfg, tmp_path_factory.mktemp("scene") / "synth", seed=2101)
    frames = read_seven_scenes(out, "all")
    return (
        [read_rgb(f.image_path) for f in frames],
        [f.world_from_cam for f in frames],
        (frames[0].intrinsics),
    )


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("node")
    params = {
        "threads": 1,
        "map_frame": MAP,
        "anchor_file": str(tmp / "anchors.pt"),
        "save_on_shutdown": True,
    }
    with module_ros_env(tmp) as env:
        node = NodeProcess(params, env, tmp / "node.log")
        client = Client()
        try:
            client.wait_for_services(node)
            yield node, client, tmp / "anchors.pt"
        finally:
            client.close()
            node.stop()


@pytest.fixture(scope="module")
def mapped(running, scene):
    """The mapping pass added through add_anchor; (responses, seconds per call)."""
    _, client, _ = running
    images, poses, intr = scene
    # camera_info first, as from a camera driver: anchors then share the query frames' camera
    for _ in range(50):
        client.info_pub.publish(conversions.intrinsics_to_camera_info(intr, 1, "cam"))
        if client.diagnostics.get("intrinsics", "").startswith("160x120"):
            break
        time.sleep(0.1)
    responses, seconds = [], []
    for i in range(0, FRAMES, 2):
        t0 = time.perf_counter()
        responses.append(client.add_anchor(images[i], poses[i], MAP, stamp_ns=1000 + i))
        seconds.append(time.perf_counter() - t0)
    return responses, seconds


def test_add_anchor_builds_the_map_from_the_mapping_pass(running, scene, mapped):
    _, client, _ = running
    responses, seconds = mapped
    n = FRAMES // 2
    assert all(r.success for r in responses), [r.message for r in responses if not r.success]
    assert [r.anchor_id for r in responses] == list(range(1, n + 1))
    assert [r.num_anchors for r in responses] == list(range(1, n + 1))
    assert "intrinsics 160x120" in responses[0].message, responses[0].message
    print(f"\nadd_anchor: median {np.median(seconds) * 1e3:.0f} ms per call")
    shown = client.wait_for_markers(n)
    assert sorted(shown) == list(range(1, n + 1))
    for anchor_id, pose in shown.items():
        np.testing.assert_allclose(pose, scene[1][2 * (anchor_id - 1)], atol=1e-6)


def _publish_and_wait(client, image, intr, timeout=3.0):
    stamp = time.time_ns()
    client.publish_frame(image, stamp, intr)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if stamp in client.pose_stamps():
            return stamp
        time.sleep(0.005)
    return stamp


def test_query_pass_is_localized_in_the_map_frame_at_the_input_stamps(running, scene, mapped):
    _, client, _ = running
    images, poses, intr = scene
    sent = {}
    for i in range(1, FRAMES, 2):
        sent[_publish_and_wait(client, images[i], intr)] = i
    time.sleep(0.2)
    with client._lock:
        got = [m for _, m in client.poses if conversions.time_to_ns(m.header.stamp) in sent]
        got_cov = list(client.poses_cov)
    share = len(got) / len(sent)
    assert share >= 0.8, f"only {len(got)}/{len(sent)} query frames localized"
    assert all(m.header.frame_id == MAP for m in got)
    assert all(m.header.frame_id == MAP for m in got_cov)
    stamps = [conversions.time_to_ns(m.header.stamp) for m in got]
    assert set(stamps) <= set(sent) and len(set(stamps)) == len(stamps)
    cov_stamps = {conversions.time_to_ns(m.header.stamp) for m in got_cov}
    assert set(stamps) <= cov_stamps
    for m in got_cov:
        cov = np.asarray(m.pose.covariance).reshape(6, 6)
        assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)

    anchors = np.stack(poses[0::2])
    pos_err, rot_err, base_pos, base_rot = [], [], [], []
    for m in got:
        gt = poses[sent[conversions.time_to_ns(m.header.stamp)]]
        est, _, _ = conversions.pose_stamped_to_matrix(m, expected_frame=MAP)
        pos_err.append(np.linalg.norm(est[:3, 3] - gt[:3, 3]))
        rot_err.append(float(rotation_error_deg(est[:3, :3], gt[:3, :3])))
        nearest = anchors[np.argmin(np.linalg.norm(anchors[:, :3, 3] - gt[:3, 3], axis=1))]
        base_pos.append(np.linalg.norm(nearest[:3, 3] - gt[:3, 3]))
        base_rot.append(float(rotation_error_deg(nearest[:3, :3], gt[:3, :3])))
    print(
        f"\nlocalized {len(got)}/{len(sent)}; median position {np.median(pos_err):.3f} m, "
        f"rotation {np.median(rot_err):.2f} deg; nearest anchor (oracle) "
        f"{np.median(base_pos):.3f} m, {np.median(base_rot):.2f} deg"
    )
    assert np.median(rot_err) < 30.0
    assert np.median(pos_err) < 1.5


def test_a_30hz_stream_never_queues_and_services_answer_within_100ms(running, scene, mapped):
    node, client, _ = running
    images, _, intr = scene
    queries = images[1::2]
    published: dict[int, float] = {}
    rtts: list[float] = []
    streaming = threading.Event()
    streaming.set()

    def call_services():
        while streaming.is_set():
            res, rtt = client.call("remove_anchor", RemoveAnchor.Request(anchor_id=0))
            assert not res.success
            rtts.append(rtt)
            time.sleep(0.05)

    caller = threading.Thread(target=call_services)
    start = time.monotonic()
    caller.start()
    try:
        k = 0
        while time.monotonic() - start < STREAM_S:
            stamp = time.time_ns()
            client.publish_frame(queries[k % len(queries)], stamp, intr)
            published[stamp] = time.monotonic()
            k += 1
            time.sleep(max(0.0, start + k * PERIOD_S - time.monotonic()))
    finally:
        streaming.clear()
        caller.join()
    diag = client.wait_for_diagnostics(lambda d: float(d["input_rate_hz"] or 0) > 10)
    time.sleep(AGE_BOUND_S)

    with client._lock:
        answers = [
            (conversions.time_to_ns(m.header.stamp), t)
            for t, m in client.poses
            if conversions.time_to_ns(m.header.stamp) in published
        ]
    ages = np.array([t - published[s] for s, t in answers])
    stamps = [s for s, _ in answers]
    print(
        f"\n30 Hz stream: {len(published)} frames published, {len(answers)} poses; age median "
        f"{np.median(ages) * 1e3:.0f} ms, max {ages.max() * 1e3:.0f} ms; service round trip "
        f"median {np.median(rtts) * 1e3:.1f} ms, max {max(rtts) * 1e3:.1f} ms over {len(rtts)} "
        f"calls; node diagnostics {diag}"
    )
    assert len(published) >= 0.8 * STREAM_S * 30
    assert len(answers) >= 0.2 * len(published) / 3, "the node hardly localized the stream"
    assert stamps == sorted(stamps), "a pose of an older frame followed a newer one"
    # queueing would make the age grow through the stream; a one-slot mailbox keeps it flat
    assert ages.max() < AGE_BOUND_S, ages
    third = max(1, len(ages) // 3)
    assert np.median(ages[-third:]) < np.median(ages[:third]) + 0.25, ages
    if len(answers) < 0.9 * len(published):
        assert int(diag["frames_dropped"]) > 0, diag
    assert float(diag["latency_ms_median"]) < AGE_BOUND_S * 1e3
    assert len(rtts) >= 10 and max(rtts) < SERVICE_BOUND_S, sorted(rtts)[-5:]
    assert node.alive()


def test_diagnostics_report_the_state(running, mapped):
    _, client, _ = running
    diag = client.wait_for_diagnostics(lambda d: d["anchors"] == str(FRAMES // 2))
    for key in ("localized", "input_rate_hz", "output_rate_hz", "latency_ms_median"):
        assert key in diag
    assert int(diag["frames_received"]) >= int(diag["frames_localized"]) > 0
    assert int(diag["frames_rejected"]) == 0, diag["last_input_error"]


def test_sigterm_shuts_down_cleanly_and_saves_the_anchors(running, mapped):
    node, client, path = running
    client.close()
    assert node.stop(signal.SIGTERM) == 0, node.log()
    payload = read_anchor_file(path)
    assert [a["id"] for a in payload["anchors"]] == list(range(1, FRAMES // 2 + 1))
    assert f"saved {FRAMES // 2} anchors to {path}" in node.log()
