"""relformer_localizer's services at once, as a process: concurrent save_anchors to one path
leave one complete anchor file (each response's num_anchors is how many anchors its file
holds, whatever changed meanwhile), and the
throttled, latched ``anchors`` markers end up equal to the anchors after a burst of adds and
removals, for a subscriber that joins late too.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env
from relformer_interfaces.srv import AddAnchor, RemoveAnchor, SaveAnchors

from relformer_ros.localizer.persistence import read_anchor_file
from relformer_ros.ros import conversions

RNG = np.random.default_rng(21)
IMAGES = [RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(4)]
WAIT_S = 60.0


def _pose(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, 0.5, 1.2)
    return pose


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("load")
    store = tmp / "store"
    store.mkdir()
    with module_ros_env(tmp) as env:
        node = NodeProcess({"threads": 1, "anchor_directory": str(store)}, env, tmp / "node.log")
        client = Client()
        try:
            client.wait_for_services(node)
            yield {"node": node, "client": client, "store": store}
        finally:
            client.close()
            node.stop()


def _add_request(k: int) -> AddAnchor.Request:
    req = AddAnchor.Request()
    req.image = conversions.rgb_to_image(IMAGES[k % len(IMAGES)], 0, "camera_optical_frame")
    req.pose = conversions.matrix_to_pose_stamped(_pose(0.3 * k), "map", 0)
    return req


def _call_all(client: Client, calls: list[tuple[str, object]]) -> list:
    """Send every request at once; their responses, in order (bounded wait)."""
    done = [threading.Event() for _ in calls]
    futures = []
    for (name, request), event in zip(calls, done, strict=True):
        future = client.clients[name].call_async(request)
        future.add_done_callback(lambda _, e=event: e.set())
        futures.append(future)
    for (name, _), event in zip(calls, done, strict=True):
        assert event.wait(WAIT_S), f"{name} did not answer within {WAIT_S} s"
    return [f.result() for f in futures]


def test_concurrent_saves_to_one_path_leave_one_complete_file(running):
    client, store = running["client"], running["store"]
    n = client.ping()
    for k in range(3):
        assert client.add_anchor(IMAGES[k], _pose(0.3 * k), "map").success
    save = ("save_anchors", SaveAnchors.Request(path="burst.pt"))
    responses = _call_all(client, [save, save, ("add_anchor", _add_request(3)), save, save])
    assert all(r.success for r in responses), [r.message for r in responses]
    saves = [r for i, r in enumerate(responses) if i != 2]
    counts = {r.message.split()[1] for r in saves}
    assert counts <= {str(n + 3), str(n + 4)}, counts
    # num_anchors is the file's count, not the node's when it answers (before, a save that
    # began before the add answered the count after it)
    assert [r.num_anchors for r in saves] == [int(r.message.split()[1]) for r in saves]
    res, _ = client.call("save_anchors", SaveAnchors.Request(path="burst.pt"))
    assert res.success and res.message.startswith(f"saved {n + 4} anchors"), res.message
    payload = read_anchor_file(store / "burst.pt")  # complete: format and checksum verified
    assert len(payload["anchors"]) == n + 4
    assert sorted(p.name for p in store.iterdir() if p.name.startswith(".")) == []  # no temp


def test_latched_markers_equal_the_anchors_after_a_burst_of_adds_and_removals(running):
    client = running["client"]
    added = _call_all(client, [("add_anchor", _add_request(k)) for k in range(6)])
    assert all(r.success for r in added), [r.message for r in added]
    ids = [r.anchor_id for r in added]
    removals = [("remove_anchor", RemoveAnchor.Request(anchor_id=i)) for i in ids[::2]]
    assert all(r.success for r in _call_all(client, removals))
    n = client.ping()
    present = set(ids[1::2])
    client.wait_until(
        lambda: present <= client.anchor_poses().keys() and len(client.anchor_poses()) == n,
        10.0,
        "the markers of the anchors left",
    )
    assert not set(ids[::2]) & client.anchor_poses().keys()
    late = Client("late_marker_subscriber")  # joins after the burst: the latched array
    try:
        late.wait_until(
            lambda: late.anchor_poses().keys() == client.anchor_poses().keys(),
            10.0,
            "the latched markers",
        )
        for i in present:
            np.testing.assert_allclose(late.anchor_poses()[i], client.anchor_poses()[i])
    finally:
        late.close()
