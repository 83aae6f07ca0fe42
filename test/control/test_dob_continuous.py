"""The sampled DOB against its continuous-time ideal (MODEL.md §6, issue 17).

fig10 with a 20 % film mismatch (the plant's films off the controller's model: C1 x 1.2,
c0 = 0.80, c1 = 0.25, c2 = -0.05, alpha x 0.9). The reference is written here from MODEL.md
alone, not from the project's kernels: the plant (Eq 6, 14-21 and the HV supply's first-order
lag and slew limit of §8), the controller evaluated continuously (the open-loop gamma copy of
Eq 14 driven by delta, the true delta', the law of §5 with co-contraction, the DOB of §6 in its
momentum form, L = 100 1/s), integrated by LSODA; delta_ideal is Eq 28 integrated the same way
(test/lsoda_reference.py).
The project's default DOB must give RMS(delta - delta_ideal) within 10 % of the reference and
max |delta - delta_ideal| within 15 %.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from lsoda_reference import eq28, piecewise
from numpy.typing import NDArray

from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.closed_loop import run_closed_loop

Arr = NDArray[np.float64]

# MODEL.md §1
R_M, R_m, D, T0, LAMBDA_P, LAMBDA_R = 0.040, 0.012, 0.020, 1.5e-3, 4.0, 1.6
EPS, XI = 4.5 * 8.85e-12, 0.93
VOLUME = math.pi * (R_M**2 - R_m**2) * T0 / LAMBDA_P**2
S = R_M - R_m
L2 = LAMBDA_P / LAMBDA_R
MASS, L_DOB, U_MIN, V_MAX = 0.1, 100.0, 1.0, 1e4  # kg, 1/s, V^2, V
SUPPLY_DECAY, SLEW = 2.0 * math.pi * 500.0, 2.0e6  # 1/s, V/s (the plant's defaults)

NOMINAL = {"C1": 30488.0, "c0": 0.83, "c1": 0.22, "c2": -0.05, "chi": 0.6}
PLANT = {"C1": 30488.0 * 1.2, "c0": 0.80, "c1": 0.25, "c2": -0.05, "chi": 0.6 * 0.9}
# fig10 ships its own mismatch (with v1); this one is the issue's. The mismatched plant needs
# up to 141 MV/m at delta_d = 8 mm: the controller may command up to the breakdown field.
OVERRIDES: dict[str, Any] = {
    **{f"plant.films.{k}": v for k, v in PLANT.items()}, "plant.films.v1": 4.30,
    "plant.mass": MASS, "controller.mass": MASS, "controller.field_limit": 150e6,
}  # fmt: skip


class Films:
    """One film pair's constants (MODEL.md §1-3) and forces."""

    def __init__(self, C1: float, c0: float, c1: float, c2: float, chi: float) -> None:
        v1, v2 = 4.30, 0.70
        self.C = (C1, 151.0, 8.0)
        self.D = 1.0 / c0  # Eq 19
        self.B = (-v1 * c1 / c0, -v2 * c2 / c0)  # Eq 17
        self.v = (v1, v2)
        self.alpha = chi * math.pi**2 * (R_M + R_m) ** 2 * EPS / VOLUME  # Eq 11

    def f_qs(self, x: float) -> float:
        """Quasi-static force of one film at cone height x (Eq 6)."""
        l1 = L2 * math.sqrt(1.0 + x * x / S**2)
        i1 = l1**2 + L2**2 + 1.0 / (l1**2 * L2**2) - 3.0
        w = sum((i + 1) * c * i1**i for i, c in enumerate(self.C))
        return XI * VOLUME * w * (l1 * L2 - 1.0 / (l1**3 * L2)) * x / (S * math.hypot(x, S))

    def f_in(self, delta: float) -> float:
        return self.f_qs(D + delta) - self.f_qs(D - delta)

    def f_em(self, delta: float, u1: float, u2: float) -> float:
        """Eq 20 with u = V^2."""
        return self.alpha * D * (u2 - u1) - self.alpha * delta * (u1 + u2)


