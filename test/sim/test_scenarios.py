"""The paper's closed-loop scenarios (Figs 6, 7, 8, 10; MODEL.md §5-7), simulated offline.

Each scenario runs once per module (fixtures below) and is reused by every test; durations are
cut where the assertion allows. Symbols: e = delta - delta_d, Eq 28: m e'' + b e' + S_d e = F_int,
"raised" = the admissibility raise is active (controller_S_c > S_d).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
import scipy.linalg
from numpy.typing import NDArray

from deva_ros.config_files import to_yaml
from deva_ros.physics.films import FilmModel
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.closed_loop import expm_stack, ideal_response, run_closed_loop

Columns = dict[str, NDArray[np.float64]]
EPS = sys.float_info.epsilon
U_MIN_VOLTS = 1.0  # u_min = (1 V)^2 (Eq 31)
FIG8_DURATION = 40.0  # s: every F_int segment before the 30 s step, and 10 s after it
FIG8_STEP = 30.0  # s, the abrupt 8 mm step of delta_d in fig8.yaml
FIG67_DURATION = 24.0  # s: S_d high (2-8 s, 21-24 s) and low (12-19 s), steps at 2, 12, 22 s
FIG10_DURATION = 35.0  # s: all F_int steps before 30 s and the fast transient of the step


class Run(NamedTuple):
    """A finished closed-loop run with its Eq 28 reference response."""

    scenario: ClosedLoopScenario
    c: Columns
    ideal: NDArray[np.float64]  # delta_ideal [m], ideal_response with the controller's mass


def _closed_loop(name: str, overrides: dict[str, Any]) -> ClosedLoopScenario:
    """A closed-loop scenario with overrides."""
    scenario = load_scenario(name, overrides)
    assert isinstance(scenario, ClosedLoopScenario)
    return scenario


def _run(name: str, overrides: dict[str, Any]) -> Run:
    """Simulate a scenario once and attach its Eq 28 response."""
    scenario = _closed_loop(name, overrides)
    columns = run_closed_loop(scenario).columns
    return Run(scenario, columns, ideal_response(columns, mass=scenario.controller.mass))


def _segments(scenario: ClosedLoopScenario) -> list[tuple[float, float]]:
    """Intervals of constant F_int and delta_d (from the profiles' step times)."""
    cuts = {0.0, scenario.duration}
    for t in (*scenario.external_force.step_times, *scenario.delta_d.step_times):
        if 0.0 < t < scenario.duration:
            cuts.add(t)
    edges = sorted(cuts)
    return list(itertools.pairwise(edges))


def _tail(t: NDArray[np.float64], a: float, b: float, fraction: float = 0.2) -> NDArray[np.bool_]:
    """Samples in the last ``fraction`` of [a, b) (half a period kept clear of b)."""
    return (t >= b - fraction * (b - a)) & (t < b - 5e-4)


def _raised(c: Columns) -> NDArray[np.bool_]:
    """Periods where the co-contraction is above S_d (raise active)."""
    return c["controller_S_c"] > c["S_d_command"] * (1.0 + 1e-6)


def _at_u_min(c: Columns) -> NDArray[np.bool_]:
    """Periods where one command is 1 V.

    The split subtracts terms of the size of the other input's u (up to ~6.5e7 V^2), so an
    input at u_min = 1 V^2 carries a rounding error of a few eps * u_max; we allow 2 eps u_max.
    """
    u_max = float(np.max(np.maximum(c["V1_command"], c["V2_command"]))) ** 2
    tol = 2.0 * EPS * u_max
    dev = np.minimum(np.abs(c["V1_command"] - 1.0), np.abs(c["V2_command"] - 1.0))
    return dev <= tol


def _rms(x: NDArray[np.float64]) -> float:
    """Root mean square."""
    return float(np.sqrt(np.mean(np.square(x))))


def _decay_time(run: Run, t_step: float, t_end: float) -> float:
    """Time after a reference step until |e| first falls below |e(t_step)| / e [s]."""
    t = run.c["t"]
    m = (t >= t_step - 5e-4) & (t < t_end - 5e-4)
    e = run.c["plant_delta"][m] - run.c["delta_d"][m]
    below = np.abs(e) < abs(e[0]) / np.e
    assert below.any(), f"e did not decay to 1/e within {t_end - t_step:g} s of {t_step:g} s"
    return float(t[m][np.argmax(below)] - t_step)


def test_expm_stack_equals_scipy_for_every_norm() -> None:
    """The batched matrix exponential of ideal_response: Eq 28's error dynamics
    [[0, 1, 0], [-S/m, -b/m, 1/m], [0, 0, 0]] h, norms from 0.03 to 3e4 (up to 16 squarings)."""
    rng = np.random.default_rng(7)
    S, b = rng.uniform(0.1, 500.0, 40), rng.uniform(0.1, 100.0, 40)
    for mass, h in ((0.02, 1e-3), (0.001, 1e-3), (0.001, 0.05)):
        a = np.zeros((40, 3, 3))
        a[:, 0, 1], a[:, 1, 0], a[:, 1, 1], a[:, 1, 2] = 1.0, -S / mass, -b / mass, 1.0 / mass
        want = np.stack([scipy.linalg.expm(x * h) for x in a])
        np.testing.assert_allclose(
            expm_stack(a * h), want, rtol=1e-10, atol=1e-12 * np.abs(want).max()
        )


# --- runs (each once per module) -------------------------------------------------------------


@pytest.fixture(scope="module")
def fig8() -> Run:
    """Fig 8, co_contraction (default), cut to 40 s."""
    return _run("fig8", {"duration": FIG8_DURATION})


@pytest.fixture(scope="module")
def fig8_paper_sigma() -> Run:
    """Fig 8 with Eq 32 as printed, 3 s past the step."""
    return _run("fig8", {"duration": 33.0, "controller.admissibility": "paper_sigma"})


@pytest.fixture(scope="module")
def fig8_stiffness() -> Run:
    """Fig 8 with the 'stiffness' raise, 5 s past the step."""
    return _run("fig8", {"duration": 35.0, "controller.admissibility": "stiffness"})


@pytest.fixture(scope="module")
def fig6() -> Run:
    """Fig 6 (b = 50 N s/m), cut to 24 s."""
    return _run("fig6", {"duration": FIG67_DURATION})


@pytest.fixture(scope="module")
def fig7() -> Run:
    """Fig 7 (b = 10 N s/m), cut to 24 s."""
    return _run("fig7", {"duration": FIG67_DURATION})


@pytest.fixture(scope="module")
def fig10_on() -> Run:
    """Fig 10 (model mismatch, DOB on), cut to 35 s."""
    return _run("fig10", {"duration": FIG10_DURATION})


@pytest.fixture(scope="module")
def fig10_off() -> Run:
    """Fig 10 with the DOB off."""
    return _run("fig10", {"duration": FIG10_DURATION, "controller.dob_enabled": False})


# --- Fig 8: steady error F_int / S_d, raise after the step ---------------------------------

FIG8_SEGMENTS = _segments(_closed_loop("fig8", {"duration": FIG8_DURATION}))


def test_fig8_segments_cover_both_sides_of_the_step() -> None:
    """The shipped profiles give constant-F_int segments before and after the 30 s step."""
    assert (20.0, FIG8_STEP) in FIG8_SEGMENTS
    assert (FIG8_STEP, FIG8_DURATION) in FIG8_SEGMENTS
    assert len(FIG8_SEGMENTS) == 5


@pytest.mark.parametrize("segment", FIG8_SEGMENTS, ids=lambda s: f"{s[0]:g}-{s[1]:g}s")
def test_fig8_steady_error_is_F_int_over_S_d(fig8: Run, segment: tuple[float, float]) -> None:
    """Last 20 % of each segment: e = F_int / S_d to 1 % (1e-5 m where F_int = 0)."""
    c = fig8.c
    m = _tail(c["t"], *segment)
    f_int, s_d = c["plant_F_int"][m], c["S_d_command"][m]
    assert np.ptp(f_int) == 0.0 and np.ptp(s_d) == 0.0
    expected = float(f_int[0] / s_d[0])
    e = c["plant_delta"][m] - c["delta_d"][m]
    tol = 0.01 * abs(expected) if expected else 1e-5
    assert np.max(np.abs(e - expected)) <= tol, (segment, expected, e.min(), e.max())


def test_fig8_steady_errors_are_not_trivial(fig8: Run) -> None:
    """At least four segments have F_int != 0 (offsets of 1-2 mm)."""
    offsets = []
    for a, b in FIG8_SEGMENTS:
        m = _tail(fig8.c["t"], a, b)
        offsets.append(float(np.mean(fig8.c["plant_delta"][m] - fig8.c["delta_d"][m])))
    assert sum(abs(o) > 5e-4 for o in offsets) >= 4, offsets


def test_fig8_raise_only_after_the_step_with_one_input_at_u_min(fig8: Run) -> None:
    """No raise before 30 s; after it S_c > S_d nearly all the time, one command at 1 V."""
    c, raised = fig8.c, _raised(fig8.c)
    before, after = c["t"] < FIG8_STEP, c["t"] >= FIG8_STEP
    assert not raised[before].any()
    np.testing.assert_allclose(c["controller_S_c"][before], c["S_d_command"][before], rtol=1e-9)
    assert raised[after].mean() > 0.9
    assert np.max(c["controller_S_c"] - c["S_d_command"]) > 20.0  # N/m (about 42)
    assert _at_u_min(c)[raised].all()
    assert not _at_u_min(c)[~raised].any()


def test_fig8_voltages_admissible_and_no_fault(fig8: Run) -> None:
    """co_contraction: commands in [1 V, v_max] always; no supply fault, nothing infeasible."""
    c, v_max = fig8.c, fig8.scenario.controller.v_max
    volts = np.concatenate([c["V1_command"], c["V2_command"]])
    assert volts.min() >= U_MIN_VOLTS
    assert volts.max() <= v_max
    assert volts.max() > 7000.0  # the 10 mm output needs ~8 kV: the bound is not idle
    assert not c["plant_fault"].any()
    assert not c["controller_infeasible"].any()


def test_fig8_co_contraction_keeps_eq28(fig8: Run) -> None:
    """delta follows the exact Eq 28 response, also through the raise after the step.

    1e-4 m is 1.25 % of the 8 mm step: the ideal response applies F_em* instantly, the plant
    gets it through the HV supply's lag and the observer's velocity estimate.
    """
    dev = fig8.c["plant_delta"] - fig8.ideal
    assert np.max(np.abs(dev)) < 1e-4
    assert _rms(dev) < 1e-5


# --- admissibility modes -------------------------------------------------------------------


def test_paper_sigma_equals_co_contraction_before_any_raise(
    fig8: Run, fig8_paper_sigma: Run
) -> None:
    """Before 30 s sigma <= 0, so the modes coincide exactly."""
    before = fig8_paper_sigma.c["t"] < FIG8_STEP
    assert (fig8_paper_sigma.c["controller_sigma"][before] <= 0.0).all()
    n = int(before.sum())
    np.testing.assert_allclose(
        fig8_paper_sigma.c["plant_delta"][:n], fig8.c["plant_delta"][:n], rtol=0, atol=1e-12
    )


def test_paper_sigma_runs_away_once_the_raise_is_active(fig8: Run, fig8_paper_sigma: Run) -> None:
    """Eq 32 as printed: within 1 s of the step the inputs saturate at the field cap and delta
    leaves the Eq 28 response by most of F_int / S_d; co_contraction stays on it."""
    ps, params = fig8_paper_sigma.c, fig8_paper_sigma.scenario.controller
    t = ps["t"]
    after = t >= FIG8_STEP
    assert (ps["controller_sigma"][after] > 0.0).any()
    infeasible = ps["controller_infeasible"] > 0.0
    assert infeasible.any()
    assert t[np.argmax(infeasible)] - FIG8_STEP < 1.0
    # the saturated input sits at the controller's cap (v_max or the field limit)
    films = FilmModel(params.films)
    thickness = films.thickness(films.d + ps["delta_measured"][infeasible])
    cap = np.minimum(params.v_max, params.field_limit * thickness)
    np.testing.assert_allclose(ps["V1_command"][infeasible], cap, rtol=1e-9)
    late = (t >= 31.0) & (t < 33.0)
    runaway = ps["plant_delta"][late] - fig8_paper_sigma.ideal[late]
    assert np.mean(runaway) > 1.5e-3  # m; F_int / S_d is 2 mm
    assert np.max(np.abs(ps["plant_delta"])) > 0.012  # reference + offset is 10 mm
    co_late = (fig8.c["t"] >= 31.0) & (fig8.c["t"] < 33.0)
    co_dev = fig8.c["plant_delta"][co_late] - fig8.ideal[co_late]
    assert np.max(np.abs(co_dev)) < 5e-5


def test_stiffness_mode_steady_error_uses_raised_S(fig8_stiffness: Run) -> None:
    """'stiffness': m e'' + b e' + S e = F_int with the raised S, so e = F_int / S."""
    c = fig8_stiffness.c
    before = _tail(c["t"], 20.0, FIG8_STEP)
    e_before = c["plant_delta"][before] - c["delta_d"][before]
    expected_before = c["plant_F_int"][before] / c["S_d_command"][before]
    np.testing.assert_allclose(e_before, expected_before, rtol=0.01)
    after = _tail(c["t"], FIG8_STEP, fig8_stiffness.scenario.duration)
    S, S_d = c["controller_S"][after], c["S_d_command"][after]
    assert np.min(S - S_d) > 20.0  # N/m, the raise is on (S about 86 N/m)
    e = c["plant_delta"][after] - c["delta_d"][after]
    f_int = c["plant_F_int"][after]
    np.testing.assert_allclose(e, f_int / S, rtol=0.02)
    assert np.min(np.abs(e - f_int / S_d)) > 0.3 * np.max(np.abs(f_int / S_d))
    # the split uses S as its common mode, with one input at u_min
    raised = c["controller_S"] > c["S_d_command"] * (1.0 + 1e-6)
    np.testing.assert_allclose(c["controller_S_c"][raised], c["controller_S"][raised], rtol=1e-9)
    assert _at_u_min(c)[raised].all()


# --- Figs 6 and 7: S_d sinusoid, b = 50 vs b = 10 ------------------------------------------


@pytest.mark.parametrize("name", ["fig6", "fig7"])
def test_large_S_d_needs_no_raise_and_follows_eq28(
    name: str, request: pytest.FixtureRequest
) -> None:
    """S_d >= 30 N/m: S_c = S_d exactly and |delta - delta_ideal| < 1e-4 m (2.5 % of the
    4 mm steps; the residual is the supply lag and velocity estimate during the steps)."""
    run: Run = request.getfixturevalue(name)
    c = run.c
    large = c["S_d_command"] >= 30.0
    assert large.mean() > 0.3
    np.testing.assert_allclose(c["controller_S_c"][large], c["S_d_command"][large], rtol=1e-9)
    dev = c["plant_delta"][large] - run.ideal[large]
    assert np.max(np.abs(dev)) < 1e-4
    assert _rms(dev) < 2e-5


@pytest.mark.parametrize("name", ["fig6", "fig7"])
def test_small_S_d_raises_with_one_input_at_u_min(
    name: str, request: pytest.FixtureRequest
) -> None:
    """Raises happen only in the low half of the S_d sinusoid, always with one command at 1 V,
    and co_contraction keeps Eq 28 through them."""
    run: Run = request.getfixturevalue(name)
    c, raised = run.c, _raised(run.c)
    assert raised.mean() > 0.05
    assert np.max(c["S_d_command"][raised]) < 26.0  # mean 25 N/m
    assert _at_u_min(c)[raised].all()
    assert np.min(np.concatenate([c["V1_command"], c["V2_command"]])) >= U_MIN_VOLTS
    dev = c["plant_delta"][raised] - run.ideal[raised]
    assert np.max(np.abs(dev)) < 1e-4


def test_small_damping_responds_faster(fig6: Run, fig7: Run) -> None:
    """b = 10 (fig7) decays several times faster than b = 50 (fig6) after each step.

    Overdamped slow pole ~ S/b: about 1.5 s vs 0.3 s at S_d = 33 N/m."""
    steps = fig6.scenario.delta_d.step_times
    assert steps == fig7.scenario.delta_d.step_times
    for t0, t1 in itertools.pairwise(steps):
        if t1 > FIG67_DURATION:
            break
        slow, fast = _decay_time(fig6, t0, t1), _decay_time(fig7, t0, t1)
        assert fast < 0.3 * slow, (t0, slow, fast)
        assert slow > 1.0 and fast < 1.0


def test_small_damping_raises_stiffness_more(fig6: Run, fig7: Run) -> None:
    """b = 10 gives larger and longer raises than b = 50 (paper Fig 7 vs Fig 6)."""
    raise6 = fig6.c["controller_S_c"] - fig6.c["S_d_command"]
    raise7 = fig7.c["controller_S_c"] - fig7.c["S_d_command"]
    assert np.max(raise7) > 1.3 * np.max(raise6)
    assert _raised(fig7.c).mean() > 1.5 * _raised(fig6.c).mean()


# --- Fig 10: model mismatch, DOB on vs off -------------------------------------------------


def test_dob_brings_the_response_to_the_ideal_one(fig10_on: Run, fig10_off: Run) -> None:
    """RMS of delta - delta_ideal is at least 20x smaller with the DOB than without."""
    rms_on = _rms(fig10_on.c["plant_delta"] - fig10_on.ideal)
    rms_off = _rms(fig10_off.c["plant_delta"] - fig10_off.ideal)
    assert rms_off > 1e-4  # the mismatch matters without the DOB (about 0.3 mm)
    assert rms_off / rms_on >= 20.0, (rms_on, rms_off)
    assert np.max(np.abs(fig10_on.c["plant_delta"] - fig10_on.ideal)) < 1e-4


def test_dob_estimate_follows_the_true_disturbance(fig10_on: Run) -> None:
    """F_dist_hat = L/(s + L) F_dist: the RMS difference is small next to RMS F_dist."""
    c = fig10_on.c
    f_dist, f_hat = c["F_dist"], c["controller_F_dist_hat"]
    assert _rms(f_dist) > 5e-3  # N: a 10-20 % mismatch is a real disturbance
    assert _rms(f_dist - f_hat) < 0.1 * _rms(f_dist)


def test_dob_off_reports_no_estimate(fig10_off: Run) -> None:
    """With the DOB off nothing is estimated, though the mismatch force is the same size."""
    assert not fig10_off.c["controller_F_dist_hat"].any()
    assert _rms(fig10_off.c["F_dist"]) > 5e-3


def test_to_yaml_loads_back_to_the_same_scenario(tmp_path: Path) -> None:
    """bringup hands the reference node the scenario it played as to_yaml's text."""
    scenario = load_scenario("fig8", {"duration": 2.5, "b.offset": 12.0})
    path = tmp_path / "played.yaml"
    path.write_text(to_yaml(scenario), encoding="utf-8")
    assert load_scenario(str(path)) == scenario
