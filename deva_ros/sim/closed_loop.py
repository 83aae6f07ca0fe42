"""The offline closed loop: the plant and the controller exactly as the ROS nodes run them.

Per control period k at t_k = k T: the profiles give the reference, the impedance and the
forces; the plant is measured; the controller answers; its voltages are held (zero-order hold)
while the plant integrates to t_{k+1} in fixed sub-steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from deva_ros.contract import (
    CONTROLLER_STATE_NAMES,
    PLANT_STATE_NAMES,
    controller_state_values,
    plant_state_values,
)
from deva_ros.control import loop as fused
from deva_ros.control.controller import Controller, ControllerState, Impedance, Reference
from deva_ros.physics.kernels import PlantX
from deva_ros.physics.plant import FORCE_LIMIT, Measurement, Plant, PlantState, sub_steps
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
    periods: Sequence[Period]  # a list, or PeriodRows (built on access) from the fused path
    columns: dict[str, NDArray[np.float64]]


COLUMN_NAMES = (
    "t", "delta_measured", "force_measured", "delta_d", "delta_d_dot", "delta_d_ddot",
    "S_d_command", "b_command", "V1_command", "V2_command", "disturbance", "F_dist",
    *(f"controller_{name}" for name in CONTROLLER_STATE_NAMES),
    *(f"plant_{name}" for name in PLANT_STATE_NAMES),
)  # fmt: skip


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
    table = np.array(rows, dtype=float).reshape(len(rows), len(COLUMN_NAMES))
    return {name: table[:, i] for i, name in enumerate(COLUMN_NAMES)}


class PeriodRows(Sequence[Period]):
    """The periods of a fused run, rebuilt as :class:`Period` objects from its table."""

    def __init__(self, table: NDArray[np.float64]) -> None:
        self.table = table  # rows of fused.run_periods

    def __len__(self) -> int:
        return len(self.table)

    @overload
    def __getitem__(self, k: int) -> Period: ...
    @overload
    def __getitem__(self, k: slice) -> list[Period]: ...
    def __getitem__(self, k: int | slice) -> Period | list[Period]:
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        r = self.table[k].tolist()
        t = r[0]
        controller = ControllerState(t, *r[12:24], r[24] != 0.0, r[25], r[26], "")
        plant = PlantState(
            t=t, delta=r[27], velocity=r[28], gamma=(r[29], r[30]), voltage=(r[34], r[35]),
            command=(r[40], r[41]), f_int=r[33], f_ve=r[31], f_em=r[32], field=(r[36], r[37]),
            watchdog=(r[42] != 0.0, r[43] != 0.0), faults=(),
        )  # fmt: skip
        return Period(
            Measurement(t, r[1], r[2]), Reference(r[3], r[4], r[5]), Impedance(r[6], r[7]),
            (r[8], r[9]), controller, plant, r[39], r[10], r[11],
        )  # fmt: skip


def fused_inputs(scenario: ClosedLoopScenario, steps: int) -> NDArray[np.float64] | None:
    """Rows (delta_d, delta_d', delta_d'', S_d, b, external force, disturbance) at every
    t_k = k T, or None when a row needs the class path (a value the controller or the plant
    refuses, a reference beyond the travel limit)."""
    sc, t = scenario, np.arange(steps) * scenario.controller.period
    inputs = np.empty((steps, 7))
    inputs[:, 0:3] = sc.delta_d.sample_array(t).T
    for i, profile in enumerate((sc.S_d, sc.b, sc.external_force, sc.disturbance)):
        inputs[:, 3 + i] = profile.sample_array(t)[0]
    ok = (
        np.isfinite(inputs).all()
        and inputs[:, 3:5].min() >= 0.0
        and np.abs(inputs[:, 5:7]).max() <= FORCE_LIMIT
        and np.abs(inputs[:, 0]).max() <= sc.controller.travel_limit
    )
    return inputs if ok else None


def fusable(scenario: ClosedLoopScenario) -> bool:
    """Whether the fused loop covers the scenario's options (ideal sensors; observers
    ``kalman`` and ``luenberger``)."""
    s = scenario.plant.sensors
    ideal = max(s.position_noise, s.force_noise, s.position_resolution, s.force_resolution)
    return ideal == 0.0 and scenario.controller.observer in ("kalman", "luenberger")


def run_fused(scenario: ClosedLoopScenario) -> ClosedLoopResult | None:
    """The run by the fused kernel (``control.loop.run_periods``); None when it does not cover
    the scenario or stopped at a period it does not handle (the class path must run)."""
    if not fusable(scenario):  # (before building the objects the class path builds again)
        return None
    loop = ClosedLoop(scenario)
    inputs = fused_inputs(scenario, loop.steps)
    if inputs is None or loop.steps < 1:
        return None
    plant, ctrl, cp = loop.plant, loop.controller, scenario.controller
    n_sub = sub_steps(loop.period, plant.params.physics_rate_hz)
    plant_c = (plant.params.mass, loop.period / n_sub)
    phi = math.exp(-cp.dob_gain * cp.period)  # DisturbanceObserver: exp(-L T)
    ctrl_c = (cp.mass, cp.period, cp.v_max, cp.field_limit, float(cp.dob_enabled), cp.dob_gain,
              phi, float(cp.dob_variant == "paper_eq38"))  # fmt: skip
    x = PlantX(plant.delta, plant.velocity, plant.gamma[0], plant.gamma[1])
    s1, s2 = (s.kernel_state() for s in plant.supplies)
    out = np.zeros((loop.steps, fused.N_COLUMNS))
    try:
        done = fused.run_periods(
            inputs, out, x, s1, s2, n_sub, plant_c, plant.films.constants,
            plant.environment.constants, plant.supplies[0].constants, ctrl_c,
            np.array(ctrl.observer.gains[0]), ctrl.films.constants, ctrl.law.constants,
        )  # fmt: skip
    except ArithmeticError:  # e.g. a division by zero the class path reports as a fault
        return None
    if done < loop.steps:
        return None
    columns = {name: out[:, i] for i, name in enumerate(COLUMN_NAMES)}
    return ClosedLoopResult(scenario, PeriodRows(out), columns)


def run_class_path(
    scenario: ClosedLoopScenario, progress: Callable[[float], None] | None = None
) -> ClosedLoopResult:
    """The run period by period through :class:`ClosedLoop` (the nodes' objects)."""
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


def run_closed_loop(
    scenario: ClosedLoopScenario,
    progress: Callable[[float], None] | None = None,
    *,
    fused_loop: bool = True,
) -> ClosedLoopResult:
    """Run the whole scenario; ``progress`` is called with the fraction done.

    The fused kernel runs it when it covers the scenario (same kernels, same order: equal
    results); else, or with ``fused_loop=False``, the class path does."""
    result = run_fused(scenario) if fused_loop else None
    if result is None:
        return run_class_path(scenario, progress)
    if progress is not None:
        progress(1.0)
    return result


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
