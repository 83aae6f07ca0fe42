"""The controller (MODEL.md §5): safe reactions, output limits, sampled-data stability."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deva_ros.control.controller import Controller, ControllerState, Impedance, Reference
from deva_ros.control.params import ControllerParams
from deva_ros.params import from_mapping
from deva_ros.physics.params import FilmParams
from deva_ros.physics.plant import Measurement
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_names
from deva_ros.sim.closed_loop import ideal_response, run_closed_loop

P = FilmParams()
ESTIMATES = ("delta_hat", "delta_dot_hat", "gamma1_hat", "gamma2_hat", "F_ve_hat", "F_dist_hat")


def thickness(x: float) -> float:
    """MODEL.md §8: t = t0 / (lambda_r^2 l1 l2), l1 = l2 sqrt(1 + x^2 / (r_M - r_m)^2)."""
    l2 = P.lambda_p / P.lambda_r
    l1 = l2 * math.sqrt(1.0 + x * x / (P.r_M - P.r_m) ** 2)
    return P.t0 / (P.lambda_r**2 * l1 * l2)


def make(**data: Any) -> Controller:
    """A controller from a (possibly dotted) parameter mapping."""
    return Controller(from_mapping(ControllerParams, data))


_CACHE: dict[tuple[str, str, bool], Controller] = {}


def fresh(mode: str, observer: str, dob: bool) -> Controller:
    """A reset controller of that configuration (built once: the Kalman gains take ~0.1 s)."""
    key = (mode, observer, dob)
    if key not in _CACHE:
        _CACHE[key] = make(admissibility=mode, observer=observer, dob_enabled=dob)
    ctrl = _CACHE[key]
    ctrl.reset()
    return ctrl


def warm(ctrl: Controller, steps: int = 20) -> tuple[tuple[float, float], ControllerState]:
    """A few valid periods near 1 mm with a 1 mm reference; returns the last answer."""
    out: tuple[tuple[float, float], ControllerState] | None = None
    for k in range(steps):
        m = Measurement(k * 1e-3, 0.001 + 1e-5 * math.sin(k), 0.02)
        out = ctrl.step(m, Reference(0.001), Impedance(50.0, 10.0))
    assert out is not None and out[1].fault == ""
    return out


def assert_estimates_finite(state: ControllerState) -> None:
    """Every estimate in the report is a finite number."""
    for name in ESTIMATES:
        assert math.isfinite(getattr(state, name)), name


# --- safe reactions ---------------------------------------------------------------------------


BAD_MEASUREMENTS = [(math.nan, 0.0), (0.001, math.nan), (math.inf, 0.0), (0.001, -math.inf)]


@pytest.mark.parametrize(("delta", "force"), BAD_MEASUREMENTS)
@pytest.mark.parametrize("observer", ["kalman", "open_loop"])
def test_non_finite_measurement_keeps_last_output(
    delta: float, force: float, observer: str
) -> None:
    """NaN/inf delta or force: the last output is held, the fault says why, estimates finite;
    the next valid period answers normally again."""
    ctrl = make(observer=observer, dob_enabled=True)
    last, _ = warm(ctrl)
    for k in range(5):
        command, state = ctrl.step(Measurement(0.02 + k * 1e-3, delta, force), Reference(0.001))
        assert command == last
        assert "measurement" in state.fault
        assert last == (state.V1, state.V2)
        assert_estimates_finite(state)
    command, state = ctrl.step(Measurement(0.03, 0.001, 0.02), Reference(0.001))
    assert state.fault == ""
    assert_estimates_finite(state)
    assert min(command) >= 1.0 and max(command) <= 1e4


@pytest.mark.parametrize(
    "reference",
    [Reference(math.nan), Reference(0.001, math.inf), Reference(0.001, 0.0, math.nan)],
)
def test_non_finite_reference_keeps_last_output(reference: Reference) -> None:
    """A NaN/inf in delta_d, delta_d' or delta_d'': the last output is held, fault set."""
    ctrl = make(dob_enabled=True)
    last, _ = warm(ctrl)
    command, state = ctrl.step(Measurement(0.02, 0.001, 0.02), reference)
    assert command == last
    assert "reference" in state.fault
    assert_estimates_finite(state)


@pytest.mark.parametrize("t", [math.nan, 0.019, 0.005])
def test_measurement_time_not_increasing_keeps_last_output(t: float) -> None:
    """A NaN or repeated/older measurement time (last valid one: 19 ms): last output held."""
    ctrl = make()
    last, _ = warm(ctrl)
    command, state = ctrl.step(Measurement(t, 0.001, 0.02), Reference(0.001))
    assert command == last
    assert "time" in state.fault
    assert_estimates_finite(state)


def test_nan_measurement_before_any_valid_one_gives_0_v() -> None:
    """With no valid period yet, holding the last output means 0 V."""
    ctrl = make()
    command, state = ctrl.step(Measurement(0.0, math.nan, 0.0), Reference())
    assert command == (0.0, 0.0)
    assert state.fault and not math.isnan(state.F_ve_hat)


