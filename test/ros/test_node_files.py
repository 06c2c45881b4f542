"""relformer_localizer and its files, as a process over its services: requests reach only regular
files inside anchor_directory (every escape refused, nothing outside touched); a crafted anchor
file changes nothing; stale temp files of killed saves are removed at start and before a save;
save_on_shutdown checks that anchor_file is writable at start (exit 2) and when set at run time
(refused), a failed shutdown save exits 1, SIGHUP saves like SIGTERM, and a service call running
at the signal is answered and its change saved. A bad anchor_file at start is one error line,
exit 2.

One node serves most of the module; the start-up cases start their own.
"""

from __future__ import annotations

import math
import os
import signal
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from localizer_harness import Client, NodeProcess, module_ros_env
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from relformer_interfaces.srv import AddAnchor, LoadAnchors, RemoveAnchor, SaveAnchors

from relformer_ros.localizer import persistence
from relformer_ros.localizer.persistence import read_anchor_file
from relformer_ros.ros import conversions

RNG = np.random.default_rng(11)
IMAGES = [RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(3)]


def _pose(x: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, 0.5, 1.2)
    return pose


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=30)
    return child.pid


@pytest.fixture(scope="module")
def env_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("files")
    with module_ros_env(tmp) as env:
        yield env, tmp


@pytest.fixture(scope="module")
def dirs(env_dir):
    """(store, outside): the anchor_directory and a folder beside it with a victim file."""
    tmp = env_dir[1]
    store, outside = tmp / "store", tmp / "outside"
    store.mkdir()
    outside.mkdir()
    victim = outside / "victim.pt"
    victim.write_bytes(b"SECRET victim data")
    victim.chmod(0o644)
    return store, outside


def _params(store, **more):
    return {
        "threads": 1,
        "anchor_file": str(store / "anchors.pt"),
        "anchor_directory": str(store),
        "save_on_shutdown": True,
        **more,
    }


@pytest.fixture(scope="module")
def running(env_dir, dirs):
    """The module's node (two anchors), started with killed saves' temp files in its store;
    {"node", "client", "stale": those files, "next_id": the id the next anchor gets}."""
    env, tmp = env_dir
    store, _ = dirs
    stale = store / f".anchors.pt.{_dead_pid()}.abcd1234.tmp"
    stale.write_bytes(b"partial")
    other = store / f".other.pt.{_dead_pid()}.abcd1234.tmp"  # a request's save, killed
    other.write_bytes(b"partial")
    node = NodeProcess(_params(store), env, tmp / "node.log")
    client = Client()
    try:
        client.wait_for_services(node)
        for i in range(2):
            assert client.add_anchor(IMAGES[i], _pose(float(i)), "map").success
        client.wait_for_markers(2)
        yield {"node": node, "client": client, "stale": [stale, other], "next_id": 3}
    finally:
        client.close()
        node.stop()


def test_killed_saves_temp_files_are_removed_at_start(running):
    """Beside anchor_file and anywhere in anchor_directory."""
    for stale in running["stale"]:
        assert not stale.exists()
        assert f"removed {stale.name}, left by a save that was killed" in running["node"].log()


def _outside_untouched(outside):
    victim = outside / "victim.pt"
    assert victim.read_bytes() == b"SECRET victim data"
    assert stat.S_IMODE(victim.stat().st_mode) == 0o644
    assert sorted(p.name for p in outside.iterdir()) == ["victim.pt"]


# (request path given the store and the outside folder, expected text of the refusal: one of
# the "|"-separated texts)
ESCAPES = [
    pytest.param(lambda s, o: "link.pt", "outside the anchor directory", id="symlink"),
    pytest.param(lambda s, o: "door/victim.pt", "outside the anchor directory", id="symlink dir"),
    pytest.param(lambda s, o: "../outside/victim.pt", "'..' is not allowed", id="dotdot"),
    pytest.param(lambda s, o: str(o / "victim.pt"), "outside the anchor directory", id="abs"),
    pytest.param(lambda s, o: "/dev/null", "outside the anchor directory", id="dev null"),
    pytest.param(lambda s, o: "null.pt", "outside the anchor directory", id="link to dev"),
    pytest.param(lambda s, o: "~/victim.pt", "'~' is not expanded", id="tilde"),
    pytest.param(lambda s, o: "fifo.pt", "is not a regular file", id="fifo"),
    pytest.param(
        lambda s, o: "new/x.pt",
        "folders are never created|no such anchor file",  # save | load
        id="missing folder",
    ),
]


