"""The HV supply (MODEL.md §8): limits, first-order response, slew limit, watchdog, breakdown."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from deva_ros.physics.params import SupplyParams
from deva_ros.physics.supply import HVSupply, Verdict

FAST = 1e15  # V/s, a slew limit that never binds


def advance_to(supply: HVSupply, t_from: float, t_to: float, n: int) -> float:
    """Advance in n equal calls from t_from to t_to; return the output."""
    h = (t_to - t_from) / n
    for i in range(1, n + 1):
        supply.advance(h, t_from + i * h)
    return supply.voltage


# --- command limits ----------------------------------------------------------------------


def test_commands_are_clamped_to_range() -> None:
    """Values above v_max are clamped (CLAMPED), values inside accepted, 0 is valid."""
    s = HVSupply(SupplyParams(v_max=8000.0))
    assert s.command(12000.0, 0.0) is Verdict.CLAMPED
    assert s.target == 8000.0
    assert not Verdict.CLAMPED.rejected
    assert s.command(8000.0, 0.0) is Verdict.ACCEPTED
    assert s.command(2500.0, 0.0) is Verdict.ACCEPTED and s.target == 2500.0
    assert s.command(0.0, 0.0) is Verdict.ACCEPTED and s.target == 0.0


@pytest.mark.parametrize(
    ("value", "verdict"),
    [
        (math.nan, Verdict.NON_FINITE),
        (math.inf, Verdict.NON_FINITE),
        (-math.inf, Verdict.NON_FINITE),
        (-1.0, Verdict.NEGATIVE),
        (-1e-9, Verdict.NEGATIVE),
    ],
)
def test_invalid_commands_are_rejected(value: float, verdict: Verdict) -> None:
    """NaN, inf and negative values are refused and the last valid target is kept."""
    s = HVSupply(SupplyParams(watchdog_enabled=False))
    s.command(3000.0, 0.0)
    got = s.command(value, 0.01)
    assert got is verdict and got.rejected
    assert s.target == 3000.0
    assert s.last_command_time == 0.0  # a refused command does not feed the watchdog
    advance_to(s, 0.0, 0.05, 50)
    assert s.voltage == pytest.approx(3000.0, rel=1e-9, abs=0.0)


# --- dynamics ----------------------------------------------------------------------------


@pytest.mark.parametrize("splits", [1, 3, 17, 250])
def test_first_order_response(splits: int) -> None:
    """Without slew limit V(t) = target (1 - exp(-2 pi f_c t)), however advance() splits t."""
    p = SupplyParams(bandwidth_hz=300.0, slew_rate=FAST, watchdog_enabled=False)
    for t in (1e-4, 7e-4, 2.3e-3):
        s = HVSupply(p)
        s.command(5000.0, 0.0)
        expected = 5000.0 * (1.0 - math.exp(-2.0 * math.pi * 300.0 * t))
        assert advance_to(s, 0.0, t, splits) == pytest.approx(expected, rel=1e-9, abs=0.0)


def test_first_order_response_downwards_and_irregular_steps() -> None:
    """From a settled 6 kV to 1 kV: exponential decay, with irregular step lengths."""
    p = SupplyParams(bandwidth_hz=500.0, slew_rate=FAST, watchdog_enabled=False)
    s = HVSupply(p)
    s.command(6000.0, 0.0)
    advance_to(s, 0.0, 0.1, 10)
    assert s.voltage == pytest.approx(6000.0, rel=1e-12, abs=0.0)
    s.command(1000.0, 0.1)
    steps = np.random.default_rng(3).uniform(1e-5, 3e-4, size=20)
    t = 0.1
    for h in steps:
        t += h
        s.advance(float(h), t)
    expected = 1000.0 + 5000.0 * math.exp(-2.0 * math.pi * 500.0 * steps.sum())
    assert s.voltage == pytest.approx(expected, rel=1e-9, abs=0.0)


def slew_reference(t: float, v0: float, target: float, slew: float, decay: float) -> float:
    """V' = clip(decay (target - V), +-slew) from V(0) = v0, solved by hand."""
    band = slew / decay
    err0 = target - v0
    t_lin = max(0.0, (abs(err0) - band) / slew)
    if t <= t_lin:
        return v0 + math.copysign(slew * t, err0)
    e = math.copysign(min(band, abs(err0)), err0)
    return target - e * math.exp(-decay * (t - t_lin))


