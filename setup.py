"""Build script of the deva_ros ament_python package (used by colcon and by pip)."""

from __future__ import annotations

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = "deva_ros"

# The executables (``ros2 run deva_ros <name>``); tests read this list, keep it a plain literal.
CONSOLE_SCRIPTS = [
    "sim = deva_ros.cli.sim:main",
    "plant = deva_ros.nodes.entry_points:plant",
    "controller = deva_ros.nodes.entry_points:controller",
    "reference = deva_ros.nodes.entry_points:reference",
    "recorder = deva_ros.nodes.entry_points:recorder",
    "bringup = deva_ros.cli.bringup:main",
    "analyze = deva_ros.cli.analyze:main",
    "replay = deva_ros.cli.replay:main",
    "rerun = deva_ros.cli.rerun:main",
    "repair = deva_ros.cli.repair:main",
    "sweep = deva_ros.cli.sweep:main",
    "identify = deva_ros.cli.identify:main",
]


def _share_tree(folder: str) -> list[tuple[str, list[str]]]:
    """Return data_files entries installing every file under ``folder`` into share/<pkg>/.

    Sub-folders are preserved (``config/scenarios/x.yaml`` goes to
    ``share/deva_ros/config/scenarios/x.yaml``). Paths are relative to this file's folder.
    """
    by_dir: dict[str, list[str]] = {}
    for path in sorted(glob(os.path.join(folder, "**", "*"), recursive=True)):
        if os.path.isfile(path):
            target = os.path.join("share", PACKAGE_NAME, os.path.dirname(path))
            by_dir.setdefault(target, []).append(path)
    return sorted(by_dir.items())


setup(
    name=PACKAGE_NAME,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE_NAME}"]),
        (f"share/{PACKAGE_NAME}", ["package.xml"]),
        *_share_tree("config"),
        (f"share/{PACKAGE_NAME}/msg_docs", sorted(glob("msg_docs/*.md"))),
        (f"share/{PACKAGE_NAME}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["numpy", "scipy", "pyyaml", "rosbags", "matplotlib", "orjson"],
    zip_safe=True,
    maintainer="deva_ros developers",
    maintainer_email="dev@deva-ros.invalid",
    description=(
        "Emulator and controller of a dielectric-elastomer variable-impedance linear actuator"
    ),
    license="Apache-2.0",
    # tests_require is gone from setuptools >= 72 (it only warns); this is the Jazzy form.
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