@pytest.fixture(scope="module")
def traps(dirs):
    store, outside = dirs
    (store / "link.pt").symlink_to(outside / "victim.pt")
    (store / "door").symlink_to(outside)
    (store / "null.pt").symlink_to("/dev/null")
    os.mkfifo(store / "fifo.pt")
    return store, outside


@pytest.mark.parametrize("service", ["save_anchors", "load_anchors"])
@pytest.mark.parametrize(("path", "expected"), ESCAPES)
def test_escapes_from_anchor_directory_are_refused(running, traps, service, path, expected):
    store, outside = traps
    client = running["client"]
    kind = SaveAnchors if service == "save_anchors" else LoadAnchors
    res, _ = client.call(service, kind.Request(path=path(store, outside)))
    assert not res.success and any(e in res.message for e in expected.split("|")), res.message
    assert "SECRET" not in res.message and "\n" not in res.message
    assert res.num_anchors == 2 and client.ping() == 2
    _outside_untouched(outside)
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert not (store / "new").exists()


@pytest.mark.parametrize("service", ["save_anchors", "load_anchors"])
def test_a_nul_byte_cannot_carry_a_path_out(running, traps, service):
    """rclpy's string conversion ends a string at its first NUL before the node sees it (so
    the node's own NUL check cannot fire over a service): what arrives still obeys every rule."""
    store, outside = traps
    client = running["client"]
    kind = SaveAnchors if service == "save_anchors" else LoadAnchors
    for path in (f"{outside}/victim.pt\x00.pt", "nul.pt\x00/../../outside/victim.pt"):
        res, _ = client.call(service, kind.Request(path=path))
        if res.success:  # only the save of the name before the NUL, inside the store
            assert service == "save_anchors" and res.path == str(store / "nul.pt"), res.path
        else:
            assert "outside the anchor directory" in res.message or "no such" in res.message
    _outside_untouched(outside)
    (store / "nul.pt").unlink(missing_ok=True)


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device node needs root")
def test_a_device_inside_the_store_is_never_replaced(running, traps):
    store, _ = traps
    device = store / "device.pt"
    os.mknod(device, stat.S_IFCHR | 0o600, os.makedev(1, 3))  # another /dev/null
    try:
        res, _ = running["client"].call("save_anchors", SaveAnchors.Request(path="device.pt"))
        assert not res.success and "is not a regular file" in res.message, res.message
        assert stat.S_ISCHR(os.lstat(device).st_mode)
    finally:
        device.unlink()


def test_save_refuses_to_replace_a_file_that_is_not_an_anchor_file(running, dirs):
    store, _ = dirs
    notes = store / "notes.pt"
    notes.write_bytes(b"SECRET notes")
    notes.chmod(0o640)
    res, _ = running["client"].call("save_anchors", SaveAnchors.Request(path="notes.pt"))
    assert not res.success and "is not a relformer_ros.anchors file" in res.message
    assert "SECRET" not in res.message
    assert notes.read_bytes() == b"SECRET notes" and stat.S_IMODE(notes.stat().st_mode) == 0o640


def test_a_save_keeps_the_mode_and_removes_stale_temp_files(running, dirs):
    store, _ = dirs
    client = running["client"]
    res, _ = client.call("save_anchors", SaveAnchors.Request(path="kept.pt"))
    assert res.success and res.path == str(store / "kept.pt"), res.message
    (store / "kept.pt").chmod(0o644)
    stale = store / f".kept.pt.{_dead_pid()}.zzzz0000.tmp"
    stale.write_bytes(b"partial")
    res, _ = client.call("save_anchors", SaveAnchors.Request(path=str(store / "kept.pt")))
    assert res.success, res.message
    assert stat.S_IMODE((store / "kept.pt").stat().st_mode) == 0o644
    assert not stale.exists()
    assert len(read_anchor_file(store / "kept.pt")["anchors"]) == 2


@pytest.fixture(scope="module")
def good(running, dirs):
    """An anchor file the module's node saved (its two anchors), in the store."""
    res, _ = running["client"].call("save_anchors", SaveAnchors.Request(path="good.pt"))
    assert res.success, res.message
    return dirs[0] / "good.pt"


def _crafted(good, out, edit):
    """A copy of ``good`` with ``edit(payload)`` applied and its checksum recomputed."""
    payload = read_anchor_file(good)
    edit(payload)
    return persistence.write_payload(payload, out)


