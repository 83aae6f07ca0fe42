"""Bags the analysis tests share (made once per session and worker; tests read them, never
change them: copy first)."""

from __future__ import annotations

from pathlib import Path

import pytest

from deva_ros.cli import sim


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag of test/conftest.py's sim_bag (a 3 s fig8 run of ``sim``, every contract topic
    at 1 kHz), made by sim's main() in this process and without its figures: the same bag
    bytes for 3 s less (imports of a fresh process, matplotlib)."""
    out = tmp_path_factory.mktemp("sim_fig8") / "out"
    argv = ["--scenario", "fig8", "--out", str(out), "--set", "duration=3.0", "--no-plots"]
    assert sim.main(argv) == 0
    return out / "fig8_bag"
