"""``sim``'s exit status tells a simulation that could not go on (1) from a user mistake (2)."""

from __future__ import annotations

from pathlib import Path

import pytest

from deva_ros.cli import sim
from deva_ros.errors import SimulationError


def test_a_simulation_that_cannot_go_on_exits_1_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The implicit stage's SimulationError (deva_ros.physics.plant) is a failed run, exit 1,
    one line on stderr; a bad value of the same command stays a usage error, exit 2."""

    def diverged(*args: object, **kwargs: object) -> str:
        raise SimulationError("implicit stage did not converge at t = 0.500000 s")

    monkeypatch.setattr(sim, "run_closed_loop_case", diverged)
    args = ["--scenario", "fig8", "--out", str(tmp_path / "out"), "--no-plots"]
    assert sim.main(args) == 1
    err = capsys.readouterr().err
    assert err == "sim: error: implicit stage did not converge at t = 0.500000 s\n", err
    assert sim.main([*args, "--set", "duration=-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sim: error: ") and err.count("\n") == 1 and "duration" in err, err
