"""Packaging: package.xml and the entry points (a real colcon build of an installed copy:
test/integration/test_colcon_build.py)."""

from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "deva_ros"

EXEC_DEPENDS = [
    "rclpy",
    "std_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "trajectory_msgs",
    "diagnostic_msgs",
    "rosgraph_msgs",
    "std_srvs",
    "builtin_interfaces",
    "ament_index_python",
    "python3-numpy",
    "python3-scipy",
    "python3-numba",
    "python3-yaml",
    "python3-matplotlib",
    "python3-rosbags",
]


def _console_scripts() -> dict[str, str]:
    """Return ``{executable: 'module:function'}`` read from setup.py's CONSOLE_SCRIPTS list."""
    tree = ast.parse((REPO_ROOT / "setup.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "CONSOLE_SCRIPTS" for t in node.targets
        ):
            specs: list[str] = ast.literal_eval(node.value)
            return {
                name.strip(): target.strip()
                for name, target in (spec.split("=", 1) for spec in specs)
            }
    msg = "setup.py has no CONSOLE_SCRIPTS list"
    raise AssertionError(msg)


CONSOLE_SCRIPTS = _console_scripts()


def test_package_xml() -> None:
    root = ET.parse(REPO_ROOT / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert root.findtext("version") == "0.1.0"
    assert root.findtext("license") == "Apache-2.0"
    exec_depends = {e.text for e in root.iter("exec_depend")}
    assert not set(EXEC_DEPENDS) - exec_depends
    assert {"python3-pytest", "python3-mcap"} <= {e.text for e in root.iter("test_depend")}
    assert root.findtext("export/build_type") == "ament_python"


def test_console_scripts_list() -> None:
    assert CONSOLE_SCRIPTS["sim"] == "deva_ros.cli.sim:main"
    for node in ("plant", "controller", "reference", "recorder"):
        assert CONSOLE_SCRIPTS[node] == f"deva_ros.nodes.entry_points:{node}"
    for tool in ("bringup", "analyze", "repair", "replay", "rerun", "sweep", "identify"):
        assert CONSOLE_SCRIPTS[tool] == f"deva_ros.cli.{tool}:main"
    assert len(CONSOLE_SCRIPTS) == 12, sorted(CONSOLE_SCRIPTS)
