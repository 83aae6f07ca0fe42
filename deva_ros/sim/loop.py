"""The closed loop as compiled kernels: one control period of plant and controller
(:func:`period`), and the fused driver that runs a whole scenario (:func:`run_periods`).

:func:`period` does what ``sim.closed_loop.ClosedLoop.advance`` does with the objects the ROS
nodes use (``Plant.set_inputs``, ``measure``, ``state``, ``Controller.step``,
``Plant.step``), in the same order and with the same kernels, so the results are equal
(``test/sim/test_fused_loop.py``); the batch driver (``sim.batch``) runs the same period for many
members at once.

The table the fused driver writes has one row per period (values at t_k), its columns named by
TABLE_COLUMNS: the loop's (:class:`LoopRow`), the controller's report (``controller_*``), the
plant's truth (``plant_*``), then EXTRA_COLUMNS (the external force, the controller's
:class:`~deva_ros.control.kernels.Fault` and both supplies' states, before the period's
command).
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.kernels import (
    ControllerConstants,
    ControlState,
    Gains,
    Report,
    control_period,
    unexplained_force,
)
from deva_ros.control.kernels import initial_state as controller_initial_state
from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import (
    Env,
    Film,
    PlantX,
    Sensor,
    Supply,
    SupplyState,
    Truth,
    advance,
    at_rest,
    env_force,
    measure,
    supply_command,
    truth,
)
from deva_ros.physics.plant import FORCE_LIMIT
from deva_ros.scenarios import Inputs, inputs_at

Table = NDArray[np.float64]


class Stop(enum.IntEnum):
    """Why a driver stopped before the end (the class path then reports it)."""

    NONE = 0
    FORCE = 1  # an input force beyond +-FORCE_LIMIT (Plant.set_inputs refuses it)
    NOT_CONVERGED = 2  # an implicit stage did not converge (Plant.step raises)


class PlantConstants(NamedTuple):
    """Everything constant in a plant's control period."""

    film: Film
    env: Env
    supply: Supply  # (both supplies share their parameters)
    sensor: Sensor
    mass: float  # kg
    h: float  # s, physics sub-step
    n: float  # sub-steps per control period


class LoopState(NamedTuple):
    """Plant and controller between periods."""

    t: float  # s, the plant's time
    x: PlantX
    s1: SupplyState
    s2: SupplyState
    control: ControlState


class LoopRow(NamedTuple):
    """What crossed the loop in a period, besides the controller's and the plant's state."""

    t: float  # s
    delta_measured: float  # m
    force_measured: float  # N
    delta_d: float  # m
    delta_d_dot: float  # m/s
    delta_d_ddot: float  # m/s^2
    S_d_command: float  # N/m
    b_command: float  # N s/m
    V1_command: float  # V
    V2_command: float  # V
    disturbance: float  # N
    F_dist: float  # N, what the controller's model does not explain (MODEL.md §6)


EXTRA_COLUMNS = (
    "external_force", "controller_fault",
    *(f"supply{i}_{name}" for i in (1, 2) for name in SupplyState._fields),
)  # fmt: skip
TABLE_COLUMNS = (
    *LoopRow._fields,
    *(f"controller_{name}" for name in Report._fields),
    *(f"plant_{name}" for name in Truth._fields),
    *EXTRA_COLUMNS,
)  # fmt: skip
AT_CONTROLLER = len(LoopRow._fields)  # column offsets
AT_PLANT = AT_CONTROLLER + len(Report._fields)
AT_EXTRA = AT_PLANT + len(Truth._fields)
AT_SUPPLY1 = AT_EXTRA + 2
AT_SUPPLY2 = AT_SUPPLY1 + len(SupplyState._fields)


@kernel
def initial_state(initial_delta: float, S_d: float, b: float, pc: PlantConstants) -> LoopState:
    """At rest at initial_delta [m] with relaxed films, supplies off, a fresh controller with
    the impedance (S_d, b), t = 0 (``Plant.reset``, ``Controller.reset``)."""
    off = SupplyState(0.0, 0.0, -math.inf, pc.supply.watchdog, 0.0, 0.0)
    return LoopState(0.0, at_rest(initial_delta, pc.film), off, off,
                     controller_initial_state(S_d, b))  # fmt: skip


