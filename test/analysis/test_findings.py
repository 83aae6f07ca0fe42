"""Named findings of a run (deva_ros.analysis.findings): saturation, limit cycles and
divergence are called out with their time spans; the shipped scenarios have none."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deva_ros.analysis.findings import Finding, findings
from deva_ros.cli import sim
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_names
from deva_ros.sim.closed_loop import run_closed_loop


def _findings(name: str, overrides: dict[str, object]) -> list[Finding]:
    sc = load_scenario(name, overrides)
    p = sc.controller
    return findings(run_closed_loop(sc).columns, d=p.films.d, v_max=p.v_max, mass=p.mass)


def test_s_d_500_fig8_is_saturated() -> None:
    """S_d = 500 N/m on fig8 needs >= 13 kV per film: saturated from the first settled
    period (10 time constants of Eq 28: 10 b / S_d = 0.2 s) to the end."""
    found = _findings("fig8", {"S_d.offset": 500.0, "duration": 20.0})
    assert [f.kind for f in found] == ["saturation"], found
    assert found[0].t_start == pytest.approx(0.2, abs=0.01)
    assert found[0].t_end == pytest.approx(20.0, abs=0.01)
    assert "100 %" in found[0].detail


def test_m_0001_forced_past_the_check_is_a_limit_cycle(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """m = 0.001 kg on fig8, run with --allow-unstable: the loop is at rest until the first
    F_int step (5 s) excites it, then a 1 V <-> 10 kV bang-bang limit cycle to the end;
    sim prints it."""
    found = _findings("fig8", {"controller.mass": 0.001, "plant.mass": 0.001,
                               "duration": 8.0})  # fmt: skip
    cycles = [f for f in found if f.kind == "limit cycle"]
    assert len(cycles) == 1, found
    assert cycles[0].t_start == pytest.approx(5.0, abs=0.15)
    assert cycles[0].t_end == pytest.approx(8.0, abs=0.15)
    assert "between 1 V and 10000 V" in cycles[0].detail
    status = sim.main(["--scenario", "fig8", "--out", str(tmp_path), "--set", "duration=6",
                       "--set", "controller.mass=0.001", "--set", "plant.mass=0.001",
                       "--no-plots", "--no-csv", "--allow-unstable"])  # fmt: skip
    out = capsys.readouterr()
    assert status == 0
    assert "sim: warning: unstable" in out.err
    assert "findings (the loop was not tracking):" in out.out
    assert "limit cycle from 5.0" in out.out


def test_no_finding_on_the_shipped_scenarios() -> None:
    for name in scenario_names():
        if isinstance(load_scenario(name), ClosedLoopScenario):
            assert _findings(name, {}) == [], name


def test_divergence_near_the_stroke_and_growth() -> None:
    """Synthetic columns: |delta| beyond 0.9 d, and an error envelope growing 10x."""
    t = np.arange(0.0, 2.0, 1e-3)
    d = 0.02
    delta = np.where(t > 1.5, 0.019, 1e-5 * np.exp(4.0 * t) * np.sin(2 * np.pi * 20 * t))
    zeros = np.zeros_like(t)
    columns = {"t": t, "plant_delta": delta, "delta_d": zeros, "V1_command": zeros + 4e3,
               "V2_command": zeros + 4e3}  # fmt: skip
    found = findings(columns, d=d, v_max=1e4, mass=0.1)
    assert [f.kind for f in found] == ["divergence", "divergence"], found
    grow, stroke = found
    assert "error envelope grew" in grow.detail and grow.t_end <= 1.6
    assert stroke.t_start == pytest.approx(1.5, abs=2e-3) and "19.00 mm" in stroke.detail


def test_analyze_marks_saturated_segments(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """analyze of a sim bag at S_d = 500 N/m: every settled segment of the e_ss table is
    marked saturated (no clean e_ss figure, none in the worst error) and the finding is
    printed; at S_d = 50 (fig8) the segments carry their e_ss and no finding."""
    from deva_ros.cli import analyze

    for s_d, name in ((500.0, "sat"), (50.0, "ok")):
        out = tmp_path / name
        assert sim.main(["--scenario", "fig8", "--out", str(out), "--set", "duration=15",
                         "--set", f"S_d.offset={s_d}", "--no-plots", "--no-csv"]) == 0  # fmt: skip
        capsys.readouterr()
        assert analyze.main([str(out / "fig8_bag"), "--scenario", "fig8"]) == 0
        text = capsys.readouterr().out
        rows = [line for line in text.splitlines() if "-" in line and "  0.000 " in line]
        assert len(rows) == 3, text  # the segments 0-5, 5-12, 12-15 s
        if s_d == 500.0:
            assert all("saturated on 100.0 %" in row for row in rows), rows
            assert "settled, unsaturated segments: n/a" in text
            assert "saturation from 0.200 s to 14.999 s" in text
        else:
            assert not any("saturated" in row for row in rows), rows
            assert "findings: none" in text
