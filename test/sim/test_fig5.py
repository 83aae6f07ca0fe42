"""Paper Fig 5: force-position curves of the open-loop actuator (MODEL.md §7)."""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from deva_ros.cli import sim
from deva_ros.physics.films import FilmModel
from deva_ros.physics.imposed_motion import imposed_motion_force
from deva_ros.physics.params import FilmParams
from deva_ros.scenarios import ForcePositionScenario, load_scenario
from deva_ros.sim.force_position import (
    CSV_COLUMNS,
    curve_metrics,
    run_curve,
    run_force_position,
)

V = 6700.0


@pytest.fixture(scope="module")
def fig5() -> ForcePositionScenario:
    return load_scenario("fig5")


@pytest.fixture(scope="module")
def metrics(fig5: ForcePositionScenario) -> dict[tuple[float, float, float], object]:
    return {(c.frequency_hz, c.v1, c.v2): curve_metrics(c) for c in run_force_position(fig5)}


def test_shipped_scenario_is_the_papers(fig5: ForcePositionScenario) -> None:
    assert fig5.amplitude == 0.04
    assert fig5.frequencies_hz == (0.001, 0.5)
    assert fig5.voltage_sets == [(0.0, 0.0), (V, 0.0), (0.0, V)]
    assert fig5.cycles >= 5
    assert fig5.plant.mass == 0.0


def test_slow_curve_slope_is_the_quasi_static_stiffness(metrics: dict) -> None:
    """1 mHz is nearly elastic: the slope near 0 is dFin/ddelta(0) (about 280 N/m)."""
    k_in = FilmModel(FilmParams()).f_in_with_slope(0.0)[1]
    slope = metrics[(0.001, 0.0, 0.0)].slope_at_zero
    assert slope == pytest.approx(k_in, rel=0.01)
    assert 270.0 < k_in < 290.0


def test_loop_areas_fast_is_hysteretic_slow_is_tiny_and_negative(metrics: dict) -> None:
    slow = metrics[(0.001, 0.0, 0.0)].loop_area
    fast = metrics[(0.5, 0.0, 0.0)].loop_area
    assert -1e-3 < slow < 0.0  # c2 < 0: g(t) dips below c0, not passive at very low f
    assert fast > 0.05
    assert 100.0 < fast / abs(slow) < 1000.0  # "hundreds of times"


@pytest.mark.parametrize("frequency", [0.001, 0.5])
def test_small_amplitude_loop_area_matches_linear_theory(frequency: float) -> None:
    """For small A: area = pi A^2 K Im H(j w), H = 1 + sum_k (c_k/c0) j w / (j w + v_k)."""
    p = FilmParams()
    films = FilmModel(p)
    amplitude = 1e-3
    scenario = ForcePositionScenario(amplitude=amplitude, samples_per_cycle=4000)
    curve = run_curve(films, scenario, frequency, 0.0, 0.0)
    w = 2.0 * math.pi * frequency
    h = 1.0 + sum(c / p.c0 * 1j * w / (1j * w + v) for c, v in ((p.c1, p.v1), (p.c2, p.v2)))
    k_in = films.f_in_with_slope(0.0)[1]
    expected = math.pi * amplitude**2 * k_in * h.imag
    assert curve_metrics(curve).loop_area == pytest.approx(expected, rel=0.02)


def test_voltage_shifts_curve_by_alpha_d_v_squared(metrics: dict, fig5) -> None:
    """At delta = 0 the force differs from the unpowered one by -alpha d V1^2 / +alpha d V2^2."""
    films = FilmModel(fig5.plant.films)
    off, on1, on2 = (run_curve(films, fig5, 0.5, v1, v2) for v1, v2 in fig5.voltage_sets)
    zero = np.flatnonzero(np.isclose(off.delta, 0.0, atol=1e-15))
    assert len(zero) >= fig5.cycles
    shift = films.alpha * films.d * V**2
    np.testing.assert_allclose(on1.force[zero] - off.force[zero], -shift, rtol=1e-9)
    np.testing.assert_allclose(on2.force[zero] - off.force[zero], shift, rtol=1e-9)
    assert shift == pytest.approx(1.335, rel=0.01)
    slow_shift = metrics[(0.001, V, 0.0)].slope_at_zero - metrics[(0.001, 0.0, 0.0)].slope_at_zero
    assert slow_shift == pytest.approx(-2.0 * films.alpha * V**2 / 2.0, rel=0.02)