@pytest.mark.parametrize("delta_d", [0.0181, -0.0181, 0.03])
def test_reference_beyond_travel_limit_gives_0_v(delta_d: float) -> None:
    """|delta_d| > travel_limit (18 mm): 0 V on both films and a fault."""
    ctrl = make()
    warm(ctrl)
    command, state = ctrl.step(Measurement(0.02, 0.001, 0.0), Reference(delta_d))
    assert command == (0.0, 0.0)
    assert "travel" in state.fault
    assert state.infeasible


@pytest.mark.parametrize(
    "impedance",
    [Impedance(-1.0, 10.0), Impedance(50.0, -0.1), Impedance(math.nan, 10.0),
     Impedance(50.0, math.inf)],
)  # fmt: skip
def test_invalid_impedance_is_refused_and_last_valid_kept(impedance: Impedance) -> None:
    """Negative or non-finite S_d or b: refused with a fault; the law keeps using the last
    valid impedance (S_d = 30, b = 5), so the output equals that of a controller given it."""
    ctrl, twin = make(), make()
    for c in (ctrl, twin):
        warm(c)
        c.step(Measurement(0.02, 0.001, 0.02), Reference(0.001), Impedance(30.0, 5.0))
    m = Measurement(0.021, 0.0012, 0.02)
    command, state = ctrl.step(m, Reference(0.001), impedance)
    want, _ = twin.step(m, Reference(0.001), Impedance(30.0, 5.0))
    assert "impedance" in state.fault
    assert (state.S_d, state.b) == (30.0, 5.0)
    assert command == pytest.approx(want, rel=1e-12)
    _, later = ctrl.step(Measurement(0.022, 0.0012, 0.02), Reference(0.001))
    assert later.fault == "" and (later.S_d, later.b) == (30.0, 5.0)


# --- output limits for random valid input ---------------------------------------------------

FIELD_LIMIT, V_MAX = 135e6, 1e4

REST = (
    st.floats(-1.0, 1.0),  # measured force [N]
    st.floats(-0.018, 0.018),  # delta_d [m]
    st.floats(-0.1, 0.1),  # delta_d' [m/s]
    st.floats(-5.0, 5.0),  # delta_d'' [m/s^2]
    st.floats(0.0, 200.0),  # S_d [N/m]
    st.floats(0.0, 60.0),  # b [N s/m]
)
PERIOD = st.tuples(st.floats(-0.0195, 0.0195), *REST)  # measured delta [m] inside (-d, d)
ANY_PERIOD = st.tuples(st.floats(-0.03, 0.03), *REST)  # also outside the travel


def check_output(command: tuple[float, float], delta: float, u_min_volts: float) -> None:
    """0 <= V <= v_max, V >= sqrt(u_min), V_i <= field_limit * t(d -+ delta)."""
    caps = (FIELD_LIMIT * thickness(P.d + delta), FIELD_LIMIT * thickness(P.d - delta))
    for v, cap in zip(command, caps, strict=True):
        assert math.isfinite(v)
        assert u_min_volts <= v <= V_MAX
        assert v <= cap * (1.0 + 1e-12)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["kalman", "open_loop"]), st.booleans(),
       st.lists(PERIOD, min_size=1, max_size=8))  # fmt: skip
def test_co_contraction_outputs_within_limits(
    observer: str, dob: bool, periods: list[tuple[float, ...]]
) -> None:
    """Random valid periods: every output in [1 V, 10 kV], under the field limit, no fault."""
    ctrl = fresh("co_contraction", observer, dob)
    for k, (delta, force, dd, dd1, dd2, S_d, b) in enumerate(periods):
        command, state = ctrl.step(
            Measurement(k * 1e-3, delta, force), Reference(dd, dd1, dd2), Impedance(S_d, b)
        )
        assert state.fault == ""
        check_output(command, delta, 1.0)
        assert command == (state.V1, state.V2)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["co_contraction", "stiffness", "paper_sigma"]),
       st.sampled_from(["kalman", "open_loop"]), st.booleans(),
       st.lists(ANY_PERIOD, min_size=1, max_size=8))  # fmt: skip
def test_never_raises_on_finite_input(
    mode: str, observer: str, dob: bool, periods: list[tuple[float, ...]]
) -> None:
    """Any mode, positions up to 1.5 d (outside the travel): no exception, V in [0, 10 kV]
    and under the field limit."""
    ctrl = fresh(mode, observer, dob)
    for k, (delta, force, dd, dd1, dd2, S_d, b) in enumerate(periods):
        command, _ = ctrl.step(
            Measurement(k * 1e-3, delta, force), Reference(dd, dd1, dd2), Impedance(S_d, b)
        )
        check_output(command, delta, 0.0)


def test_field_limit_caps_the_stretched_film() -> None:
    """At delta = 15 mm film 1 (x = 35 mm, t = 58.6 um) would need more than
    135 MV/m * t = 7.9 kV: V1 is exactly that, below v_max, and flagged infeasible."""
    ctrl = make(observer="open_loop")
    delta = 0.015
    command, state = ctrl.step(Measurement(0.0, delta, 0.0), Reference(delta), Impedance(50, 10))
    cap = FIELD_LIMIT * thickness(P.d + delta)
    assert cap == pytest.approx(7.9e3, rel=0.01)
    assert command[0] == pytest.approx(cap, rel=1e-12)
    assert state.infeasible