@pytest.mark.parametrize(("v0", "target"), [(0.0, 8000.0), (9000.0, 500.0)])
def test_slew_limit_then_exponential(v0: float, target: float) -> None:
    """A large step rises at slew_rate until within slew/(2 pi f_c), then exponentially."""
    p = SupplyParams(bandwidth_hz=500.0, slew_rate=2.0e6, watchdog_enabled=False)
    decay = 2.0 * math.pi * 500.0
    band = 2.0e6 / decay  # ≈ 637 V
    s = HVSupply(p)
    s.voltage = v0  # start from a settled output (set directly: the test's initial condition)
    s.command(target, 0.0)
    t_lin = (abs(target - v0) - band) / 2.0e6
    h = 5e-5
    times = h * np.arange(1, 301)
    out = []
    for t in times:
        s.advance(h, float(t))
        out.append(s.voltage)
    out_a = np.array(out)
    ref = np.array([slew_reference(float(t), v0, target, 2.0e6, decay) for t in times])
    np.testing.assert_allclose(out_a, ref, rtol=1e-9, atol=1e-9)
    linear = times < t_lin
    np.testing.assert_allclose(np.abs(out_a[linear] - v0), 2.0e6 * times[linear], rtol=1e-12)
    # rate never exceeds the slew limit, and the exponential phase starts within band
    assert np.all(np.abs(np.diff(out_a)) <= 2.0e6 * h * (1 + 1e-12))
    after = times > t_lin
    np.testing.assert_allclose(
        np.abs(target - out_a[after]),
        band * np.exp(-decay * (times[after] - t_lin)),
        rtol=1e-9,
        atol=1e-12 * max(v0, target),  # rounding of V near the target
    )


def test_stage_fractions_equal_separate_advance() -> None:
    """advance(h, t, fractions) returns what a copy advanced by f h outputs."""
    p = SupplyParams(bandwidth_hz=500.0, slew_rate=2.0e6, watchdog_enabled=False)
    s = HVSupply(p)
    s.command(7000.0, 0.0)
    fractions = (0.2, 0.43586652150845899942, 0.7179332607542295, 1.0)
    t, h = 0.0, 1.5e-3
    for _ in range(8):  # covers the slewing phase, the slew-to-exponential switch and the tail
        copies = [copy.deepcopy(s) for _ in fractions]
        out = s.advance(h, t + h, fractions)
        for f, c, v in zip(fractions, copies, out, strict=True):
            c.advance(f * h, t + f * h)
            assert v == pytest.approx(c.voltage, rel=1e-14, abs=1e-12)
        assert out[-1] == pytest.approx(s.voltage, rel=1e-14, abs=0.0)
        t += h
    assert s.voltage == pytest.approx(7000.0, rel=1e-6, abs=0.0)


def test_stage_fractions_across_watchdog_onset() -> None:
    """The stage outputs stay exact in the step in which the watchdog fires."""
    s = HVSupply(SupplyParams(watchdog_timeout=0.05, watchdog_ramp_rate=5.0e4))
    s.command(5000.0, 0.0)
    advance_to(s, 0.0, 0.049, 49)
    fractions = (0.25, 0.5, 0.75, 1.0)
    copies = [copy.deepcopy(s) for _ in fractions]
    out = s.advance(4e-3, 0.053, fractions)  # fires 1 ms into the step
    for f, c, v in zip(fractions, copies, out, strict=True):
        c.advance(f * 4e-3, 0.049 + f * 4e-3)
        assert v == pytest.approx(c.voltage, rel=1e-12, abs=0.0)
        assert v == pytest.approx(5000.0 - 5e4 * max(0.0, f * 4e-3 - 1e-3), rel=1e-9, abs=0.0)


# --- watchdog ----------------------------------------------------------------------------


def test_watchdog_ramps_to_zero_and_a_command_resumes() -> None:
    """Commands stop: after watchdog_timeout V falls at watchdog_ramp_rate to exactly 0."""
    p = SupplyParams(watchdog_timeout=0.05, watchdog_ramp_rate=5.0e4)
    s = HVSupply(p)
    s.command(4000.0, 0.0)
    h = 1e-4
    ts = h * np.arange(1, 3001)  # 0.3 s, aligned with the timeout
    out = []
    for t in ts:
        s.advance(h, float(t))
        out.append(s.voltage)
    out_a = np.array(out)
    before = ts <= 0.05 - h
    settled = ts > 0.02
    assert np.allclose(out_a[before & settled], 4000.0, rtol=1e-9, atol=0.0)
    ramp = (ts > 0.05 + h) & (ts < 0.05 + 4000.0 / 5e4 - h)
    expected = 4000.0 - 5e4 * (ts[ramp] - 0.05)
    np.testing.assert_allclose(out_a[ramp], expected, rtol=0.0, atol=1e-6)
    slopes = np.diff(out_a[ramp]) / h
    np.testing.assert_allclose(slopes, -5e4, rtol=1e-9)
    done = ts >= 0.05 + 4000.0 / 5e4 + h
    assert np.all(out_a[done] == 0.0)  # exactly zero, and it stays there
    assert s.watchdog_active
    # a new command resumes normal operation
    assert s.command(2000.0, 0.3) is Verdict.ACCEPTED
    assert not s.watchdog_active
    assert advance_to(s, 0.3, 0.32, 200) == pytest.approx(2000.0, rel=1e-9, abs=0.0)


