"""The repository is a package a ROS user recognises; colcon builds it with its interfaces."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)


def test_package_xml_is_format3_ament_python_with_declared_dependencies():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / "package.xml"))
    assert pkg.package_format == 3 and pkg.name == "relformer_ros"
    assert pkg.get_build_type() == "ament_python"
    exec_deps = {d.name for d in pkg.exec_depends}
    assert {
        "rclpy",
        "sensor_msgs",
        "geometry_msgs",
        "std_msgs",
        "std_srvs",
        "visualization_msgs",
        "diagnostic_msgs",
        "relformer_interfaces",
    } <= exec_deps
    assert "python3-pytest" in {d.name for d in pkg.test_depends}

    iface = parse_package(str(ROOT / "interfaces/relformer_interfaces/package.xml"))
    assert iface.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in {g.name for g in iface.member_of_groups}


def test_ament_python_skeleton_is_present():
    assert (ROOT / "resource/relformer_ros").is_file()
    assert (ROOT / "setup.cfg").read_text().count("$base/lib/relformer_ros") == 2
    assert list((ROOT / "config").glob("*.yaml")), "config/ holds the node's parameter file"


def test_only_the_ros_subpackage_imports_rclpy():
    offenders = []
    for path in (ROOT / "relformer_ros").rglob("*.py"):
        if "ros" in path.relative_to(ROOT / "relformer_ros").parts[:1]:
            continue
        text = path.read_text()
        if "import rclpy" in text or "from rclpy" in text:
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, f"rclpy imported outside relformer_ros/ros/: {offenders}"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake not installed")
def test_colcon_builds_both_packages(tmp_path):
    colcon = VENV / "bin" / "colcon"
    if not colcon.exists():
        pytest.skip("colcon not installed in the venv")
    env = dict(os.environ)
    env.update(
        AMENT_PREFIX_PATH=str(VENV),
        CMAKE_PREFIX_PATH=str(VENV),
        PATH=f"{VENV / 'bin'}:{env['PATH']}",
    )
    # The repository root is itself a package, so colcon does not descend into it: the
    # interfaces folder is named as a second base path (the invocation the README documents).
    cmd = [
        str(colcon),
        "--log-base",
        str(tmp_path / "log"),
        "build",
        "--base-paths",
        str(ROOT),
        str(ROOT / "interfaces"),
        "--build-base",
        str(tmp_path / "build"),
        "--install-base",
        str(tmp_path / "install"),
        "--cmake-args",
        f"-DPython3_EXECUTABLE={sys.executable}",
        "-DBUILD_TESTING=OFF",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "2 packages finished" in proc.stdout

    install = tmp_path / "install"
    share = install / "relformer_ros" / "share"
    assert (share / "ament_index/resource_index/packages/relformer_ros").is_file()
    assert (share / "relformer_ros/package.xml").is_file()
    assert list((share / "relformer_ros/config").glob("*.yaml"))
    srv_dir = install / "relformer_interfaces/share/relformer_interfaces/srv"
    assert {"AddAnchor.srv", "RemoveAnchor.srv", "SaveAnchors.srv", "LoadAnchors.srv"} <= {
        p.name for p in srv_dir.iterdir()
    }

    # The colcon-built interface package imports on its own (not the venv's copy).
    site = next((install / "relformer_interfaces" / "lib").glob("python3*/site-packages"))
    check = (
        "import relformer_interfaces.srv as s, sys; "
        f"assert s.__file__.startswith({str(site)!r}), s.__file__; "
        "print(s.AddAnchor.Request())"
    )
    env_run = dict(env)
    env_run["PYTHONPATH"] = str(site)
    env_run["LD_LIBRARY_PATH"] = f"{install / 'relformer_interfaces' / 'lib'}:" + env.get(
        "LD_LIBRARY_PATH", ""
    )
    proc = subprocess.run(
        [sys.executable, "-c", check], env=env_run, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
