"""Packaging: package.xml, the entry points, and a real colcon build of an installed copy."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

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

# Folders never copied into the colcon source tree (when git cannot list the files).
_COPY_IGNORE = (
    ".git",
    ".venv",
    ".mypy_cache",
    "out",
    "build",
    "install",
    "log",
    "__pycache__",
    "*.egg-info",
)
_COLCON_TIMEOUT_S = 240.0
_EXE_TIMEOUT_S = 60.0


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
        assert CONSOLE_SCRIPTS[node] == f"deva_ros.nodes.{node}_node:main"
    for tool in ("bringup", "analyze", "repair", "replay", "rerun", "sweep", "identify"):
        assert CONSOLE_SCRIPTS[tool] == f"deva_ros.cli.{tool}:main"
    assert len(CONSOLE_SCRIPTS) == 12, sorted(CONSOLE_SCRIPTS)


def _source_files(root: Path) -> list[Path]:
    """Files of the source tree relative to ``root``: git-tracked plus untracked, not ignored."""
    try:
        proc = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=root,
            capture_output=True,
            check=True,
            timeout=60,
        )
    except (OSError, subprocess.SubprocessError):
        return []
    names = (Path(n) for n in proc.stdout.decode().split("\0") if n)
    return sorted(n for n in names if (root / n).is_file())


def _copy_source(dest: Path) -> None:
    files = _source_files(REPO_ROOT)
    if not files:
        shutil.copytree(REPO_ROOT, dest, ignore=shutil.ignore_patterns(*_COPY_IGNORE))
        return
    for rel in files:
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO_ROOT / rel, dest / rel)


@pytest.mark.slow
def test_colcon_build(tmp_path: Path) -> None:
    src = tmp_path / "src" / PACKAGE
    _copy_source(src)
    install_base = tmp_path / "install"
    env = {**os.environ, "COLCON_HOME": str(tmp_path / "colcon_home")}
    env.pop("AMENT_PREFIX_PATH", None)
    colcon = [
        sys.executable,
        "-c",
        "import sys; from colcon_core.command import main; sys.exit(main())",
    ]
    proc = subprocess.run(
        [
            *colcon,
            "--log-base",
            str(tmp_path / "log"),
            "build",
            "--base-paths",
            str(tmp_path / "src"),
            "--build-base",
            str(tmp_path / "build"),
            "--install-base",
            str(install_base),
        ],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=_COLCON_TIMEOUT_S,
        check=False,
    )
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"

    prefix = install_base / PACKAGE
    site_packages = sorted(prefix.glob("lib/python3*/site-packages"))
    assert len(site_packages) == 1, site_packages
    run_env = {**env, "AMENT_PREFIX_PATH": str(prefix), "PYTHONPATH": str(site_packages[0])}

    # The ament index resolves the package to the install prefix.
    found = subprocess.run(
        [
            sys.executable,
            "-c",
            "from ament_index_python.packages import get_package_prefix;"
            f"print(get_package_prefix({PACKAGE!r}))",
        ],
        cwd=tmp_path,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=_EXE_TIMEOUT_S,
        check=False,
    )
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()) == prefix

    # The installed copy of the code is the one imported, not the source tree.
    imported = subprocess.run(
        [sys.executable, "-c", "import deva_ros.cli.repair as m; print(m.__file__)"],
        cwd=tmp_path,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=_EXE_TIMEOUT_S,
        check=False,
    )
    assert imported.returncode == 0, imported.stderr
    assert Path(imported.stdout.strip()).is_relative_to(site_packages[0])

    # Every module of the source is installed (a sub-package without __init__.py is not).
    source = {p.relative_to(src) for p in (src / PACKAGE).rglob("*.py")}
    installed = {
        p.relative_to(site_packages[0]) for p in (site_packages[0] / PACKAGE).rglob("*.py")
    }
    assert source <= installed, f"not installed: {sorted(map(str, source - installed))}"

    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    assert (prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    # Every (non-hidden) file of the config/ tree colcon was given, sub-folders kept.
    for path in sorted((src / "config").rglob("*")):
        rel = path.relative_to(src)
        if path.is_file() and not any(part.startswith(".") for part in rel.parts):
            assert (share / rel).is_file(), f"{rel} is not installed"

    for exe in sorted(CONSOLE_SCRIPTS):
        path = prefix / "lib" / PACKAGE / exe
        assert path.is_file(), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} not executable"
        ran = subprocess.run(
            [str(path), "--help"],
            cwd=tmp_path,
            env=run_env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=_EXE_TIMEOUT_S,
            check=False,
        )
        assert ran.returncode == 0, f"{exe} --help: {ran.returncode}\n{ran.stdout}{ran.stderr}"
        assert "usage" in ran.stdout.lower(), f"{exe} --help printed:\n{ran.stdout}"

    # The installed package finds its scenarios through the ament index (share/deva_ros).
    located = subprocess.run(
        [sys.executable, "-c", "from deva_ros.scenarios import scenario_path;"
         "print(scenario_path('fig8'))"],
        cwd=tmp_path,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=_EXE_TIMEOUT_S,
        check=False,
    )  # fmt: skip
    assert located.returncode == 0, located.stderr
    assert Path(located.stdout.strip()) == share / "config" / "scenarios" / "fig8.yaml"
