"""The repository is a package a ROS user recognises; colcon builds it with its interfaces."""

import ast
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
        "tf2_msgs",
        "bond",
        "ros2launch",
        "launch_xml",
        "launch_ros",
        # the libraries the package imports that have rosdep keys
        "python3-numpy",
        "python3-opencv",
        "python3-yaml",
        "python3-scipy",
        "python3-matplotlib",
        "python3-skimage",
        "python3-tqdm",
    } <= exec_deps
    assert "python3-pytest" in {d.name for d in pkg.test_depends}

    iface = parse_package(str(ROOT / "interfaces/relformer_interfaces/package.xml"))
    assert iface.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in {g.name for g in iface.member_of_groups}


def test_ament_python_skeleton_is_present():
    assert (ROOT / "resource/relformer_ros").is_file()
    assert (ROOT / "setup.cfg").read_text().count("$base/lib/relformer_ros") == 2
    assert list((ROOT / "config").glob("*.yaml")), "config/ holds the node's parameter file"


ROS_PACKAGES = ("rclpy", "rcl_interfaces", "rosidl", "relformer_interfaces", "bond", "rosbag2")
"""Python packages of ROS 2 (``*_msgs``, ``*_srvs`` and ``*_interfaces`` too): only
``relformer_ros/ros`` imports them (the bags read CDR with ``rosbags``, which is not ROS)."""


def _ros_imports(text: str) -> list[str]:
    """The ROS 2 packages a module imports (lazy imports included)."""
    names = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names.append(node.module or "")
    tops = {n.split(".")[0] for n in names}
    return sorted(
        t
        for t in tops
        if t.startswith(ROS_PACKAGES) or t.endswith(("_msgs", "_srvs", "_interfaces"))
    )


def test_only_the_ros_subpackage_imports_ros():
    offenders = []
    for path in (ROOT / "relformer_ros").rglob("*.py"):
        if "ros" in path.relative_to(ROOT / "relformer_ros").parts[:1]:
            continue
        if found := _ros_imports(path.read_text()):
            offenders.append(f"{path.relative_to(ROOT)}: {', '.join(found)}")
    assert not offenders, f"ROS imported outside relformer_ros/ros/: {offenders}"


def test_a_message_package_import_counts_as_ros():
    lazy = "def f():\n    from geometry_msgs.msg import Pose\n    import rclpy.node\n"
    assert _ros_imports(lazy) == ["geometry_msgs", "rclpy"]
    assert _ros_imports("import rosbags.rosbag2\nimport numpy\n") == []