def _nan_pose(payload):
    payload["anchors"][0]["world_from_cam"][0, 3] = math.nan


def _short_descriptor(payload):
    payload["anchors"][1]["descriptor"] = payload["anchors"][1]["descriptor"][:-1].clone()


def _duplicate_ids(payload):
    payload["anchors"][1]["id"] = payload["anchors"][0]["id"]


def _non_rigid(payload):
    payload["anchors"][0]["world_from_cam"][:3, :3] *= 2.0


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (_nan_pose, "pose contains NaN or inf"),
        (_non_rigid, "rotation is not orthonormal"),
        (_short_descriptor, "descriptor has"),
        (_duplicate_ids, "duplicate anchor id"),
    ],
    ids=["NaN pose", "non-rigid", "short descriptor", "duplicate ids"],
)
def test_a_crafted_anchor_file_changes_nothing(running, dirs, good, edit, expected):
    store, _ = dirs
    client = running["client"]
    before = client.wait_for_markers(2)
    _crafted(good, store / "crafted.pt", edit)
    res, _ = client.call("load_anchors", LoadAnchors.Request(path="crafted.pt"))
    assert not res.success and expected in res.message, res.message
    assert res.message.endswith("the anchors are unchanged") and "\n" not in res.message
    assert res.num_anchors == 2 and client.ping() == 2
    after = client.anchor_poses()
    assert after.keys() == before.keys()
    for i in before:
        np.testing.assert_array_equal(after[i], before[i])
    # the counter too: the next anchor gets the id it would have got, then goes again
    added = client.add_anchor(IMAGES[2], _pose(7.0), "map")
    assert added.success and added.anchor_id == running["next_id"], added.message
    running["next_id"] += 1
    request = RemoveAnchor.Request(anchor_id=added.anchor_id)
    removed, _ = client.call("remove_anchor", request)
    assert removed.success and removed.num_anchors == 2


def test_a_file_of_another_model_is_refused_unless_reencode_is_asked(running, dirs, good):
    """After a model change (another model_path) an anchor file is re-encoded from the images
    its anchors kept when the request says reencode; the refusal says how."""
    store, _ = dirs
    client = running["client"]
    before = client.wait_for_markers(2)
    _crafted(good, store / "old_model.pt", lambda p: p.update(model_fingerprint="0ld-model-42"))
    res, _ = client.call("load_anchors", LoadAnchors.Request(path="old_model.pt"))
    assert not res.success and "made by model 0ld-model-42" in res.message, res.message
    assert "load with reencode" in res.message and client.ping() == 2
    res, _ = client.call("load_anchors", LoadAnchors.Request(path="old_model.pt", reencode=True))
    assert res.success and res.num_anchors == 2, res.message
    after = client.wait_for_markers(2, including=before)
    for i in before:  # the same anchors, where they were
        np.testing.assert_allclose(after[i], before[i], atol=1e-6)


def test_sighup_saves_like_sigterm(running, dirs):
    """Last in the module: it stops the module's node."""
    store, _ = dirs
    node = running["node"]
    (store / "anchors.pt").unlink(missing_ok=True)
    assert node.stop(signal.SIGHUP) == 0, node.log()
    assert "saved 2 anchors to" in node.log()
    assert len(read_anchor_file(store / "anchors.pt")["anchors"]) == 2


def test_a_crafted_anchor_file_at_start_is_one_error_line_and_exit_2(env_dir, dirs, good):
    env, tmp = env_dir
    store, _ = dirs
    bad = _crafted(good, store / "nan-start.pt", _nan_pose)
    node = NodeProcess(_params(store, anchor_file=str(bad)), env, tmp / "start-nan.log")
    assert node.wait(timeout=60) == 2, node.log()
    log = node.log()
    assert "Traceback" not in log, log
    errors = [line for line in log.splitlines() if "[ERROR]" in line]
    assert len(errors) == 1 and "anchor_file cannot be loaded" in errors[0], log
    assert "pose contains NaN or inf" in errors[0]


