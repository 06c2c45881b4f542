"""ament_python packaging of relformer_ros (also installable with plain pip)."""

from pathlib import Path

from setuptools import find_packages, setup

package_name = "relformer_ros"


CONFIG_SUFFIXES = (".yaml", ".xml", ".rviz")  # parameters, presets; Fast DDS profile; RViz


def config_files() -> list[tuple[str, list[str]]]:
    """Every folder under config/ (node parameters, model presets, training and render configs,
    the Fast DDS large-images profile)."""
    files = sorted(p for p in Path("config").rglob("*") if p.suffix in CONFIG_SUFFIXES)
    folders = sorted({p.parent for p in files})
    return [
        (f"share/{package_name}/{folder.as_posix()}", [str(p) for p in files if p.parent == folder])
        for folder in folders
    ]


def runtime_requirements() -> list[str]:
    """The Python libraries the package runs with, at requirements.txt's pins (``pip install
    '.[runtime]'`` outside ROS; a ROS install takes most from rosdep), without the ROS wheels,
    the interface build tools and the test tools, which that file also lists."""
    lines = Path("requirements.txt").read_text().split("# ROS 2 Jazzy from PyPI wheels.")[0]
    return [line.strip() for line in lines.splitlines() if line.strip() and line[0] != "#"]


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    package_data={package_name: ["weights/*.pt", "weights/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (
            f"share/{package_name}/launch",
            sorted(str(p) for p in Path("launch").glob("*.launch.xml")),
        ),
        *config_files(),
    ],
    python_requires=">=3.11",
    install_requires=["setuptools"],  # the rest: rosdep (package.xml) and pip (README)
    extras_require={"runtime": runtime_requirements()},
    zip_safe=False,  # the checkpoint and config are files beside the modules, read by path
    maintainer="relformer_ros developers",
    maintainer_email="relformer-ros@example.com",
    description="Camera relocalization in unseen environments with Relformer (ROS 2 Jazzy).",
    license="MIT",
    entry_points={
        "console_scripts": [
            "relformer-bag = relformer_ros.tools.bag:main",
            "relformer-calibrate = relformer_ros.tools.calibrate:main",
            "relformer-demo = relformer_ros.tools.demo:main",
            "relformer-eval = relformer_ros.tools.evaluate:main",
            "relformer-protocol = relformer_ros.tools.protocol:main",
            "relformer-render = relformer_ros.tools.render:main",
            "relformer-train = relformer_ros.tools.train:main",
            "relformer_localizer = relformer_ros.tools.localizer_node:main",
            "relformer_localizer_managed = relformer_ros.tools.localizer_node:main_managed",
        ],
    },
)
