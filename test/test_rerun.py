"""``rerun``: the recorded inputs through the offline controller. Unchanged, it reproduces the
recorded commands; with a stiffer S_d the commanded stiffness follows the new value."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from deva_ros.bag.reader import read_topics
from deva_ros.cli.rerun import main

SECONDS = 3.0  # the length of the sim_bag fixture (conftest.py)


def _report(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_unchanged_rerun_reproduces_the_recorded_commands(
    sim_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = _report(capsys, str(sim_bag), "--scenario", "fig8", "--out", str(tmp_path / "a"))
    assert report["compared"] == report["periods"] == round(SECONDS * 1000)
    assert report["V1_max_difference_V"] < 1e-6
    assert report["V2_max_difference_V"] < 1e-6
    assert report["V1_recorded_range_V"][1] > 1000.0  # the run did drive the films


def test_stiffer_S_d_is_what_the_rerun_commands(
    sim_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "b"
    report = _report(capsys, str(sim_bag), "--scenario", "fig8", "--set", "S_d=80",
                     "--out", str(out))  # fmt: skip
    assert report["changes"] == {"S_d": 80}
    assert report["V1_max_difference_V"] > 10.0 or report["V2_max_difference_V"] > 10.0
    state = read_topics(out / "rerun_bag")["controller_state"]
    assert np.all(state["controller_S_d"] == 80.0)
    recorded = read_topics(sim_bag)["controller_state"]
    assert np.all(recorded["controller_S_d"] == 50.0)
    assert (out / "rerun.csv").read_text().count("\n") == report["periods"] + 1


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main([str(tmp_path), "--set", "S_d=-5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "S_d" in err
