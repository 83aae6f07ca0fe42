"""Reliability of the ROS-free modules under bad input (issue 7, RELIABILITY.md): sequences of
NaN, inf, negative, huge and out-of-order inputs to HVSupply, Plant and Controller, generated
with hypothesis. Invariants: finite state, outputs within [0, v_max], every refusal reported."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deva_ros.control.controller import Controller, Impedance, Reference
from deva_ros.control.params import ControllerParams
from deva_ros.errors import ConfigError
from deva_ros.physics.params import PlantParams, SupplyParams
from deva_ros.physics.plant import FORCE_LIMIT, Measurement, Plant, PlantState
from deva_ros.physics.supply import HVSupply, Verdict

V_MAX = 10000.0
D = PlantParams().films.d  # m: no measurement can be beyond the films' pre-stretch
WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, -1e-300, 0.0, 1e300, 2.0 * V_MAX]),
    st.floats(-1.0, 2.0 * V_MAX),
)
TIMES = st.floats(-10.0, 10.0)  # command times, in any order
STEPS = st.floats(1e-6, 0.05)  # s
SETTINGS = settings(max_examples=150, deadline=None)


def expected_verdict(value: float, v_max: float = V_MAX) -> Verdict:
    """What HVSupply.command must answer for ``value`` (not tripped)."""
    if not math.isfinite(value):
        return Verdict.NON_FINITE
    if value < 0.0:
        return Verdict.NEGATIVE
    return Verdict.CLAMPED if value > v_max else Verdict.ACCEPTED


# --- HVSupply ----------------------------------------------------------------------------


@SETTINGS
@given(st.lists(st.tuples(WILD, TIMES, STEPS), min_size=1, max_size=60))
def test_supply_any_command_sequence_stays_in_range(
    ops: list[tuple[float, float, float]],
) -> None:
    """Any sequence of commands at any (out-of-order) times: output and target finite in
    [0, v_max], verdict as specified, a refused command changes nothing, refusals counted."""
    s = HVSupply(SupplyParams(v_max=V_MAX))
    t, rejected, expected_rejected = 0.0, 0, 0
    for value, t_cmd, h in ops:
        before = (s.target, s.last_command_time)
        verdict = s.command(value, t_cmd)
        assert verdict is expected_verdict(value), (value, verdict)
        if verdict.rejected:
            rejected += 1
            assert (s.target, s.last_command_time) == before, "a refused command was applied"
        expected_rejected += not math.isfinite(value) or value < 0.0
        t += h
        s.advance(h, t, (0.0, 0.5, 1.0))
        assert math.isfinite(s.voltage) and 0.0 <= s.voltage <= V_MAX, s.voltage
        assert 0.0 <= s.target <= V_MAX, s.target
    assert rejected == expected_rejected


@SETTINGS
@given(st.lists(st.tuples(WILD, STEPS), min_size=1, max_size=40))
def test_supply_stage_outputs_in_range(ops: list[tuple[float, float]]) -> None:
    """The outputs at the integrator's stage times are in [0, v_max] too."""
    s = HVSupply(SupplyParams(v_max=V_MAX, slew_rate=1e9))
    t = 0.0
    for value, h in ops:
        s.command(value, t)
        t += h
        for v in s.advance(h, t, (0.0, 0.43586652150845899942, 0.72, 1.0)):
            assert math.isfinite(v) and 0.0 <= v <= V_MAX, v


def test_tripped_supply_ignores_commands_and_outputs_0_v() -> None:
    """After a breakdown trip every command is TRIPPED (rejected), the output stays 0 V."""
    s = HVSupply(SupplyParams(v_max=V_MAX))
    s.command(V_MAX, 0.0)
    s.advance(0.1, 0.1)
    assert s.check_breakdown(1e-12)  # V / t far above the breakdown field
    for value in (V_MAX, 0.0, math.nan, -1.0):
        assert s.command(value, 0.2) is Verdict.TRIPPED and Verdict.TRIPPED.rejected
        s.advance(0.01, 0.21)
        assert s.voltage == 0.0
    assert "breakdown" in s.fault


# --- Plant -------------------------------------------------------------------------------

FORCES = st.one_of(
    st.floats(-1e6, 1e6),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e6, -1e6]),
)


