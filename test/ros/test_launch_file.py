"""launch/relformer_localizer.launch.xml starts the node as it says.

ros2launch is not installable from the registries this project builds with, so the file is
read here the way launch_ros reads this subset of its XML (``arg`` defaults, ``$(var)``,
``$(find-pkg-share)``, ``param from`` = ``--params-file``, ``param name value`` = ``-p``,
``remap`` = ``-r``, the node's ``name`` = ``__node``), and the command line it stands for is
run: the executable is a console script, the params file loads, the remappings and
``use_sim_time`` take effect, and the managed executable comes up as a lifecycle node.
"""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest
from lifecycle_msgs.srv import GetState
from localizer_harness import Client, module_ros_env
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python

ROOT = pathlib.Path(__file__).resolve().parents[2]
LAUNCH = ROOT / "launch" / "relformer_localizer.launch.xml"
VENV_BIN = pathlib.Path(sys.executable).parent
SUBSTITUTION = re.compile(r"\$\(([a-z-]+) ([^)]+)\)")


def _resolve(text: str, args: dict[str, str]) -> str:
    def one(m: re.Match) -> str:
        kind, name = m.groups()
        if kind == "var":
            return args[name]
        assert (kind, name) == ("find-pkg-share", "relformer_ros"), m.group(0)
        return str(ROOT)  # the share's config/ is the source tree's (setup.py installs it)

    return SUBSTITUTION.sub(one, text)


def launch_command(**overrides: str) -> list[str]:
    """The command line the launch file runs with ``overrides`` of its arguments."""
    root = ET.parse(LAUNCH).getroot()
    assert root.tag == "launch"
    args = {a.get("name"): a.get("default") for a in root.findall("arg")}
    assert set(overrides) <= set(args), f"not arguments of the launch file: {set(overrides)}"
    args = {k: _resolve(v, args) for k, v in {**args, **overrides}.items()}
    (node,) = root.findall("node")
    assert node.get("pkg") == "relformer_ros"
    ros = ["-r", f"__node:={node.get('name')}"]
    for p in node.findall("param"):
        if p.get("from") is not None:
            ros += ["--params-file", _resolve(p.get("from"), args)]
        else:
            ros += ["-p", f"{p.get('name')}:={_resolve(p.get('value'), args)}"]
    for r in node.findall("remap"):
        ros += ["-r", f"{r.get('from')}:={_resolve(r.get('to'), args)}"]
    return [str(VENV_BIN / _resolve(node.get("exec"), args)), "--ros-args", *ros]


def test_every_substitution_names_an_argument_and_every_argument_is_used():
    text = LAUNCH.read_text()
    root = ET.fromstring(text)
    declared = {a.get("name") for a in root.findall("arg")}
    used = {name for kind, name in SUBSTITUTION.findall(text) if kind == "var"}
    assert used == declared
    assert all(a.get("description") for a in root.findall("arg"))
    setup = (ROOT / "setup.py").read_text()
    for exe in ("relformer_localizer", "relformer_localizer_managed"):
        assert f'"{exe} = relformer_ros.tools.localizer_node:' in setup
        assert exe in root.find("arg[@name='executable']").get("description")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with module_ros_env(tmp_path_factory.mktemp("launch")) as env:
        yield env


def _start(env, log: pathlib.Path, **overrides: str) -> subprocess.Popen:
    out = log.open("w")
    return subprocess.Popen(
        launch_command(**overrides), env=env, stdout=out, stderr=subprocess.STDOUT
    )


def _stop(proc: subprocess.Popen) -> int:
    proc.send_signal(2)
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def _wait(done, timeout: float, what: str, proc: subprocess.Popen, log: pathlib.Path) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        assert proc.poll() is None, f"the node exited while {what}:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"timed out {what}:\n{log.read_text()[-3000:]}"
        time.sleep(0.2)


def test_the_launched_node_takes_the_params_file_the_remappings_and_sim_time(env, tmp_path):
    log = tmp_path / "node.log"
    site = tmp_path / "site.yaml"  # a site's copy of the shipped file (its own top_k)
    shipped = (ROOT / "config" / "relocalizer.yaml").read_text()
    assert shipped.count("    top_k: 3\n") == 1
    site.write_text(shipped.replace("    top_k: 3\n", "    top_k: 5\n"))
    proc = _start(
        env,
        log,
        image="/cam/left/image_raw",
        camera_info="/cam/left/info",
        use_sim_time="true",
        params_file=str(site),
    )
    client = Client("launch_test_client")
    try:
        graph = client.node
        _wait(
            lambda: (
                graph.count_subscribers("/cam/left/image_raw") == 1
                and graph.count_subscribers("/cam/left/info") == 1
            ),
            90.0,
            "waiting for the remapped subscriptions",
            proc,
            log,
        )
        assert graph.count_subscribers("/image") == 0
        getter = graph.create_client(GetParameters, "/relformer_localizer/get_parameters")
        assert getter.wait_for_service(timeout_sec=10)
        client.clients["get_parameters"] = getter
        res, _ = client.call(
            "get_parameters", GetParameters.Request(names=["use_sim_time", "top_k"])
        )
        values = [parameter_value_to_python(v) for v in res.values]
        assert values == [True, 5]
    finally:
        client.close()
        assert _stop(proc) == 0, log.read_text()[-3000:]


def test_the_managed_executable_comes_up_unconfigured(env, tmp_path):
    log = tmp_path / "managed.log"
    proc = _start(env, log, executable="relformer_localizer_managed")
    client = Client("launch_managed_client")
    try:
        get_state = client.node.create_client(GetState, "/relformer_localizer/get_state")
        _wait(get_state.service_is_ready, 90.0, "waiting for get_state", proc, log)
        client.clients["get_state"] = get_state
        res, _ = client.call("get_state", GetState.Request())
        assert res.current_state.label == "unconfigured"
    finally:
        client.close()
        assert _stop(proc) == 0, log.read_text()[-3000:]
