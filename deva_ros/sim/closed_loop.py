"""The offline closed loop: the plant and the controller exactly as the ROS nodes run them.

Per control period k at t_k = k T: the profiles give the reference, the impedance and the
forces; the plant is measured; the controller answers; its voltages are held (zero-order hold)
while the plant integrates to t_{k+1} in fixed sub-steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import overload

import numpy as np
from numpy.typing import NDArray

from deva_ros.contract import controller_state_values, plant_state_values
from deva_ros.control.controller import (
    Controller,
    ControllerState,
    Impedance,
    Reference,
    controller_kernel,
    controller_state,
)
from deva_ros.control.kernels import Report, unexplained_force
from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import (
    SupplyState,
    Truth,
    env_constants,
    film_constants,
    sensor_constants,
    supply_constants,
)
from deva_ros.physics.params import PlantParams, SensorParams
from deva_ros.physics.plant import FORCE_LIMIT, Measurement, Plant, PlantState, sub_steps
from deva_ros.physics.sensors import Sensors
from deva_ros.scenarios import ClosedLoopScenario, scenario_inputs
from deva_ros.sim import loop as fused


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
        unexplained = unexplained_force(f_dist, state.F_ve_hat, truth.f_ve, truth.delta, *u_past,
                                        truth.f_em, self.controller.constants.film)  # fmt: skip
        return Period(
            measurement, reference, impedance, command, state, truth, f_ext, f_dist, unexplained
        )


@dataclass(frozen=True)
class ClosedLoopResult:
    """A finished run: the periods and their values as named columns (one row per period)."""

    scenario: ClosedLoopScenario
    periods: Sequence[Period]  # a list, or PeriodRows (built on access) from the fused path
    columns: dict[str, NDArray[np.float64]]
    notes: tuple[str, ...] = ()  # how it was run where that is worth telling (sim prints them)


@dataclass(frozen=True)
class FusedRefusal:
    """Why the fused kernel could not run a scenario to its end: the class path must run it
    (and raise the error, where there is one)."""

    reason: str
    period: int | None = None  # the control period it stopped in (None: it did not start)

    @property
    def note(self) -> str:
        """The note of a run the class path ran instead."""
        return f"run period by period through ClosedLoop: the fused kernel {self.reason}"


COLUMN_NAMES = fused.TABLE_COLUMNS[: fused.AT_EXTRA]  # loop, controller_*, plant_*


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

    def __init__(self, table: NDArray[np.float64], breakdown_field: float) -> None:
        self.table = table  # rows of fused.run_periods (fused.TABLE_COLUMNS)
        self.breakdown_field = breakdown_field  # V/m, of the plant's supplies (fault texts)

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
        row = fused.LoopRow(*r[: fused.AT_CONTROLLER])
        report = Report(*r[fused.AT_CONTROLLER : fused.AT_PLANT])
        truth = Truth(*r[fused.AT_PLANT : fused.AT_EXTRA])
        s1 = SupplyState(*r[fused.AT_SUPPLY1 : fused.AT_SUPPLY2])
        s2 = SupplyState(*r[fused.AT_SUPPLY2 :])
        external_force, fault = r[fused.AT_EXTRA : fused.AT_SUPPLY1]
        return Period(
            Measurement(row.t, row.delta_measured, row.force_measured),
            Reference(row.delta_d, row.delta_d_dot, row.delta_d_ddot),
            Impedance(row.S_d_command, row.b_command), (row.V1_command, row.V2_command),
            controller_state(row.t, report, int(fault), row.delta_d),
            PlantState.of(row.t, truth, s1, s2, self.breakdown_field),
            external_force, row.disturbance, row.F_dist,
        )  # fmt: skip


def plant_constants(p: PlantParams, period: float) -> fused.PlantConstants:
    """The kernels' constants of a plant for control periods of ``period`` [s] (sub-steps
    as ``Plant.step``)."""
    n = sub_steps(period, p.physics_rate_hz)
    return fused.PlantConstants(film_constants(p.films), env_constants(p.environment),
                                supply_constants(p.supply), sensor_constants(p.sensors),
                                p.mass, period / n, float(n))  # fmt: skip


def measurement_noise(p: SensorParams, steps: int) -> NDArray[np.float64]:
    """The draws of the measurement of each of ``steps`` periods, shape (steps, 2): the
    sensors' seeded stream (each period measures twice, in ClosedLoop.advance and in
    Plant.step, and uses the first); shape (0, 2) for ideal sensors."""
    if not (p.position_noise or p.force_noise):
        return np.zeros((0, 2))
    return np.ascontiguousarray(Sensors(p).draws(2 * steps)[::2])


STOPS = {  # fused.Stop -> what happened (the class path raises the error itself)
    fused.Stop.FORCE: f"met an input force beyond +-{FORCE_LIMIT:g} N (the plant refuses it)",
    fused.Stop.NOT_CONVERGED: "met an implicit stage that did not converge",
}


def run_fused(scenario: ClosedLoopScenario) -> ClosedLoopResult | FusedRefusal:
    """The run by the fused kernel (``sim.loop.run_periods``), or why it stopped (a force
    the plant refuses, a stage that did not converge, no period to run): the class path must
    then run and report."""
    sc, period = scenario, scenario.controller.period
    steps = round(sc.duration / period)
    if steps < 1:
        return FusedRefusal(f"has no period to run (duration {sc.duration:g} s < T {period:g} s)")
    pc = plant_constants(sc.plant, period)
    cc, gains = controller_kernel(sc.controller)
    start = fused.initial_state(sc.plant.initial_delta, sc.controller.S_d, sc.controller.b, pc)
    out = np.zeros((steps, len(fused.TABLE_COLUMNS)))
    noise = measurement_noise(sc.plant.sensors, steps)
    try:
        done, stop = fused.run_periods(out, sc.profile_table, noise, start, pc, cc, gains)
    except ArithmeticError as err:  # (Python kernels only) e.g. an overflow the class path reports
        return FusedRefusal(f"raised {type(err).__name__}: {err}")
    if stop != fused.Stop.NONE:
        k = done if stop == fused.Stop.FORCE else done - 1
        return FusedRefusal(f"{STOPS[fused.Stop(stop)]} in period {k} (t = {k * period:g} s)", k)
    columns = {name: out[:, i] for i, name in enumerate(COLUMN_NAMES)}
    return ClosedLoopResult(sc, PeriodRows(out, sc.plant.supply.breakdown_field), columns)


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

    The fused kernel runs it (same kernels, same order: equal results); where it stops, or
    with ``fused_loop=False``, the class path does (and raises the error; a run it finishes
    notes why the fused kernel did not, :class:`FusedRefusal`)."""
    result = run_fused(scenario) if fused_loop else None
    if result is None:
        return run_class_path(scenario, progress)
    if isinstance(result, FusedRefusal):
        ran = run_class_path(scenario, progress)
        return replace(ran, notes=(*ran.notes, result.note))
    if progress is not None:
        progress(1.0)
    return result