def continuous_loop(columns: dict[str, Arr], plant: Films, model: Films, dob: bool) -> Arr:
    """delta [m] of the continuous-time loop for the run's reference, S_d, b and F_int.

    State: delta, delta', plant gamma1, gamma2, the controller's gamma copy (2), p_hat,
    the supplies' V1, V2."""
    k = 2.0 * model.alpha * D

    def rhs(_t: float, y: Arr, r: float, f_int: float, S_d: float, b: float) -> list[float]:
        delta, v, g1, g2, h1, h2, p_hat, V1, V2 = y
        fin_m = model.f_in(delta)
        f_ve_hat = h1 + h2 + model.D * fin_m  # Eq 15 on the model
        f_hat = -L_DOB * (p_hat - MASS * v) if dob else 0.0  # Eq 36-37
        f_star = -f_ve_hat + b * v + S_d * (delta - r) + f_hat  # Eq 25 (delta_d' = 0)
        S_c = max(S_d, (k * U_MIN + f_star) / (D - delta), (k * U_MIN - f_star) / (D + delta))
        u1 = min(max((S_c * (D - delta) - f_star) / k, U_MIN), V_MAX**2)
        u2 = min(max((S_c * (D + delta) + f_star) / k, U_MIN), V_MAX**2)
        fin_p = plant.f_in(delta)
        f_ve = g1 + g2 + plant.D * fin_p
        accel = (f_int - f_ve - plant.f_em(delta, V1 * V1, V2 * V2)) / MASS  # Eq 21
        known = f_int - f_ve_hat - model.f_em(delta, u1, u2)  # MODEL.md §6

        def supply(command: float, out: float) -> float:
            return min(max(SUPPLY_DECAY * (command - out), -SLEW), SLEW)

        return [v, accel,
                -plant.v[0] * g1 + plant.B[0] * fin_p, -plant.v[1] * g2 + plant.B[1] * fin_p,
                -model.v[0] * h1 + model.B[0] * fin_m, -model.v[1] * h2 + model.B[1] * fin_m,
                known + f_hat, supply(math.sqrt(u1), V1), supply(math.sqrt(u2), V2)]  # fmt: skip

    keys = np.stack([columns[n] for n in ("delta_d", "plant_F_int", "S_d_command", "b_command")],
                    axis=1)  # fmt: skip
    # steps left to LSODA's error control (the inputs are held, the clamps are of the state):
    # delta agrees with steps of at most one period to 3e-11 m (the RMS compared is 2e-5 m)
    return piecewise(rhs, [0.0] * 9, columns["t"], keys, math.inf)[:, 0]


def fig10(**extra: Any) -> dict[str, Arr]:
    scenario = load_scenario("fig10", {**OVERRIDES, **extra})
    assert isinstance(scenario, ClosedLoopScenario)
    c = run_closed_loop(scenario).columns
    assert not c["controller_infeasible"].any() and not c["plant_fault"].any()
    assert not c["delta_d_dot"].any() and not c["delta_d_ddot"].any()  # steps only
    return c


def rms_max(x: Arr) -> tuple[float, float]:
    return float(np.sqrt(np.mean(x**2))), float(np.max(np.abs(x)))


def test_without_dob_the_reference_and_the_project_agree() -> None:
    """The reference's plant and law are the project's: with the DOB off the two loops agree to
    0.2 % of their (large) deviation from Eq 28, so what differs with it is the DOB."""
    c = fig10(**{"controller.dob_enabled": False, "duration": 10.0})
    ideal = eq28(c, MASS, 0.0, 0.0)
    reference = continuous_loop(c, Films(**PLANT), Films(**NOMINAL), dob=False)
    deviation = rms_max(reference - ideal)[0]
    agreement = rms_max(c["plant_delta"] - reference)[0]
    print(f"without DOB: {deviation * 1e6:.1f} um from Eq 28, {agreement * 1e6:.3f} um apart")
    assert deviation > 2e-4  # m: F_dist / S_d after the 0.05 N step of F_int at 5 s
    assert agreement < 2e-3 * deviation


@pytest.fixture(scope="module")
def dob_runs() -> dict[str, tuple[float, float]]:
    """RMS and max of delta - delta_ideal [m]: the continuous reference, the default DOB and
    the DOB without prediction (dob_predict false)."""
    c = fig10()
    ideal = eq28(c, MASS, 0.0, 0.0)
    reference = continuous_loop(c, Films(**PLANT), Films(**NOMINAL), dob=True)
    held = fig10(**{"controller.dob_predict": False})
    return {
        "continuous": rms_max(reference - ideal),
        "default": rms_max(c["plant_delta"] - ideal),
        "held": rms_max(held["plant_delta"] - ideal),
    }


def test_default_dob_matches_the_continuous_dob(dob_runs: dict[str, tuple[float, float]]) -> None:
    """RMS within 10 %, max within 15 % (measured: 22.7 / 268 um continuous, 23.9 / 284 um)."""
    (rms_c, max_c), (rms_d, max_d) = dob_runs["continuous"], dob_runs["default"]
    print(f"continuous {rms_c * 1e6:.2f} / {max_c * 1e6:.1f} um, "
          f"default {rms_d * 1e6:.2f} / {max_d * 1e6:.1f} um")  # fmt: skip
    assert 15e-6 < rms_c < 35e-6  # the mismatch leaves a transient of tens of um
    assert rms_d == pytest.approx(rms_c, rel=0.10)
    assert max_d == pytest.approx(max_c, rel=0.15)


def test_holding_the_sampled_estimate_lags_the_continuous_dob(
    dob_runs: dict[str, tuple[float, float]],
) -> None:
    """Without the one-period prediction (and the observer blind to F_dist_hat) the loop is
    about 28 % worse than the continuous DOB (29.1 / 341 um): what the default removes."""
    (rms_c, max_c), (rms_h, max_h) = dob_runs["continuous"], dob_runs["held"]
    assert rms_h > 1.2 * rms_c
    assert max_h > 1.2 * max_c