def test_pins_are_checked_and_the_lock_is_current(tmp_path):
    """setup.sh's pin check fails on a version the venv does not have; constraints.txt is the
    resolved closure of requirements.txt (re-run scripts/lock_requirements.py after editing)."""
    check = ROOT / "scripts" / "check_pins.py"
    bad = tmp_path / "requirements.txt"
    bad.write_text("numpy==0.0.1\nPyYAML\nno-such-package-here==1.0\n")
    proc = subprocess.run(
        [sys.executable, str(check), str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 1
    assert "numpy" in proc.stderr and "==0.0.1 pinned" in proc.stderr
    assert "no-such-package-here is not installed" in proc.stderr
    assert "PyYAML" not in proc.stderr
    proc = subprocess.run([sys.executable, str(check)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr

    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        from lock_requirements import canonical, closure, read_requirements, requirements_hash
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    resolved = closure(read_requirements(ROOT / "requirements.txt"))
    locked = {
        canonical(r.name): str(r.specifier) for r in read_requirements(ROOT / "constraints.txt")
    }
    assert locked == {canonical(n): f"=={v}" for n, v in resolved.items()}
    # setup uses the lock only while its header names this requirements.txt
    assert requirements_hash() in (ROOT / "constraints.txt").read_text().splitlines()
    # no local build labels (torch's "+cpu"): the lock must resolve on a plain registry too
    assert not [r for r in read_requirements(ROOT / "constraints.txt") if "+" in str(r.specifier)]


def test_the_wheel_carries_the_model_config_licence_and_a_runtime_extra(tmp_path):
    """Before: the wheel declared no dependency at all (a pip user's ``relformer-render``
    failed on ``import tqdm``), no Python version, no licence text, and ``zip_safe`` let
    ``setup.py install`` zip the package, whose checkpoint is read by path."""
    import zipfile

    build = ["wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path)]
    proc = subprocess.run(
        [sys.executable, "-m", "pip", *build],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = tmp_path.glob("relformer_ros-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = next(n for n in names if n.endswith(".dist-info/METADATA"))
        metadata = z.read(info).decode()
    assert "relformer_ros/weights/default.pt" in names
    assert any(n.endswith("share/relformer_ros/config/relocalizer.yaml") for n in names)
    assert any(n.endswith("share/relformer_ros/config/fastdds_large_images.xml") for n in names)
    assert any(
        n.endswith("share/relformer_ros/launch/relformer_localizer.launch.xml") for n in names
    )
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "Requires-Python: >=3.11" in metadata
    runtime = {
        line.split(": ", 1)[1].split(";")[0]
        for line in metadata.splitlines()
        if line.startswith("Requires-Dist:") and 'extra == "runtime"' in line
    }
    assert {"torch==2.13.0", "poselib==2.0.5", "tqdm==4.70.1", "rosbags==0.11.9"} <= runtime
    assert not [r for r in runtime if r.startswith(("ros-jazzy", "colcon", "pytest", "ruff"))]
    plain = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
    assert [line for line in plain if "extra ==" not in line] == ["Requires-Dist: setuptools"]
    assert "zip_safe=False" in (ROOT / "setup.py").read_text()


def test_every_tool_has_a_console_script():
    """Each CLI in relformer_ros/tools/ is installed as a command (setup.py console_scripts)."""
    import ast

    text = (ROOT / "setup.py").read_text()
    scripts = {}
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value:
            name, target = (part.strip() for part in node.value.split("=", 1))
            scripts[target] = name
    tools = []
    for path in sorted((ROOT / "relformer_ros/tools").glob("*.py")):
        if "def main(" in path.read_text():
            tools.append(f"relformer_ros.tools.{path.stem}:main")
    assert tools, "no tools found"
    missing = [t for t in tools if t not in scripts]
    assert not missing, f"tools without a console script in setup.py: {missing}"
    # ...and each command is on the venv's PATH (make setup installed them).
    for target, name in scripts.items():
        assert (VENV / "bin" / name).is_file(), f"{name} ({target}) is not installed in the venv"


@pytest.mark.slow
def test_colcon_builds_both_packages(tmp_path):
    # make setup installs cmake's inputs and colcon; their absence is a broken setup, not a skip.
    assert shutil.which("cmake"), "cmake is required (README: Python 3.11, cmake, g++, make)"
    colcon = VENV / "bin" / "colcon"
    assert colcon.exists(), "colcon is not installed in the venv (requirements.txt pins it)"
    env = dict(os.environ)
    env.update(
        AMENT_PREFIX_PATH=str(VENV),
        CMAKE_PREFIX_PATH=str(VENV),
        PATH=f"{VENV / 'bin'}:{env['PATH']}",
    )
    # The repository root is itself a package, so colcon does not descend into it: the
    # interfaces folder is named as a second base path (the README names
    # interfaces/relformer_interfaces; on the wheels the tf2_msgs and bond copies are needed too).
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
    assert "4 packages finished" in proc.stdout  # relformer_ros, its interfaces, tf2_msgs, bond

    install = tmp_path / "install"
    share = install / "relformer_ros" / "share"
    assert (share / "ament_index/resource_index/packages/relformer_ros").is_file()
    assert (share / "relformer_ros/package.xml").is_file()
    assert list((share / "relformer_ros/config").glob("*.yaml"))
    assert (share / "relformer_ros/config/fastdds_large_images.xml").is_file()
    assert (share / "relformer_ros/config/relformer.rviz").is_file()
    assert (share / "relformer_ros/launch/relformer_localizer.launch.xml").is_file()
    for sub in ("model", "train", "render"):
        assert list((share / "relformer_ros/config" / sub).glob("*.yaml")), sub
    # ros2 run looks for the executables in lib/<package>/.
    lib = install / "relformer_ros" / "lib" / "relformer_ros"
    assert {
        "relformer_localizer",
        "relformer_localizer_managed",
        "relformer-demo",
        "relformer-bag",
    } <= {p.name for p in lib.iterdir()}
    srv_dir = install / "relformer_interfaces/share/relformer_interfaces/srv"
    assert {
        "AddAnchor.srv",
        "RemoveAnchor.srv",
        "SaveAnchors.srv",
        "LoadAnchors.srv",
        "Localize.srv",
    } <= {p.name for p in srv_dir.iterdir()}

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

    # The installed (not the editable) relformer_ros finds its config in the install's share.
    py_site = next((install / "relformer_ros" / "lib").glob("python3*/site-packages"))
    check = (
        "import relformer_ros.resources as r; "
        f"assert r.__file__.startswith({str(py_site)!r}), r.__file__; "
        "print(r.config_path('render', 'benchmark.yaml'))"
    )
    env_run["PYTHONPATH"] = f"{py_site}:{site}"
    env_run["AMENT_PREFIX_PATH"] = f"{install / 'relformer_ros'}:{VENV}"
    proc = subprocess.run(
        [sys.executable, "-c", check],
        env=env_run,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(share / "relformer_ros/config/render/benchmark.yaml")
