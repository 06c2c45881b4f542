"""The demo end to end, as ``make demo`` runs it, on a tiny room: node process, services, replay,
the depth pass, the methods table.

The demo command runs in a subprocess (it starts the node as a process of its own) on the
test's private ROS domain, with 80x60 images and one mapping and one query sequence of 12
frames, so it takes seconds rather than minutes; the checks are on what it prints and writes.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import pytest

from relformer_ros.cpu import this_cpu

TIMEOUT_S = 120
FRAMES = 12


def _run_demo(args: list[str], env: dict[str, str]) -> tuple[int, str, str]:
    cmd = [sys.executable, "-m", "relformer_ros.tools.demo", *args]
    # a session of its own: on a timeout the demo and the node it started are killed together
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"the demo did not end within {TIMEOUT_S} s:\n{out}\n{err[-3000:]}")
    return proc.returncode, out, err


def test_demo_runs_the_node_end_to_end_on_a_tiny_room(ros_env, tmp_path):
    out_dir = tmp_path / "demo"
    # replayed at half speed (5 Hz): a node on one thread of a CPU without bf16 needs ~90 ms a
    # frame, and at 10 Hz it received only 4 of the 12 frames there (a newer image replaces one
    # not yet taken); this checks the pipeline, the node's speed is benchmarked apart
    tiny = (
        f"--width 80 --height 60 --sequences 2 --frames {FRAMES} --anchor-every 2 --threads 1 "
        "--rate 0.5"
    )
    args = ["--out", str(out_dir), *tiny.split(), "--domain-id", ros_env["ROS_DOMAIN_ID"]]
    code, out, err = _run_demo(args, ros_env)
    assert code == 0, f"{out}\n{err[-3000:]}"

    # progress as it goes, then the table
    steps = (
        "starting relformer_localizer",
        "the node is up",
        "through add_anchor",
        "replaying the query pass (relformer_localizer (/pose))",
        "depth pass: clear_anchors, then the 6 anchors again with depth images (16UC1",
        "replaying the query pass (relformer_localizer, depth anchors (/pose))",
        "stopping the node with SIGINT",
    )
    for step in steps:
        assert step in out, out
    assert "| poses | frames | median position [m] | mean position [m] |" in out, out
    node_row = re.search(r"\| relformer_localizer \(/pose\) \| (\d+)/(\d+) \|", out)
    baseline_row = re.search(
        r"\| nearest anchor \(pose of the top retrieved anchor\) \| (\d+)/", out
    )
    assert node_row and baseline_row, out
    localized, total = int(node_row.group(1)), int(node_row.group(2))
    assert total == FRAMES and localized >= FRAMES // 2, out
    assert int(baseline_row.group(1)) == localized  # scored on the same frames
    depth_row = re.search(r"\| relformer_localizer, depth anchors \(/pose\) \| (\d+)/(\d+) \|", out)
    assert depth_row and int(depth_row.group(2)) == FRAMES, out
    assert int(depth_row.group(1)) >= FRAMES // 2, out

    # each pass's query frames by method: the shares of each row add up to all frames
    header = "| poses | absolute | relative | relformer | not localized | not processed |"
    assert header in out, out
    for name in (r"relformer_localizer \(/pose\)", r"relformer_localizer, depth anchors \(/pose\)"):
        row = re.search(
            rf"^\| {name} \| (\d+)% \| (\d+)% \| (\d+)% \| (\d+)% \| (\d+)% \|$", out, re.M
        )
        assert row, out
        shares = [int(g) for g in row.groups()]
        assert abs(sum(shares) - 100) <= 3, shares  # each rounded to a percent
        assert sum(shares[:3]) >= 50, shares  # localized, as the table above says
    assert "depth pass:  localized" in out, out
    # the stated covariances of pose_with_covariance, scored against the errors
    assert re.search(r"relformer_localizer \(/pose\), all: Spearman.*beyond 5σ: \d+ of \d+", out)
    assert "6 anchors from the mapping pass via add_anchor" in out, out
    for what in ("latency:", "output rate:", "stopped with SIGINT, exit code 0"):
        assert what in out, out

    # the files it names exist and hold the node's poses
    run = out_dir / "run"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["num_matched"] == localized and metrics["num_ground_truth"] == FRAMES
    assert 0 < metrics["latency_ms"]["median"] < 5000
    estimate = (run / "estimate.tum").read_text().splitlines()
    assert len([line for line in estimate if not line.startswith("#")]) == localized
    for name in ("ground_truth.tum", "nearest_anchor.tum", "trajectory.png", "depth/estimate.tum"):
        assert (run / name).stat().st_size > 0 and f"{run / name}\n" in out, name
    node_log = (run / "node.log").read_text()
    assert "saved 6 anchors" in node_log
    assert node_log.count("depth request (80x60 16UC1)") == 6, node_log
    assert f"; CPU {this_cpu().describe()}" in node_log  # a report names the CPU it ran on


def test_the_demo_fails_clearly_when_the_node_cannot_start(ros_env, tmp_path):
    bad_model = tmp_path / "broken.pt"
    bad_model.write_bytes(b"not a checkpoint")
    tiny = "--width 32 --height 24 --sequences 2 --frames 2"
    args = ["--out", str(tmp_path / "demo"), *tiny.split(), "--model", str(bad_model)]
    args += ["--domain-id", ros_env["ROS_DOMAIN_ID"]]
    code, out, err = _run_demo(args, ros_env)
    assert code == 1, out
    assert "relformer-demo: error: the node exited with code 1" in err, err
    assert "cannot load the model" in err, err


def test_the_demo_process_publishes_with_the_large_images_profile_unless_one_is_set(monkeypatch):
    """The demo publishes the images from its own process (camera_info, the bag replay): inside
    ``ros_graph`` it carries the shipped Fast DDS profile, or the user's own, and afterwards
    the environment is as before."""
    from relformer_ros.fastdds_profile import PROFILE_VARS, large_images_env, profile_path
    from relformer_ros.ros.demo import ros_graph
    from relformer_ros.ros.localizer_process import private_ros_env

    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    with ros_graph(large_images_env(private_ros_env(7))):
        assert {os.environ.get(v) for v in PROFILE_VARS} == {str(profile_path())}
        assert os.environ["ROS_DOMAIN_ID"] == "7"
    assert not any(v in os.environ for v in PROFILE_VARS)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/etc/mine.xml")
    with ros_graph(large_images_env(private_ros_env(7))):
        assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml"
        assert "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ
