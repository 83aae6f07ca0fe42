"""The stability check before a run (deva_ros.control.margins): the sampled-data closed loop's
spectral radius against the rule of thumb, against simulation, and in ``sim`` (in the
controller node over DDS: test/integration/test_margins_ros.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from deva_ros.cli import sim
from deva_ros.config_files import with_overrides
from deva_ros.control import margins
from deva_ros.control.params import ControllerParams
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_names
from deva_ros.sim.closed_loop import run_closed_loop

T = 1e-3  # s, the default control period


def _margin(m: float, b: float, bandwidth_hz: float, **overrides: object) -> margins.Margin:
    p = with_overrides(ControllerParams(), {"mass": m, **overrides})
    return margins.check(p, (50.0, 50.0), (b, b), bandwidth_hz)


def boundary(b: float, bandwidth_hz: float, **overrides: object) -> float:
    """The smallest stable m [kg] at damping b (bisection on the check)."""
    lo, hi = 1e-4, 0.1
    for _ in range(22):  # (to 1e-4 relative)
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if _margin(mid, b, bandwidth_hz, **overrides).stable else (mid, hi)
    return hi


def test_ideal_supply_gives_the_rule_of_thumb() -> None:
    """With an ideal supply the damping term's sampled-data bound is b T / m < 2 (MODEL.md
    §5): the check's boundary is within 2 % of it (the films' stiffness and the observer move
    it a little), for b from 5 to 50 N s/m."""
    for b in (5.0, 10.0, 50.0):
        bound = b * T / boundary(b, math.inf)
        assert bound == pytest.approx(2.0, rel=0.02), b


def test_supply_lag_widens_the_bound() -> None:
    """The default 500 Hz supply lag keeps the loop stable beyond b T / m = 2 (to ~3.7): at
    b T / m = 2.2 the ideal supply diverges, the real one does not."""
    m = 10.0 * T / 2.2
    assert not _margin(m, 10.0, math.inf).stable
    lagged = _margin(m, 10.0, 500.0)
    assert lagged.stable and not lagged.small
    assert 3.4 < 10.0 * T / boundary(10.0, 500.0) < 4.0


def test_modes_at_the_unit_circle() -> None:
    """A slow mode at |lambda| = 1 to rounding (an integrator) is no margin; one just outside
    (1 + 1e-6) or a fast one outside counts."""
    assert margins.radii(np.diag([1.0 + 1e-15, 0.5]))[1] == pytest.approx(0.5)
    assert margins.radii(np.diag([1.0 + 1e-6, 0.5]))[1] == pytest.approx(1.0 + 1e-6)
    assert margins.radii(np.diag([1.0, -1.0]))[1] == pytest.approx(1.0)


def test_refuses_m_0001_on_fig8(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """m = 0.001 kg on fig8 (b T / m = 10): refused with the reason, exit 2, nothing run."""
    sc = load_scenario("fig8", {"controller.mass": 0.001, "plant.mass": 0.001})
    margin = margins.scenario_margin(sc)
    assert not margin.stable and margin.radius > 2.0
    assert margin.b_T_over_m == pytest.approx(10.0)
    out = tmp_path / "out"
    status = sim.main(["--scenario", "fig8", "--out", str(out), "--set", "controller.mass=0.001",
                       "--set", "plant.mass=0.001", "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1, err
    assert "diverge" in err and "b T / m = 10" in err and "--allow-unstable" in err, err
    assert not (out / "fig8_bag").exists()


def test_warns_near_the_bound(capsys: pytest.CaptureFixture[str]) -> None:
    """Near b T / m = 2 with an ideal supply, and near the lagged bound with the default
    supply, the check warns (stable, radius > 0.98) and gives b T / m; 10 % away it does
    not."""
    near = _margin(10.0 * T / 1.99, 10.0, math.inf)
    assert near.stable and near.small, near.text
    assert "small stability margin" in near.text and "b T / m = 1.99" in near.text
    assert not _margin(10.0 * T / 1.8, 10.0, math.inf).small
    m_star = boundary(10.0, 500.0)
    assert _margin(1.002 * m_star, 10.0, 500.0).small
    assert not _margin(1.1 * m_star, 10.0, 500.0).small
    sc = load_scenario("fig8", {"controller.mass": 1.002 * m_star, "plant.mass": 1.002 * m_star})
    line = sim.check_margin(sc)
    err = capsys.readouterr().err
    assert "sim: warning: small stability margin" in err and "b T / m = 3.6" in err, err
    assert line.startswith("margin: small stability margin")


def test_a_loop_only_the_lag_holds_warns_of_the_slew_limit(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """fig10 (DOB predicted) at b T / m = 2 from a 2 mm offset: predicted stable with the
    500 Hz lag, unstable with an ideal supply, and it diverges in simulation (slew-limited
    steps): the check says so; at b T / m = 1.5 it does not (and that run settles)."""
    sc = load_scenario("fig10", {"b.offset": 200.0, "plant.initial_delta": 0.002,
                                 "duration": 0.2})  # fmt: skip
    margin = margins.scenario_margin(sc)
    assert margin.stable and margin.lag_held and margin.slew_caveat
    assert margin.slew_step == pytest.approx(2e6 / (2.0 * math.pi * 500.0))
    line = sim.check_margin(sc)
    assert "637 V per period (slew limit)" in line and "can diverge" in capsys.readouterr().err
    assert run_closed_loop(sc).columns["controller_infeasible"].mean() > 0.5
    calm = load_scenario("fig10", {"b.offset": 150.0, "plant.initial_delta": 0.002,
                                   "duration": 0.2})  # fmt: skip
    assert not margins.scenario_margin(calm).slew_caveat
    sim.check_margin(calm)
    assert capsys.readouterr().err == ""
    assert run_closed_loop(calm).columns["controller_infeasible"].sum() == 0


def test_accepts_the_shipped_scenarios() -> None:
    """Every shipped closed-loop scenario is stable with margin (radius <= 0.98)."""
    for name in scenario_names():
        sc = load_scenario(name)
        if isinstance(sc, ClosedLoopScenario):
            margin = margins.scenario_margin(sc)
            assert margin.stable and not margin.small, f"{name}: {margin.text}"
            sim.check_margin(sc)  # no ConfigError


def _simulated_stable(m: float, b: float, **controller: object) -> bool:
    """A short fig8-like run (0.5 mm step at 0.1 s) settles: no infeasible period and the
    commands steady (< 10 V per period) over the last 0.3 s."""
    sc = load_scenario("fig8", {
        "controller.mass": m, "plant.mass": m, "duration": 1.0, "b.offset": b,
        "delta_d.step_times": [0.1], "delta_d.step_values": [0.0005],
        "external_force.step_times": [], "external_force.step_values": [],
        **{f"controller.{k}": v for k, v in controller.items()},
    })  # fmt: skip
    c = run_closed_loop(sc).columns
    tail = c["t"] > 0.7
    steps = np.abs(np.diff(np.column_stack([c["V1_command"], c["V2_command"]])[tail], axis=0))
    return bool(c["controller_infeasible"].sum() == 0 and steps.max() < 10.0)


DOB_ON = {"dob_enabled": True, "dob_gain": 100.0}


@pytest.mark.parametrize(
    ("b", "controller"),
    [(5.0, {}), (20.0, {}), (5.0, DOB_ON), (20.0, DOB_ON), (5.0, DOB_ON | {"dob_predict": False})],
    ids=["b5", "b20", "b5-dob", "b20-dob", "b5-dob-held"],
)
def test_prediction_agrees_with_simulation(b: float, controller: dict[str, object]) -> None:
    """Over a grid of m (0.6 to 1.6 times the predicted boundary m*, none within 2 % of it),
    DOB off and on (its estimate predicted one period ahead, and held): predicted stable <=>
    the simulated loop settles. The 500 Hz supply lag moves m* by ~45 % and the DOB's
    prediction by ~6 % (b T / m* = 3.46 with it, 3.69 held, b = 5): a model without either
    mispredicts a point."""
    m_star = boundary(b, 500.0, **controller)
    for factor in (0.6, 0.9, 0.97, 1.03, 1.1, 1.6):
        m = factor * m_star
        predicted = _margin(m, b, 500.0, **controller).stable
        assert predicted == (factor > 1.0)
        assert _simulated_stable(m, b, **controller) == predicted, (b, m, factor)


def test_cache_checks_a_sine_impedance_once_per_cell() -> None:
    """The controller node's per-message check (MarginCache) on a sine S_d of 25-50 N/m at
    1 kHz (2 000 messages, 0.5 Hz over 2 s): every one accepted, with a check per 1 % cell
    visited (ln 2 / ln 1.01 = 70 cells), not per message; kept results are bounded."""
    p = with_overrides(ControllerParams(), {"mass": 0.1})
    cache = margins.MarginCache(p, 500.0)
    t = np.arange(2000) * T
    for s in 37.5 + 12.5 * np.sin(2.0 * math.pi * 0.5 * t):
        assert cache(float(s), 10.0).stable
    assert 60 <= cache.checks <= 72 and len(cache) == cache.checks
    small = margins.MarginCache(p, 500.0, size=8)
    for s in np.geomspace(1.0, 1e3, 50):
        small(float(s), 10.0)
    assert len(small) == 8 and small.checks == 50


def test_cache_is_exact_near_the_bound() -> None:
    """Within 0.5 % of the bound in b (m = 0.1 kg, 500 Hz supply) the cached check gives the
    exact check's verdict: the 1 % cell around a stable b below the bound holds unstable
    corners, so that b is checked alone."""
    p = with_overrides(ControllerParams(), {"mass": 0.1})
    lo, hi = 100.0, 1000.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _margin(0.1, mid, 500.0).stable else (lo, mid)
    assert 3.4 < lo * T / 0.1 < 3.5  # (3.46)
    cache = margins.MarginCache(p, 500.0)
    for factor in (0.98, 0.995, 0.999, 1.001, 1.005, 1.02):
        assert cache(50.0, factor * lo).stable == (factor < 1.0), factor
    assert not cache(50.0, 1.001 * lo).stable  # (kept)


def test_sweep_member_reruns_a_member_predicted_unstable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``sweep --member`` re-runs a member the check predicts unstable (fig8 at b = 60 N s/m,
    m = 0.01 kg: b T / m = 6) as the sweep ran it: exit 0, the bag written, the margin warned
    about (no refusal pointing to a flag sweep lacks)."""
    from deva_ros.cli import sweep as sweep_cli
    from deva_ros.sweep.spec import SweepSpec, build, plan_chunks
    from deva_ros.sweep.store import ResultsFolder, new_record

    spec = SweepSpec("fig8", sets=("duration=0.3", "controller.mass=0.01", "plant.mass=0.01"),
                     grids=("b.offset=10,60",), record_every=5)  # fmt: skip
    built = build(spec)
    assert [margins.scenario_margin(m).stable for m in built.members] == [True, False]
    ResultsFolder(tmp_path / "sw").write_record(
        new_record(built, plan_chunks(built.members, 2), 2)
    )
    status = sweep_cli.main(["--member", str(tmp_path / "sw"), "1", "--out", str(tmp_path / "m")])
    out, err = capsys.readouterr()
    assert status == 0, err
    assert "sim: warning: unstable" in err and "b T / m = 6" in err, err
    assert (tmp_path / "m" / "fig8_member1_bag").is_dir() and "margin: unstable" in out