def expm_stack(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """exp(a[i]) for a stack of small matrices, in numpy (scipy's expm loops per matrix).

    Taylor series to degree 18 after scaling by 2^-s so that every ||a[i]||_1 <= 1/2
    (truncation error < 1e-22), then s squarings.
    """
    norm = float(np.max(np.abs(a).sum(axis=-2), initial=0.0))
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / 2.0**squarings
    term = np.broadcast_to(np.eye(a.shape[-1]), a.shape).copy()
    out = term.copy()
    for n in range(1, 19):
        term = term @ x / n
        out += term
    for _ in range(squarings):
        out = out @ out
    return out


def plant_start(columns: dict[str, NDArray[np.float64]]) -> tuple[float, float]:
    """(delta, delta') [m, m/s] of the plant at a run's first sample: ``plant_delta`` (else
    ``delta_measured``) and ``plant_delta_dot`` (else 0: every run starts at rest)."""
    for name in ("plant_delta", "delta_measured"):
        if name in columns and len(columns[name]) and math.isfinite(columns[name][0]):
            delta0 = float(columns[name][0])
            break
    else:
        raise ValueError("ideal_response: no plant_delta or delta_measured: pass delta0")
    velocity = columns.get("plant_delta_dot")
    if velocity is not None and len(velocity) and math.isfinite(velocity[0]):
        return delta0, float(velocity[0])
    return delta0, 0.0


def ideal_response(
    columns: dict[str, NDArray[np.float64]],
    *,
    mass: float,
    delta0: float | None = None,
    velocity0: float | None = None,
) -> NDArray[np.float64]:
    """delta_ideal [m]: the output that obeys m e'' + b e' + S_d e = F_int (Eq 28) exactly,
    for the reference, impedance and F_int of a run (held between samples), starting from
    the plant's delta0 [m] and velocity0 [m/s] at the first sample (None: the run's own,
    :func:`plant_start`), not from the reference's.

    The error dynamics are integrated exactly per period (matrix exponential); delta and
    delta' stay continuous across abrupt reference steps, so e jumps there as it must.
    """
    if delta0 is None or velocity0 is None:
        start = plant_start(columns)
        delta0 = start[0] if delta0 is None else delta0
        velocity0 = start[1] if velocity0 is None else velocity0
    t = columns["t"]
    h = float(t[1] - t[0])
    ref = (columns["delta_d"], columns["delta_d_dot"], columns["delta_d_ddot"])
    S, b, f_int = columns["S_d_command"], columns["b_command"], columns["plant_F_int"]
    # one matrix exponential per distinct (S_d, b), all in one batched call
    keys, inverse = np.unique(np.stack([S, b], axis=1), axis=0, return_inverse=True)
    a = np.zeros((len(keys), 3, 3))
    a[:, 0, 1] = 1.0
    a[:, 1, 0], a[:, 1, 1], a[:, 1, 2] = -keys[:, 0] / mass, -keys[:, 1] / mass, 1.0 / mass
    phi = np.ascontiguousarray(expm_stack(a * h)[:, :2, :])  # (e, e', F_int) -> (e, e')
    inputs = np.ascontiguousarray(np.stack([*ref, f_int], axis=1), dtype=np.float64)
    out = np.empty_like(t)
    _ideal_path(inputs, phi, inverse.ravel().astype(np.int64), h, float(delta0),
                float(velocity0), out)  # fmt: skip
    return out


@kernel
def _ideal_path(
    inputs: NDArray[np.float64], phi: NDArray[np.float64], index: NDArray[np.int64], h: float,
    pos: float, vel: float, out: NDArray[np.float64],
) -> None:  # fmt: skip
    """delta_ideal into ``out``: per period k, inputs[k] = (delta_d, delta_d', delta_d'', F_int)
    and phi[index[k]] the error map of its (S_d, b) over one period h."""
    for k in range(inputs.shape[0]):
        out[k] = pos
        d, v, acc, f = inputs[k, 0], inputs[k, 1], inputs[k, 2], inputs[k, 3]
        p = phi[index[k]]
        e = p[0, 0] * (pos - d) + p[0, 1] * (vel - v) + p[0, 2] * f
        e_dot = p[1, 0] * (pos - d) + p[1, 1] * (vel - v) + p[1, 2] * f
        # the reference just before t_{k+1} (a step at t_{k+1} is not yet taken)
        pos = d + h * v + 0.5 * h * h * acc + e
        vel = v + h * acc + e_dot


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
