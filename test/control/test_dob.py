"""Disturbance observer (MODEL.md §6): F_dist_hat = L/(s + L) F_dist, and what it removes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from deva_ros.control import kernels
from deva_ros.control.params import DobVariant
from deva_ros.params import from_mapping
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sim.closed_loop import run_closed_loop

L = 100.0  # 1/s, the DOB bandwidth
T = 1e-3  # s, the default control period
FAST_SUPPLY = {"bandwidth_hz": 1e5, "slew_rate": 1e9}  # F_em follows the commands at once


# --- the filter alone -------------------------------------------------------------------------


class DisturbanceObserver:
    """The controller's DOB alone (its kernels dob_start / dob_end)."""

    def __init__(self, *, gain: float, period: float, variant: str = "momentum") -> None:
        self.constants = kernels.dob_constants(gain, period, DobVariant.of(variant))
        self.state = kernels.dob_idle()

    def start_period(self, momentum: float, known: float) -> None:
        self.state = kernels.dob_start(self.state, momentum, known)

    def end_period(self, momentum: float, known: float, h: float | None = None) -> float:
        h = self.constants.period if h is None else h
        self.state = kernels.dob_end(self.state, momentum, known, h, self.constants)
        return self.state.estimate


@pytest.mark.parametrize("variant", ["momentum", "paper_eq38"])
@pytest.mark.parametrize("interval", [None, 2.5 * T])
def test_step_disturbance_estimate_follows_first_order_response(
    variant: str, interval: float | None
) -> None:
    """p' = F_known + F_dist with F_known linear in time and a 0.2 N step of F_dist at
    t_s = 50 ms: F_dist_hat(t_k) = 0.2 (1 - exp(-L (t_k - t_s))) at every sample, for the
    nominal period and for samples 2.5 periods apart (late measurements)."""
    m, F, t_s = 0.1, 0.2, 0.05
    dob = DisturbanceObserver(gain=L, period=T, variant=variant)
    h = T if interval is None else interval

    def known(t: float) -> float:
        return 0.3 - 2.0 * t  # N

    def momentum(t: float) -> float:  # p = m v0 + int_0^t (F_known + F_dist)
        return m * 0.01 + 0.3 * t - t * t + F * max(0.0, t - t_s)

    dob.start_period(momentum(0.0), known(0.0))
    for k in range(1, round(0.2 / h) + 1):
        t = k * h
        est = dob.end_period(momentum(t), known(t), interval)
        dob.start_period(momentum(t), known(t))
        want = F * -math.expm1(-L * (t - t_s)) if t > t_s else 0.0
        assert est == pytest.approx(want, abs=1e-9)
    assert dob.state.estimate == pytest.approx(F * (1.0 - math.exp(-L * 0.15)), abs=1e-9)


def test_unstarted_period() -> None:
    """Closing a period that never started (or was closed) changes nothing."""
    dob = DisturbanceObserver(gain=L, period=T)
    assert dob.end_period(5.0, -3.0) == 0.0
    dob.start_period(0.0, 0.0)
    estimate = dob.end_period(1e-3, 0.0)  # p rose by 1e-3 kg m/s in 1 ms: 1 N unexplained
    assert estimate == pytest.approx(1.0 - math.exp(-L * T), rel=1e-12)
    assert dob.end_period(5.0, -3.0) == estimate


# --- in the closed loop -------------------------------------------------------------------


def closed_loop(**data: Any) -> dict[str, np.ndarray]:
    """Columns of a closed-loop run with the exact observer and S_d = 50, b = 10."""
    base: dict[str, Any] = {
        "S_d": {"offset": 50.0},
        "b": {"offset": 10.0},
        "controller": {"observer": "exact", "dob_gain": L},
    }
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return run_closed_loop(from_mapping(ClosedLoopScenario, base)).columns