def test_ramp_down_and_cut_while_commands_still_arrive_before() -> None:
    """ramp_down (a deactivated plant): from 4 kV at once down at the watchdog's ramp rate to
    exactly 0 V, though the last command is fresh; cut: 0 V at once and held; a new command
    takes over after either."""
    s = HVSupply(SupplyParams(watchdog_ramp_rate=5.0e4))
    s.command(4000.0, 0.0)
    advance_to(s, 0.0, 0.02, 200)
    assert s.voltage == pytest.approx(4000.0, rel=1e-9)
    s.ramp_down()
    assert s.watchdog_active and s.target == 0.0
    assert advance_to(s, 0.02, 0.04, 200) == pytest.approx(4000.0 - 5.0e4 * 0.02, abs=1e-6)
    assert advance_to(s, 0.04, 0.2, 200) == 0.0
    s.command(3000.0, 0.2)
    assert advance_to(s, 0.2, 0.22, 200) == pytest.approx(3000.0, rel=1e-9)
    s.cut()
    assert (s.voltage, s.target, s.watchdog_active) == (0.0, 0.0, True)
    assert advance_to(s, 0.22, 0.3, 80) == 0.0  # held: no command since
    s.command(1000.0, 0.3)
    assert advance_to(s, 0.3, 0.32, 200) == pytest.approx(1000.0, rel=1e-9)


def test_watchdog_onset_independent_of_step_split() -> None:
    """The ramp starts at last command + timeout, whatever the step length."""
    outs = []
    for h in (1e-3, 3e-3):
        s = HVSupply(SupplyParams(watchdog_timeout=0.05, watchdog_ramp_rate=5.0e4))
        s.command(5000.0, 0.0)
        outs.append(advance_to(s, 0.0, 0.09, round(0.09 / h)))
    expected = 5000.0 - 5e4 * (0.09 - 0.05)
    assert outs == pytest.approx([expected, expected], rel=1e-9, abs=0.0)


def test_watchdog_disabled_holds_output() -> None:
    """With the watchdog off the output holds the last command for a long time."""
    s = HVSupply(SupplyParams(watchdog_enabled=False))
    s.command(4000.0, 0.0)
    assert advance_to(s, 0.0, 2.0, 400) == pytest.approx(4000.0, rel=1e-12, abs=0.0)
    assert not s.watchdog_active


@pytest.mark.parametrize("enabled", [True, False])
def test_no_command_ever_gives_zero(enabled: bool) -> None:
    """A supply that never got a command outputs exactly 0 V."""
    s = HVSupply(SupplyParams(watchdog_enabled=enabled))
    out = s.advance(0.01, 0.01, (0.5, 1.0))
    assert out == (0.0, 0.0)
    assert advance_to(s, 0.01, 1.0, 50) == 0.0


# --- breakdown ---------------------------------------------------------------------------


def _settled(params: SupplyParams, volts: float) -> HVSupply:
    """A supply settled at ``volts``."""
    s = HVSupply(params)
    s.command(volts, 0.0)
    advance_to(s, 0.0, 0.03, 30)
    assert s.voltage == pytest.approx(volts, rel=1e-9, abs=0.0)
    return s


def test_breakdown_trips_latches_and_clears() -> None:
    """V/t > breakdown_field: output 0, latched (TRIPPED) until clear_fault()."""
    p = SupplyParams(breakdown_field=150e6)
    s = _settled(p, 6000.0)
    t_crit = 6000.0 / 150e6  # 40 um
    assert s.check_breakdown(t_crit * 0.99)
    assert s.tripped and s.voltage == 0.0 and "breakdown" in s.fault
    assert s.command(3000.0, 0.03) is Verdict.TRIPPED
    assert Verdict.TRIPPED.rejected
    assert s.advance(1e-3, 0.031, (0.5, 1.0)) == (0.0, 0.0)
    assert advance_to(s, 0.031, 0.06, 30) == 0.0
    assert s.check_breakdown(1.0)  # still latched even with a harmless field
    s.clear_fault()
    assert not s.tripped and s.voltage == 0.0
    assert s.command(3000.0, 0.06) is Verdict.ACCEPTED
    assert advance_to(s, 0.06, 0.09, 30) == pytest.approx(3000.0, rel=1e-9, abs=0.0)


def test_breakdown_not_below_field() -> None:
    """V/t just below the field, or the 6.7 kV / 76 um of MODEL.md §8, does not trip."""
    s = _settled(SupplyParams(breakdown_field=150e6), 6000.0)
    assert not s.check_breakdown(6000.0 / 150e6 * 1.001)
    assert not s.check_breakdown(76e-6)
    assert s.voltage == pytest.approx(6000.0, rel=1e-9, abs=0.0) and s.fault == ""


def test_breakdown_check_disabled_never_trips() -> None:
    """breakdown_check = False: no trip even at an absurd field."""
    s = _settled(SupplyParams(breakdown_check=False), 9000.0)
    assert not s.check_breakdown(1e-9)
    assert not s.tripped and s.voltage == pytest.approx(9000.0, rel=1e-9, abs=0.0)
