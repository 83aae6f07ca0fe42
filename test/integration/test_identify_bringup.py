"""``identify`` on the recorder's bag of a lockstep ``bringup`` run (plant, controller and
reference as processes over DDS): read like sim's bag, the same parameters found."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deva_ros.cli import identify as identify_cli
from deva_ros.identify.model import value_of
from deva_ros.physics.params import PlantParams

# as for sim's closed-loop bag (test/identify/test_identify.py): the plant holds F_int over
# each period; the model takes the load cell's samples as a smooth force (~1 % of C1)
CLOSED_LOOP_TOLERANCE = 0.02


@pytest.mark.integration
def test_a_bringup_bag_is_identified(tmp_path: Path, domain: int) -> None:
    """The recorder's bag of a lockstep bringup run (processes over DDS) is read like sim's
    (its commands paired with the positions in order: the recorder's log times follow
    /clock): identify exits 0 and finds C1, chi and m as from sim's bag (to 2 %)."""
    import os
    import subprocess
    import sys

    sets = {"duration": 2.5, "external_force.step_times": [0.4, 0.9, 1.4, 45.0],
            "delta_d.step_times": [1.8]}  # fmt: skip
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    ran = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.bringup", "--scenario", "fig8", "--mode",
         "lockstep", "--out", str(tmp_path), *args],
        env=dict(os.environ), capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stdout + ran.stderr
    out = tmp_path / "id"
    status = identify_cli.main([str(tmp_path / "fig8_bag"), "--out", str(out),
                                "--params", "C1,chi,m"])  # fmt: skip
    assert status == 0
    result = json.loads((out / "identify.json").read_text(encoding="utf-8"))
    assert result["data"]["command_timing"] == "order"
    for e in result["estimates"]:
        expected = value_of(PlantParams(), e["name"])
        assert e["value"] == pytest.approx(expected, rel=CLOSED_LOOP_TOLERANCE), e["name"]