# --- sampled-data stability (MODEL.md §5) -----------------------------------------------------


def step_response(b: float, duration: float = 1.0) -> dict[str, np.ndarray]:
    """m = 0.01 kg, S_d = 50, exact state, an ideal (1e5 Hz) supply, a 1 mm step at t = 0."""
    scenario = from_mapping(ClosedLoopScenario, {
        "duration": duration,
        "plant": {"mass": 0.01, "supply": {"bandwidth_hz": 1e5, "slew_rate": 1e9}},
        "controller": {"mass": 0.01, "observer": "exact"},
        "delta_d": {"step_times": [0.0], "step_values": [0.001]},
        "S_d": {"offset": 50.0},
        "b": {"offset": b},
    })  # fmt: skip
    return run_closed_loop(scenario).columns


def nyquist_mode(c: dict[str, np.ndarray]) -> np.ndarray:
    """|v_{k+1} - 2 v_k + v_{k-1}| of the true velocity: the sampled loop's fast mode."""
    v = c["plant_delta_dot"]
    return np.abs(v[2:] - 2.0 * v[1:-1] + v[:-2])


def test_b_t_over_m_1_8_converges_and_follows_eq28() -> None:
    """b = 18 N s/m at 1 kHz with m = 0.01 kg (b T/m = 1.8; the boundary found is 1.995):
    the fast mode dies out and delta follows the ideal Eq 28 response within 1 % of the step."""
    c = step_response(18.0)
    fast = nyquist_mode(c)
    assert fast[-100:].max() < 1e-3 * fast[:20].max()
    ideal = ideal_response(c, mass=0.01, delta0=0.0)
    assert np.max(np.abs(c["plant_delta"] - ideal)) < 1e-5
    assert not c["controller_infeasible"].any()


def test_b_t_over_m_2_2_diverges() -> None:
    """b = 22 N s/m (b T/m = 2.2): the period-2 mode grows until the inputs saturate, and the
    error does not decay (Eq 28 would bring it from 1 mm to 0.08 mm in 1 s)."""
    c = step_response(22.0)
    fast = nyquist_mode(c)
    assert fast[200:300].max() > 10.0 * fast[1:4].max()
    assert c["controller_infeasible"].any()
    e = np.abs(c["plant_delta"] - c["delta_d"])
    assert e[-100:].max() > 0.5e-3


def compressed(name: str) -> ClosedLoopScenario:
    """A shipped closed-loop scenario run for 3 s with its step times squeezed into
    [0.3, 2.7] s (impedance, gains, rates and supply unchanged)."""
    full = load_scenario(name)
    assert isinstance(full, ClosedLoopScenario)
    overrides: dict[str, Any] = {"duration": 3.0}
    for key in ("delta_d", "S_d", "b", "external_force", "disturbance"):
        profile = getattr(full, key)
        if profile.step_times:
            squeeze = 2.4 / full.duration
            overrides[f"{key}.step_times"] = [0.3 + t * squeeze for t in profile.step_times]
            overrides[f"{key}.ramp_time"] = profile.ramp_time * squeeze
    scenario = load_scenario(name, overrides)
    assert isinstance(scenario, ClosedLoopScenario)
    return scenario


CLOSED_LOOP = [n for n in scenario_names() if isinstance(load_scenario(n), ClosedLoopScenario)]


def test_fig6_3_s_is_stable_and_follows_eq28() -> None:
    """fig6's own first 3 s (b = 50, m = 0.1, 1 kHz, 500 Hz supply, 2 mm step at 2 s):
    delta follows the ideal response to 1 % of the step."""
    scenario = load_scenario("fig6", {"duration": 3.0})
    assert isinstance(scenario, ClosedLoopScenario) and scenario.b.offset == 50.0
    c = run_closed_loop(scenario).columns
    ideal = ideal_response(c, mass=scenario.plant.mass)
    assert np.max(np.abs(c["plant_delta"] - ideal)) < 0.01 * 0.002
    assert np.max(np.abs(c["plant_delta"] - c["delta_d"])) < 0.0021


@pytest.mark.parametrize("name", CLOSED_LOOP)
def test_shipped_scenarios_are_stable(name: str) -> None:
    """Every shipped closed-loop scenario, compressed to 3 s: bounded, the fast mode decays,
    no infeasible period, and (model exact) delta follows Eq 28 within 2 % of the steps."""
    scenario = compressed(name)
    c = run_closed_loop(scenario).columns
    fast = nyquist_mode(c)
    assert fast[-300:].max() < 1e-6  # m/s per period; diverging loops reach ~0.1
    assert np.max(np.abs(c["plant_delta"])) < 0.5 * P.d
    assert not c["controller_infeasible"].any()
    steps = np.ptp(c["delta_d"]) + np.max(np.abs(c["plant_F_int"])) / np.min(c["S_d_command"])
    ideal = ideal_response(c, mass=scenario.plant.mass)
    assert np.max(np.abs(c["plant_delta"] - ideal)) < 0.02 * steps
