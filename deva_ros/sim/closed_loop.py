"""The offline closed loop: the plant and the controller exactly as the ROS nodes run them.

Per control period k at t_k = k T: the profiles give the reference, the impedance and the
forces; the plant is measured; the controller answers; its voltages are held (zero-order hold)
while the plant integrates to t_{k+1} in fixed sub-steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from deva_ros.contract import (
    CONTROLLER_STATE_NAMES,
    PLANT_STATE_NAMES,
    controller_state_values,
    plant_state_values,
)
from deva_ros.control.controller import Controller, ControllerState, Impedance, Reference
from deva_ros.physics.plant import Measurement, Plant, PlantState
from deva_ros.scenarios import ClosedLoopScenario


@dataclass(frozen=True)
class Period:
    """Everything that crossed the loop in one control period (at time t_k)."""

    measurement: Measurement
    reference: Reference
    impedance: Impedance
    command: tuple[float, float]  # V
    controller: ControllerState
    plant: PlantState  # ground truth at t_k
    external_force: float  # N, the applied external force (part of F_int) during the period
    disturbance: float  # N, the unmeasured force applied during the period
    f_dist: float  # N, the force the controller's model does not explain at t_k (MODEL.md §6)


def scenario_inputs(
    scenario: ClosedLoopScenario, t: float
) -> tuple[Reference, Impedance, float, float]:
    """Reference, impedance, external force [N] and disturbance [N] of a scenario at t [s]."""
    sc = scenario
    reference = Reference(*sc.delta_d.sample(t))
    impedance = Impedance(sc.S_d.sample(t)[0], sc.b.sample(t)[0])
    return reference, impedance, sc.external_force.sample(t)[0], sc.disturbance.sample(t)[0]


class ClosedLoop:
    """Plant + controller of a scenario, advanced one control period at a time."""

    def __init__(self, scenario: ClosedLoopScenario) -> None:
        self.scenario = scenario
        self.plant = Plant(scenario.plant)
        self.controller = Controller(scenario.controller)
        self.period = scenario.controller.period
        self.steps = round(scenario.duration / self.period)
        self.k = 0

    def advance(self) -> Period:
        """Run period k and integrate the plant to t_{k+1}."""
        t = self.k * self.period
        reference, impedance, f_ext, f_dist = scenario_inputs(self.scenario, t)
        self.plant.set_inputs(f_ext, f_dist)
        measurement = self.plant.measure()
        truth = self.plant.state
        u_past = self.controller.applied_inputs  # held during the period ending now
        command, state = self.controller.step(measurement, reference, impedance, truth)
        self.plant.step(self.period, command)
        self.k += 1
        # m delta'' = F_int - F_ve_hat - F_em_model(delta, u) + F_dist  (MODEL.md §6)
        model_f_em = self.controller.films.f_em(truth.delta, *u_past)
        unexplained = f_dist + (state.F_ve_hat - truth.f_ve) + (model_f_em - truth.f_em)
        return Period(
            measurement, reference, impedance, command, state, truth, f_ext, f_dist, unexplained
        )


@dataclass(frozen=True)
class ClosedLoopResult:
    """A finished run: the periods and their values as named columns (one row per period)."""

    scenario: ClosedLoopScenario
    periods: list[Period]
    columns: dict[str, NDArray[np.float64]]


def columns_of(periods: list[Period]) -> dict[str, NDArray[np.float64]]:
    """Named columns: t, measured, reference, impedance, command, controller_*, plant_*."""
    rows = []
    for p in periods:
        row = [
            p.measurement.t, p.measurement.delta, p.measurement.force,
            p.reference.delta, p.reference.velocity, p.reference.acceleration,
            p.impedance.S_d, p.impedance.b, p.command[0], p.command[1], p.disturbance, p.f_dist,
            *controller_state_values(p.controller),
            *plant_state_values(p.plant),
        ]  # fmt: skip
        rows.append(row)
    names = [
        "t", "delta_measured", "force_measured", "delta_d", "delta_d_dot", "delta_d_ddot",
        "S_d_command", "b_command", "V1_command", "V2_command", "disturbance", "F_dist",
        *(f"controller_{name}" for name in CONTROLLER_STATE_NAMES),
        *(f"plant_{name}" for name in PLANT_STATE_NAMES),
    ]  # fmt: skip
    table = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return {name: table[:, i] for i, name in enumerate(names)}


def run_closed_loop(
    scenario: ClosedLoopScenario, progress: Callable[[float], None] | None = None
) -> ClosedLoopResult:
    """Run the whole scenario; ``progress`` is called with the fraction done."""
    loop = ClosedLoop(scenario)
    periods = []
    every = max(1, loop.steps // 200)
    for k in range(loop.steps):
        periods.append(loop.advance())
        if progress is not None and k % every == 0:
            progress(k / loop.steps)
    if progress is not None:
        progress(1.0)
    return ClosedLoopResult(scenario, periods, columns_of(periods))


def ideal_response(
    columns: dict[str, NDArray[np.float64]], *, mass: float, delta0: float | None = None
) -> NDArray[np.float64]:
    """delta_ideal [m]: the output that obeys m e'' + b e' + S_d e = F_int (Eq 28) exactly,
    for the reference, impedance and F_int of a run (held between samples).

    The error dynamics are integrated exactly per period (matrix exponential); delta and
    delta' stay continuous across abrupt reference steps, so e jumps there as it must.
    """
    t = columns["t"]
    h = float(t[1] - t[0])
    ref = (columns["delta_d"], columns["delta_d_dot"], columns["delta_d_ddot"])
    S, b, f_int = columns["S_d_command"], columns["b_command"], columns["plant_F_int"]
    out = np.empty_like(t)
    pos = float(ref[0][0]) if delta0 is None else delta0
    vel = float(ref[1][0])
    cache: dict[tuple[float, float], NDArray[np.float64]] = {}
    for k in range(len(t)):
        out[k] = pos
        key = (float(S[k]), float(b[k]))
        if key not in cache:
            a = np.array([[0.0, 1.0, 0.0], [-key[0] / mass, -key[1] / mass, 1.0 / mass],
                          [0.0, 0.0, 0.0]])  # fmt: skip
            cache[key] = scipy.linalg.expm(a * h)
        d, v, acc = ref[0][k], ref[1][k], ref[2][k]
        e, e_dot, _ = cache[key] @ np.array([pos - d, vel - v, f_int[k]])
        # the reference just before t_{k+1} (a step at t_{k+1} is not yet taken)
        pos = d + h * v + 0.5 * h * h * acc + e
        vel = v + h * acc + e_dot
    return out


def summary(result: ClosedLoopResult) -> str:
    """A few headline figures of a run, as text."""
    c = result.columns
    e = c["plant_delta"] - c["delta_d"]
    raised = c["controller_S_c"] > c["S_d_command"] * (1.0 + 1e-6)
    volts = (c["V1_command"], c["V2_command"])
    lines = [
        f"periods: {len(c['t'])} at {1.0 / result.scenario.controller.period:g} Hz, "
        f"{result.scenario.duration:g} s",
        f"error e = delta - delta_d: rms {np.sqrt(np.mean(e**2)) * 1e3:.4f} mm, "
        f"max |e| {np.max(np.abs(e)) * 1e3:.4f} mm",
        f"stiffness raised (S_c > S_d): {100 * raised.mean():.1f} % of the time, "
        f"max S_c {np.max(c['controller_S_c']):.1f} N/m",
        f"voltages: {min(v.min() for v in volts):.1f} V to {max(v.max() for v in volts):.0f} V; "
        f"infeasible periods: {int(c['controller_infeasible'].sum())}",
    ]
    return "\n".join(lines)