def assert_state_sane(s: PlantState, v_max: float = V_MAX) -> None:
    """Every float of the ground truth finite; outputs and commands within [0, v_max]."""
    values = (s.t, s.delta, s.velocity, *s.gamma, *s.voltage, *s.command, s.f_int, s.f_ve,
              s.f_em, *s.field)  # fmt: skip
    assert all(math.isfinite(v) for v in values), s
    assert all(0.0 <= v <= v_max for v in (*s.voltage, *s.command)), s


@SETTINGS
@given(st.lists(st.tuples(WILD, WILD, FORCES, st.floats(1e-4, 0.02)), min_size=1, max_size=25))
def test_plant_any_inputs_keep_state_finite(
    ops: list[tuple[float, float, float, float]],
) -> None:
    """Commands of any value and external forces up to 1e6 N (NaN / inf and beyond
    FORCE_LIMIT refused with a ConfigError, the held force kept): state finite, V1, V2 in
    [0, v_max], refusals counted."""
    plant = Plant(PlantParams())
    rejected = expected = 0
    for v1, v2, force, dt in ops:
        tripped = [supply.tripped for supply in plant.supplies]
        verdicts = plant.command(v1, v2)
        rejected += sum(v.rejected for v in verdicts)
        expected += sum(
            trip or not math.isfinite(v) or v < 0.0
            for trip, v in zip(tripped, (v1, v2), strict=True)
        )
        held = plant.f_input
        if abs(force) <= FORCE_LIMIT:
            plant.set_inputs(external_force=force)
        else:
            with pytest.raises(ConfigError, match="finite"):
                plant.set_inputs(external_force=force)
            assert plant.f_input == held
        plant.step(dt)
        assert_state_sane(plant.state)
    assert rejected == expected


@pytest.mark.parametrize("force", [1e12, -1e12, 1e300, FORCE_LIMIT * 1.0001])
def test_plant_absurd_force_is_refused_state_kept(force: float) -> None:
    """An external force beyond FORCE_LIMIT (it used to make the integrator fail from ~3e10 N
    and the plant node exit) is refused like a NaN; the plant keeps running."""
    plant = Plant(PlantParams())
    plant.step(0.01, (3000.0, 3000.0), 0.0)
    with pytest.raises(ConfigError, match="within"):
        plant.step(0.004, None, force)
    plant.step(0.004, None, FORCE_LIMIT)
    assert_state_sane(plant.state)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf])
def test_plant_bad_step_refused(dt: float) -> None:
    """A non-positive or non-finite step is refused with a ConfigError; nothing advances."""
    plant = Plant(PlantParams())
    with pytest.raises(ConfigError, match="dt"):
        plant.step(dt)
    assert plant.t == 0.0


# --- Controller --------------------------------------------------------------------------

_CONTROLLER: list[Controller] = []
STAMP = st.sampled_from(["next", "next", "next", "duplicate", "earlier", "nan", "inf", "gap"])
FORCE = st.one_of(
    st.floats(-1.0, 1.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e6]),
    st.floats(allow_nan=True, allow_infinity=True),
)
# |delta| >= ~1e155 m used to raise OverflowError; |delta_d'| = 1e308 gave a NaN voltage
POSITION = st.one_of(
    st.floats(-0.01, 0.01),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e155, 1.0]),
    st.floats(allow_nan=True, allow_infinity=True),
)
LARGE = st.floats(allow_nan=False, allow_infinity=False)
REF = st.one_of(st.floats(-0.02, 0.02), st.sampled_from([math.nan, math.inf, 1e308, -1e308]),
                LARGE)  # fmt: skip
GAIN = st.one_of(
    st.floats(0.0, 1e4),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, -1e-300, 0.0, 1e100]),
    LARGE,
)
IMP = st.one_of(st.none(), st.builds(Impedance, GAIN, GAIN))
PERIOD = st.tuples(STAMP, POSITION, FORCE, REF, REF, IMP)


def controller() -> Controller:
    """One reset controller of the defaults (built once: the Kalman gains take ~0.3 s)."""
    if not _CONTROLLER:
        _CONTROLLER.append(Controller(ControllerParams()))
    _CONTROLLER[0].reset()
    return _CONTROLLER[0]


def stamp_of(kind: str, last: float) -> float:
    """A measurement time relative to the last one used [s]."""
    return {
        "next": last + 1e-3, "duplicate": last, "earlier": last - 5e-3, "nan": math.nan,
        "inf": math.inf, "gap": last + 0.5,
    }[kind]  # fmt: skip