def phasor(t: np.ndarray, y: np.ndarray, w: float) -> complex:
    """Least-squares a sin(w t) + b cos(w t) + c: the phasor a + j b of y."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    a, b, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(a, b)


def test_sine_disturbance_estimate_has_gain_and_phase_of_l_over_s_plus_l() -> None:
    """0.05 N at w = L: F_dist_hat / F_dist = L/(jL + L) = 0.707 at -45 deg, to 5 %.

    The plant holds each sample of the disturbance over the period (zero-order hold), so the
    force that acts is the sample sequence delayed by T/2 with gain sinc(w T/2); the estimate
    is compared with that force's fundamental."""
    f = L / (2.0 * math.pi)
    c = closed_loop(
        duration=2.0,
        plant={"supply": FAST_SUPPLY},
        controller={"dob_enabled": True},
        disturbance={"sine_amplitude": 0.05, "sine_frequency_hz": f},
    )
    t = c["t"]
    periods = math.floor((t[-1] - 1.0) * f)  # whole periods after the first second
    sel = t > t[-1] + T - periods / f - 1e-9
    w = L
    true = phasor(t[sel], c["F_dist"][sel], w)
    assert abs(true) == pytest.approx(0.05, rel=1e-3)  # F_dist is the disturbance alone here
    zoh = np.sinc(w * T / (2.0 * math.pi)) * np.exp(-0.5j * w * T)
    ratio = phasor(t[sel], c["controller_F_dist_hat"][sel], w) / (true * zoh)
    assert abs(ratio) == pytest.approx(1.0 / math.sqrt(2.0), rel=0.05)
    assert math.degrees(np.angle(ratio)) == pytest.approx(-45.0, rel=0.05)


STEP = {"step_times": [0.2], "step_values": [0.1]}  # N, unmeasured, from t = 0.2 s
F_INT = 0.05  # N, measured external force; at rest e = F_INT / S_d = 1 mm


def steady(c: dict[str, np.ndarray], name: str) -> float:
    """Mean of a column over the last 0.1 s (1.7 s after the disturbance step)."""
    return float(np.mean(c[name][-100:]))


def error_column(c: dict[str, np.ndarray]) -> np.ndarray:
    """True tracking error e = delta - delta_d [m]."""
    return c["plant_delta"] - c["delta_d"]


def run_with_step(dob: bool, variant: str = "momentum") -> dict[str, np.ndarray]:
    """2 s from rest at e = F_int/S_d, a 0.1 N unmeasured step at 0.2 s."""
    return closed_loop(
        duration=2.0,
        plant={"initial_delta": F_INT / 50.0},
        controller={"dob_enabled": dob, "dob_variant": variant},
        external_force={"offset": F_INT},
        disturbance=STEP,
    )


def test_without_dob_a_constant_disturbance_shifts_the_error_by_f_over_s_d() -> None:
    """DOB off: e -> (F_int + F_dist) / S_d = 3 mm."""
    c = run_with_step(dob=False)
    e = error_column(c)
    assert np.mean(e[150:200]) == pytest.approx(F_INT / 50.0, rel=0.05)  # before the step
    assert steady({"e": e}, "e") == pytest.approx((F_INT + 0.1) / 50.0, rel=5e-3)
    assert np.all(c["controller_F_dist_hat"] == 0.0)


def test_momentum_dob_removes_a_constant_disturbance() -> None:
    """MODEL.md §6: F_dist_hat -> F_dist, so e returns to F_int / S_d = 1 mm."""
    c = run_with_step(dob=True)
    e = error_column(c)
    assert steady(c, "controller_F_dist_hat") == pytest.approx(0.1, rel=0.01)
    assert steady(c, "F_dist") == pytest.approx(0.1, rel=0.01)
    assert steady({"e": e}, "e") == pytest.approx(F_INT / 50.0, rel=5e-3)
    # e = (F_int + F_dist - F_dist_hat) / S_d at rest
    rest = (F_INT + steady(c, "F_dist") - steady(c, "controller_F_dist_hat")) / 50.0
    assert steady({"e": e}, "e") == pytest.approx(rest, rel=2e-3)


def test_paper_eq38_dob_removes_only_half() -> None:
    """Eq 38 verbatim counts the compensation twice: F_dist_hat -> F_dist / 2 and
    e -> (F_int + F_dist / 2) / S_d = 2 mm."""
    c = run_with_step(dob=True, variant="paper_eq38")
    e = error_column(c)
    assert steady(c, "controller_F_dist_hat") == pytest.approx(0.05, rel=0.1)
    assert steady({"e": e}, "e") == pytest.approx((F_INT + 0.05) / 50.0, rel=0.02)