def test_purely_elastic_films_have_no_loop() -> None:
    """Energy check: with V = 0 and no viscous terms (c0 = 1) the loop area tends to 0."""
    elastic = FilmParams(c0=1.0, c1=0.0, c2=0.0)
    scenario = ForcePositionScenario()
    curve = run_curve(FilmModel(elastic), scenario, 0.5, 0.0, 0.0)
    assert abs(curve_metrics(curve).loop_area) < 1e-9
    viscous = curve_metrics(run_curve(FilmModel(FilmParams()), scenario, 0.5, 0.0, 0.0))
    assert viscous.loop_area > 0.05


def test_imposed_motion_force_matches_ode_solution() -> None:
    """The first-order-hold recursion equals a tight solve_ivp of Eq 14 with Eq 15 + Eq 20."""
    films = FilmModel(FilmParams())
    t = np.linspace(0.0, 4.0, 8001)
    delta_of = lambda s: 0.03 * np.sin(2 * math.pi * 0.5 * s) + 0.004 * s  # noqa: E731
    force = imposed_motion_force(films, t, delta_of(t), 3000.0, 1000.0)

    def rhs(s: float, g: np.ndarray) -> list[float]:
        fin = films.f_in(delta_of(s))
        return [-v * gk + b * fin for gk, b, v in zip(g, films.B, films.v_rates, strict=True)]

    sol = solve_ivp(rhs, (0.0, 4.0), [0.0, 0.0], t_eval=t, rtol=1e-12, atol=1e-14)
    delta = delta_of(t)
    reference = (
        sol.y.sum(axis=0) + films.D * films.f_in(delta) + films.f_em(delta, 3000.0**2, 1000.0**2)
    )
    np.testing.assert_allclose(force, reference, rtol=1e-6, atol=1e-6)  # N, ~1e-7 of range


def test_sim_cli_writes_csv_png_and_table(tmp_path, capsys) -> None:
    out = tmp_path / "fig5"
    status = sim.main(["--scenario", "fig5", "--out", str(out), "--set", "samples_per_cycle=200"])
    assert status == 0
    table = capsys.readouterr().out
    assert "loop area" in table and table.count("\n") >= 8
    assert (out / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "fig5.csv").open(encoding="utf-8") as stream:
        rows = list(csv.reader(stream))
    assert tuple(rows[0]) == CSV_COLUMNS
    scenario = replace(load_scenario("fig5"), samples_per_cycle=200)
    n_curves = len(scenario.frequencies_hz) * len(scenario.voltage_sets)
    assert len(rows) - 1 == n_curves * (scenario.cycles * 200 + 1)
    first = dict(zip(CSV_COLUMNS, map(float, rows[1]), strict=True))
    assert first == {"frequency_hz": 0.001, "V1": 0.0, "V2": 0.0, "t": 0.0, "delta": 0.0,
                     "force": 0.0}  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", "fig5", "--set", "amplitude=-1"], "amplitude: must be > 0"),
        (["--scenario", "fig5", "--set", "plant.films.bogus=1"], "plant.films.bogus: unknown"),
        (["--scenario", "fig5", "--set", "cycles"], "expected key=value"),
    ],
)
def test_sim_cli_user_mistakes_are_one_line(tmp_path, capsys, args, message) -> None:
    assert sim.main([*args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1 and "Traceback" not in err