def invalid_reason(
    t: float, t_last: float, m: Measurement, ref: Reference, imp: Impedance | None, limit: float
) -> bool:
    """Whether the controller must report a fault for this period."""
    bad_imp = imp is not None and not (
        math.isfinite(imp.S_d) and math.isfinite(imp.b) and min(imp.S_d, imp.b) >= 0.0
    )
    bad_time = not math.isfinite(t) or t <= t_last
    bad_meas = not (math.isfinite(m.delta) and math.isfinite(m.force)) or abs(m.delta) >= D
    bad_ref = not (math.isfinite(ref.delta) and math.isfinite(ref.velocity))
    return bad_imp or bad_time or bad_meas or bad_ref or abs(ref.delta) > limit


@settings(max_examples=120, deadline=None)
@given(st.lists(PERIOD, min_size=1, max_size=40))
def test_controller_any_inputs_output_in_range_and_faults_reported(
    periods: list[tuple[str, float, float, float, float, Impedance | None]],
) -> None:
    """NaN / inf / huge measurements, references and impedances, duplicated, earlier and
    non-finite stamps: V1, V2 always finite in [0, v_max] (and equal to the report), never an
    exception, and every invalid period reported in ControllerState.fault."""
    ctrl = controller()
    v_max, limit = ctrl.params.v_max, ctrl.params.travel_limit
    t_last, base = -math.inf, 0.0
    for kind, delta, force, ref_d, ref_v, imp in periods:
        t = stamp_of(kind, base)
        m, ref = Measurement(t, delta, force), Reference(ref_d, ref_v, 0.0)
        (v1, v2), state = ctrl.step(m, ref, imp)
        assert all(math.isfinite(v) and 0.0 <= v <= v_max for v in (v1, v2)), (v1, v2)
        assert (v1, v2) == (state.V1, state.V2)
        if invalid_reason(t, t_last, m, ref, imp, limit):
            assert state.fault, f"no fault reported for {m}, {ref}, {imp}"
        if math.isfinite(t) and t > t_last:
            t_last = base = t


@pytest.mark.parametrize(
    ("delta", "velocity"), [(1e300, 0.0), (-1e155, 0.0), (0.001, 1e308), (0.001, -1e308)]
)
def test_controller_absurd_finite_inputs_give_0_V_and_a_fault(
    delta: float, velocity: float
) -> None:
    """A finite but absurd measured position (it used to raise OverflowError: the controller
    node exited) or reference velocity (it gave a NaN voltage): 0 V and a fault, then a
    normal restart on valid input."""
    ctrl = controller()
    ref, imp = Reference(0.001), Impedance(50.0, 10.0)
    for k in range(10):
        ctrl.step(Measurement(k * 1e-3, 0.001, 0.02), ref, imp)
    out, state = ctrl.step(Measurement(0.010, delta, 0.02), Reference(0.001, velocity), imp)
    assert out == (0.0, 0.0) and state.fault
    for k in range(11, 40):
        out, state = ctrl.step(Measurement(k * 1e-3, 0.001, 0.02), ref, imp)
    assert state.fault == "" and 0.0 < max(out) <= ctrl.params.v_max


def test_controller_nan_then_stale_stamp_holds_then_recovers() -> None:
    """A hand-picked sequence: valid periods, a NaN position (last output held, fault), a
    duplicated stamp (held, fault), then valid periods again (fault cleared)."""
    ctrl = controller()
    ref, imp = Reference(0.001), Impedance(50.0, 10.0)
    out = (0.0, 0.0)
    for k in range(30):
        out, state = ctrl.step(Measurement(k * 1e-3, 0.001, 0.02), ref, imp)
    assert state.fault == "" and max(out) > 0.0
    held, state = ctrl.step(Measurement(0.030, math.nan, 0.02), ref, imp)
    assert held == out and state.fault == "non-finite measurement"
    held, state = ctrl.step(Measurement(0.030, 0.001, 0.02), ref, imp)
    assert held == out and state.fault == "measurement time not increasing"
    for k in range(31, 40):
        out, state = ctrl.step(Measurement(k * 1e-3, 0.001, 0.02), ref, imp)
    assert state.fault == "" and 0.0 < max(out) <= ctrl.params.v_max