def test_the_store_is_made_private_by_the_first_save_not_by_the_start_up_check(env_dir):
    """save_on_shutdown checks at start that anchor_file could be written, creating nothing; the
    shutdown save then creates the missing store 0700, as a save_anchors call does."""
    env, tmp = env_dir
    store = tmp / "later" / "store"
    params = {**_params(store), "anchor_file": "office.pt"}
    node = NodeProcess(params, env, tmp / "fresh-store.log")
    client = Client("files_fresh_store_client")
    try:
        client.wait_for_services(node)
        assert not (tmp / "later").exists()
        assert client.add_anchor(IMAGES[0], _pose(0.0), "map").success
        assert node.stop(signal.SIGTERM) == 0, node.log()
    finally:
        client.close()
        node.stop()
    assert stat.S_IMODE(store.stat().st_mode) == 0o700
    assert stat.S_IMODE((store / "office.pt").stat().st_mode) == 0o600
    assert len(read_anchor_file(store / "office.pt")["anchors"]) == 1


def test_save_on_shutdown_to_an_unwritable_anchor_file_stops_the_start(env_dir, dirs):
    env, tmp = env_dir
    store, _ = dirs
    blocker = store / "blocker"
    blocker.write_text("a file where the anchor file's folder should be")
    path = blocker / "anchors.pt"
    node = NodeProcess(_params(store, anchor_file=str(path)), env, tmp / "start-unwritable.log")
    assert node.wait(timeout=60) == 2, node.log()
    log = node.log()
    assert f"save_on_shutdown is true but anchor_file {path} cannot be written" in log, log
    assert "Traceback" not in log


def _set(client, **values):
    req = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    )
    res, _ = client.call("set_parameters", req)
    return res.results[0]


def test_save_on_shutdown_checks_at_run_time_and_a_failed_shutdown_save_exits_1(env_dir, dirs):
    env, tmp = env_dir
    store, _ = dirs
    path = store / "later.pt"
    params = _params(store, anchor_file=str(path), save_on_shutdown=False)
    node = NodeProcess(params, env, tmp / "shutdown-fail.log")
    client = Client("files_shutdown_client")
    try:
        setter = client.node.create_client(SetParameters, "/relformer_localizer/set_parameters")
        client.clients["set_parameters"] = setter
        client.wait_for_services(node)
        path.write_bytes(b"someone else's file")
        refused = _set(client, save_on_shutdown=True)
        assert not refused.successful, refused.reason
        assert f"anchor_file {path} cannot be written" in refused.reason
        assert "refusing to replace it" in refused.reason
        path.unlink()
        accepted = _set(client, save_on_shutdown=True)
        assert accepted.successful, accepted.reason
        path.write_bytes(b"someone else's file, written after the change")
        assert node.stop(signal.SIGTERM) == 1, node.log()
    finally:
        client.close()
        node.stop()
    assert "could not save the anchors on shutdown" in node.log()
    assert path.read_bytes() == b"someone else's file, written after the change"


def test_an_add_anchor_running_at_sigterm_is_answered_and_in_the_shutdown_save(env_dir, dirs):
    """With depth_topic set, an add_anchor without depth waits depth_wait_s (2 s here) for the
    depth image of its stamp (none comes), so the call is still running when SIGTERM arrives
    0.5 s after it was sent: the deactivation lets it finish and respond before the services
    go and the shutdown save takes its snapshot."""
    env, tmp = env_dir
    store, _ = dirs
    path = store / "in-flight.pt"
    params = _params(store, anchor_file=str(path), depth_topic="depth", depth_wait_s=2.0)
    node = NodeProcess(params, env, tmp / "in-flight.log")
    client = Client("files_in_flight_client")
    try:
        client.wait_for_services(node)
        assert client.add_anchor(IMAGES[0], _pose(0.0), "map").success
        req = AddAnchor.Request(
            image=conversions.rgb_to_image(IMAGES[1], 0, "camera_optical_frame"),
            pose=conversions.matrix_to_pose_stamped(_pose(1.0), "map", 0),
        )
        answered = threading.Event()
        future = client.clients["add_anchor"].call_async(req)
        future.add_done_callback(lambda _: answered.set())
        time.sleep(0.5)
        assert not answered.is_set(), "answered before the signal: the test proves nothing"
        node.proc.send_signal(signal.SIGTERM)
        answered.wait(15.0)
        assert node.wait(timeout=30) == 0, node.log()
    finally:
        client.close()
        node.stop()
    assert answered.is_set(), f"the add_anchor running at SIGTERM was never answered:\n{node.log()}"
    res = future.result()
    assert res.success, res.message
    saved = [a["id"] for a in read_anchor_file(path)["anchors"]]
    assert res.anchor_id in saved and len(saved) == 2, (saved, node.log())
    assert "saved 2 anchors to" in node.log()