@kernel
def period(
    st: LoopState, k: int, profiles: Table, noise: Table, pc: PlantConstants,
    cc: ControllerConstants, gains: Gains,
) -> tuple[LoopState, Inputs, LoopRow, Report, Truth, int, int]:  # fmt: skip
    """Period k: the profiles' inputs at t_k = k T applied, measured (``noise``: the
    standard-normal draws of each period's measurement, rows (position, force); no rows:
    ideal sensors), the controller's answer held while the plant advances to t_{k+1}.

    Returns the new state, the inputs and the period's values (at t_k), the controller's
    Fault and the :class:`Stop` (FORCE: the period must not be used; NOT_CONVERGED: the
    state is that of the last sub-step completed).
    """
    inp = inputs_at(profiles, k * cc.control.period)
    allowed = abs(inp.external_force) <= FORCE_LIMIT and abs(inp.disturbance) <= FORCE_LIMIT
    stop = Stop.NONE.value if allowed else Stop.FORCE.value  # as Plant.set_inputs
    draws = (noise[k, 0], noise[k, 1]) if k < noise.shape[0] else (0.0, 0.0)
    x, t = st.x, st.t
    f_int = env_force(x.delta, x.velocity, inp.external_force, pc.env)[0]  # Plant.set_inputs
    md, mf = measure(x.delta, f_int, draws[0], draws[1], pc.sensor)  # Plant.measure
    tr = truth(x, f_int, st.s1, st.s2, pc.film)  # Plant.state
    ref = (inp.delta_d, inp.delta_d_dot, inp.delta_d_ddot)
    up1, up2 = st.control.u1, st.control.u2  # held during the period ending now
    cs, rep, fault = control_period(st.control, t, md, mf, ref, inp.S_d, inp.b, True, x, cc,
                                    gains)  # fmt: skip
    s1 = supply_command(st.s1, rep.V1, t, pc.supply)  # Plant.step
    s2 = supply_command(st.s2, rep.V2, t, pc.supply)
    y = advance(int(pc.n), pc.h, t, x, s1, s2, pc.mass, inp.external_force, inp.disturbance,
                pc.film, pc.env, pc.supply)  # fmt: skip
    if not y.ok and stop == Stop.NONE.value:
        stop = Stop.NOT_CONVERGED.value
    unexplained = unexplained_force(inp.disturbance, rep.F_ve_hat, tr.F_ve, x.delta, up1, up2,
                                    tr.F_em, cc.film)  # fmt: skip
    row = LoopRow(t, md, mf, ref[0], ref[1], ref[2], inp.S_d, inp.b, rep.V1, rep.V2,
                  inp.disturbance, unexplained)  # fmt: skip
    return LoopState(y.t, y.x, y.s1, y.s2, cs), inp, row, rep, tr, fault, stop


@kernel
def put(row: NDArray[np.float64], at: int, values: tuple[float, ...]) -> None:
    """row[at:at + len(values)] = values (a named tuple of floats)."""
    for i in range(len(values)):
        row[at + i] = values[i]


@kernel
def run_periods(
    out: Table, profiles: Table, noise: Table, st: LoopState, pc: PlantConstants,
    cc: ControllerConstants, gains: Gains,
) -> tuple[int, int]:  # fmt: skip
    """The fused loop: one :func:`period` per row of ``out`` from ``st``, its values written
    into the row (TABLE_COLUMNS). Returns the periods written and the :class:`Stop`."""
    for k in range(out.shape[0]):
        s1, s2 = st.s1, st.s2
        st, inp, row, rep, tr, fault, stop = period(st, k, profiles, noise, pc, cc, gains)
        if stop == Stop.FORCE.value:
            return k, stop
        r = out[k]
        put(r, 0, row)
        put(r, AT_CONTROLLER, rep)
        put(r, AT_PLANT, tr)
        r[AT_EXTRA], r[AT_EXTRA + 1] = inp.external_force, fault
        put(r, AT_SUPPLY1, s1)
        put(r, AT_SUPPLY2, s2)
        if stop != Stop.NONE.value:
            return k + 1, stop
    return out.shape[0], Stop.NONE.value
