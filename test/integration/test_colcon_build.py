"""A real colcon build of a copy of the source tree, as a ROS workspace builds it: the ament
index, the installed modules, config and executables (each one's --help in a fresh process).
In the multi-process tier: colcon, then a process per executable (~15 s)."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]
REPO_ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "deva_ros"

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


def _run(
    args: list[str], cwd: Path, env: dict[str, str], timeout: float = _EXE_TIMEOUT_S
) -> subprocess.CompletedProcess[str]:
    """``args`` in a fresh process (no stdin), its output captured as text; not checked."""
    return subprocess.run(args, cwd=cwd, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=timeout, check=False)  # fmt: skip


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
    proc = _run(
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
        tmp_path,
        env,
        timeout=_COLCON_TIMEOUT_S,
    )
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"

    prefix = install_base / PACKAGE
    site_packages = sorted(prefix.glob("lib/python3*/site-packages"))
    assert len(site_packages) == 1, site_packages
    run_env = {**env, "AMENT_PREFIX_PATH": str(prefix), "PYTHONPATH": str(site_packages[0])}

    # The ament index resolves the package to the install prefix.
    found = _run(
        [
            sys.executable,
            "-c",
            "from ament_index_python.packages import get_package_prefix;"
            f"print(get_package_prefix({PACKAGE!r}))",
        ],
        tmp_path,
        run_env,
    )
    assert found.returncode == 0, found.stderr
    assert Path(found.stdout.strip()) == prefix

    # The installed copy of the code is the one imported, not the source tree.
    imported = _run(
        [sys.executable, "-c", "import deva_ros.cli.repair as m; print(m.__file__)"],
        tmp_path,
        run_env,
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

    # Each console script of the installed distribution is an executable in lib/deva_ros
    # (where `ros2 run` looks), and runs.
    (dist,) = importlib.metadata.distributions(name=PACKAGE, path=[str(site_packages[0])])
    scripts = {e.name for e in dist.entry_points if e.group == "console_scripts"}
    assert {"plant", "controller", "recorder", "reference", "sim"} <= scripts, scripts
    assert {p.name for p in (prefix / "lib" / PACKAGE).iterdir()} == scripts
    for exe in sorted(scripts):
        path = prefix / "lib" / PACKAGE / exe
        assert path.is_file(), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} not executable"
        ran = _run([str(path), "--help"], tmp_path, run_env)
        assert ran.returncode == 0, f"{exe} --help: {ran.returncode}\n{ran.stdout}{ran.stderr}"
        assert "usage" in ran.stdout.lower(), f"{exe} --help printed:\n{ran.stdout}"

    # The installed package finds its scenarios through the ament index (share/deva_ros).
    located = _run([sys.executable, "-c", "from deva_ros.scenarios import scenario_path;"
                    "print(scenario_path('fig8'))"], tmp_path, run_env)  # fmt: skip
    assert located.returncode == 0, located.stderr
    assert Path(located.stdout.strip()) == share / "config" / "scenarios" / "fig8.yaml"
