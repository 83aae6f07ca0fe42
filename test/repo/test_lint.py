"""The repository passes ``ruff check``, ``ruff format --check`` and mypy (all configured in
pyproject.toml), and no package module is long without saying why."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
PACKAGE = REPO_ROOT / "deva_ros"
MAX_LINES = 450  # beyond: the module docstring has a line "Long because: ..."
PARAMS_MAX_LINES = 250  # params.py is the framework only; the sets live beside their owners


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=" ".join)
def test_ruff(command: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ruff", *command, "--no-cache", "."],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, f"ruff {' '.join(command)} failed:\n{proc.stdout}{proc.stderr}"


def test_mypy() -> None:
    """mypy over deva_ros/ as configured (strict for the science core); its cache is
    .mypy_cache/ (a fresh clone starts without one)."""
    proc = subprocess.run(
        [sys.executable, "-m", "mypy"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, f"mypy failed:\n{proc.stdout}{proc.stderr}"


def long_modules_without_reason(package: Path = PACKAGE) -> list[str]:
    """Modules of more than MAX_LINES lines whose docstring has no line "Long because: ..."."""
    missing = []
    for path in sorted(package.rglob("*.py")):
        name = path.relative_to(package).as_posix()
        text = path.read_text(encoding="utf-8")
        if len(text.splitlines()) <= MAX_LINES:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not any(line.startswith("Long because: ") for line in doc.splitlines()):
            missing.append(f"{name} ({len(text.splitlines())} lines)")
    return missing


def test_long_modules_say_why() -> None:
    assert long_modules_without_reason() == [], "add a 'Long because: ...' docstring line"
    params = len((PACKAGE / "params.py").read_text(encoding="utf-8").splitlines())
    assert params < PARAMS_MAX_LINES, f"params.py: {params} lines (a set belongs to its owner)"


def test_long_module_check_finds_a_long_module(tmp_path: Path) -> None:
    (tmp_path / "short.py").write_text('"""Short."""\n')
    long_body = "x = 1\n" * MAX_LINES
    (tmp_path / "long.py").write_text(f'"""Long."""\n{long_body}')
    (tmp_path / "said.py").write_text(f'"""Long.\n\nLong because: a reason.\n"""\n{long_body}')
    assert long_modules_without_reason(tmp_path) == [f"long.py ({MAX_LINES + 1} lines)"]
