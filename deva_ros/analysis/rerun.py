"""An open-loop what-if: a bag's measurements (joint_states, load_cell), references and
impedances through the offline controller with changed parameters, and how its commands would
have differed from the recorded voltage_command.

Open loop: the plant's response to the new commands is not simulated (``sim`` does that);
the question answered is "what would this controller have commanded on that run?". With no
change and the run's controller parameters the rerun reproduces the recorded commands.

The periods run in one compiled kernel (:func:`run_recorded`) that composes the controller's
kernels in ``Controller.step``'s order for the normal path, as ``control.loop.run_periods``
does with the plant; whatever it does not cover (an observer other than kalman/luenberger, a
refused input, a fault of the controller, an interval outside 0.5-8.5 periods, a reference
beyond the travel limit) runs through :class:`Controller` itself, the same arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.analysis.metrics import error_stats
from deva_ros.bag.reader import Aligned, Series
from deva_ros.control.kernels import (
    correct,
    dob_update,
    f_ve_hat,
    input_caps,
    known_force,
    law,
    pmin,
    predict,
)
from deva_ros.errors import DevaError
from deva_ros.params import ControllerParams, load_params
from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import Tup, f_in

Array = NDArray[np.float64]
INPUTS = ("t", "delta_measured", "force_measured", "delta_d", "delta_d_dot", "delta_d_ddot",
          "S_d_command", "b_command")  # fmt: skip
NEEDED = ("joint_states", "load_cell", "reference", "impedance", "voltage_command")  # topics read
STATE_COLUMNS = c.COLUMNS["controller_state"]  # controller_<name>, CONTROLLER_STATE_NAMES order


@dataclass
class Rerun:
    """The rerun's commands next to the recorded ones, per measurement."""

    t: Array
    recorded: Array  # (n, 2) V1, V2 [V] recorded (NaN where none)
    rerun: Array  # (n, 2) V1, V2 [V] of the changed controller
    states: Array  # (n, 15) the controller's reports, CONTROLLER_STATE_NAMES order
    compiled: bool  # run by the compiled kernel (else through Controller)

    def report(self) -> dict[str, Any]:
        diff = self.rerun - self.recorded
        ok = np.isfinite(diff).all(axis=1)
        out: dict[str, Any] = {"periods": len(self.t), "compared": int(ok.sum())}
        for i, name in enumerate(("V1", "V2")):
            stats = error_stats(diff[ok, i])
            out[f"{name}_rms_difference_V"] = stats["rms"]
            out[f"{name}_max_difference_V"] = stats["max_abs"]
            out[f"{name}_recorded_range_V"] = _range(self.recorded[ok, i])
            out[f"{name}_rerun_range_V"] = _range(self.rerun[ok, i])
        return out


def _range(x: Array) -> list[float] | None:
    return [float(x.min()), float(x.max())] if x.size else None


def base_params(scenario: str | None, params_file: Path | None) -> ControllerParams:
    """The run's controller parameters: from a scenario, a params file, or the defaults."""
    from deva_ros.scenarios import ClosedLoopScenario, load_scenario

    if params_file is not None:
        return load_params(ControllerParams, params_file, "controller")
    if scenario is not None:
        sc = load_scenario(scenario)
        if not isinstance(sc, ClosedLoopScenario):
            raise DevaError(f"{scenario}: not a closed-loop scenario")
        return sc.controller
    return ControllerParams()


def recorded_inputs(topics: dict[str, Series], params: ControllerParams,
                    fixed: dict[str, float]) -> Array:  # fmt: skip
    """Rows (INPUTS) at every joint_states message: each topic's latest value then (no
    reference yet: 0; no impedance yet: the parameters'; ``fixed`` replaces the impedance)."""
    for needed in ("joint_states", "load_cell"):
        if needed not in topics:
            raise DevaError(f"the bag has no {needed}: nothing to feed the controller")
    cols = Aligned(topics, base="joint_states")
    rows = np.empty((len(cols.t), len(INPUTS)))
    for j, name in enumerate(INPUTS):
        rows[:, j] = cols[name]
    rows[:, 3:6] = np.where(np.isnan(rows[:, 3:6]), 0.0, rows[:, 3:6])
    for j, name, default in ((6, "S_d", params.S_d), (7, "b", params.b)):
        rows[:, j] = fixed[name] if name in fixed else np.where(np.isnan(rows[:, j]), default,
                                                                 rows[:, j])  # fmt: skip
    return rows


def rerun(topics: dict[str, Series], params: ControllerParams, fixed: dict[str, float]) -> Rerun:
    """Run the controller on the recorded inputs (see :func:`recorded_inputs`)."""
    from deva_ros.control.controller import Controller

    rows = recorded_inputs(topics, params, fixed)
    controller = Controller(params)
    commands, states = _compiled(controller, params, rows)
    compiled = commands is not None
    if commands is None:
        commands, states = _class_path(controller, rows)
    return Rerun(rows[:, 0], _recorded_commands(topics, rows[:, 0]), commands, states, compiled)


def _class_path(controller: Any, rows: Array) -> tuple[Array, Array]:
    """Period by period through Controller.step (of a controller not stepped yet)."""
    from deva_ros.control.controller import Impedance, Reference
    from deva_ros.physics.plant import Measurement

    out, states = np.empty((len(rows), 2)), np.empty((len(rows), len(STATE_COLUMNS)))
    for k, r in enumerate(rows.tolist()):
        command, state = controller.step(
            Measurement(r[0], r[1], r[2]), Reference(r[3], r[4], r[5]), Impedance(r[6], r[7])
        )
        out[k] = command
        states[k] = c.controller_state_values(state)
    return out, states


def _compiled(controller: Any, params: ControllerParams,
              rows: Array) -> tuple[Array, Array] | tuple[None, None]:  # fmt: skip
    """The run by :func:`run_recorded`, or (None, None) where it does not cover it."""
    from deva_ros.control.observer import GAIN_INTERVALS
    from deva_ros.sim.progress import note_compiling

    S_d, b, reference = rows[:, 6], rows[:, 7], rows[:, 3:6]
    covered = (
        params.observer in ("kalman", "luenberger") and len(rows) > 0
        and np.isfinite(rows[:, 6:8]).all() and min(S_d.min(), b.min()) >= 0.0
        and np.isfinite(reference).all() and np.abs(reference[:, 0]).max() <= params.travel_limit
    )  # fmt: skip
    if not covered:
        return None, None
    p = params
    ctrl_c = (p.mass, p.period, p.v_max, p.field_limit, float(p.dob_enabled), p.dob_gain,
              math.exp(-p.dob_gain * p.period), float(p.dob_variant == "paper_eq38"),
              float(GAIN_INTERVALS))  # fmt: skip
    gains = np.array(controller.observer.gains)
    out = np.zeros((len(rows), 2 + len(STATE_COLUMNS)))
    note_compiling(run_recorded, "rerun")
    try:
        done = run_recorded(rows, out, ctrl_c, gains, controller.kernel_film,
                            controller.law.constants)  # fmt: skip
    except ArithmeticError:
        return None, None
    if done < len(rows):
        return None, None
    return out[:, :2], out[:, 2:]


@kernel
def run_recorded(rows: Array, out: Array, ctrl_c: Tup, gains: Array, cfilm: Tup,
                 law_c: Tup) -> int:  # fmt: skip
    """Controller.step over the recorded rows (INPUTS) from a fresh controller, normal path
    only; out row k: V1, V2 [V] and the report (CONTROLLER_STATE_NAMES). Returns the rows
    done: less than len(rows) where Controller must run instead.

    ctrl_c = (m, T, v_max, field limit, DOB on 1/0, L, exp(-L T), Eq 38 variant 1/0, number
    of observer gains); ``gains``: the observer gain for 1, 2, ... periods."""
    c_mass, period, v_max, field_limit, dob_on, dob_gain, dob_phi, eq38, n_gains = ctrl_c
    d_c, alpha_c = cfilm[0], cfilm[16]
    t_last = -math.inf
    z = (0.0, 0.0, 0.0, 0.0, 0.0)
    u1, u2, f_int_c, est, p0, known0, started = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    for k in range(rows.shape[0]):
        r = rows[k]
        t, md, mf, rd, rv, ra, S_d, b = r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]
        if not (math.isfinite(t) and math.isfinite(md) and math.isfinite(mf)) or abs(md) >= d_c:
            return k
        h = t - t_last
        if k == 0:
            fin = f_in(md, cfilm)  # StateObserver.reset: at rest, relaxed films
            z = (md, 0.0, cfilm[12] * fin / cfilm[14], cfilm[13] * fin / cfilm[15], 0.0)
        else:  # Controller: the gain of round(h / T) periods (1 .. n_gains)
            if not 0.0 < h <= n_gains * period:  # (not increasing; a longer gap restarts)
                return k
            gain = gains[min(max(round_half_even(h / period), 1), int(n_gains)) - 1]
            z = correct(predict(z, u1, u2, f_int_c, h, c_mass, cfilm), md, gain)
        t_last = t
        if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])
                and math.isfinite(z[3]) and math.isfinite(z[4])):  # fmt: skip
            return k
        f_int_c = mf
        ref = (rd, rv, ra)
        fve = f_ve_hat(z[2], z[3], md, cfilm)
        if dob_on != 0.0 and started:  # DisturbanceObserver.end_period
            phi = dob_phi if h == period else math.exp(-dob_gain * h)
            known = known_force(eq38 != 0.0, md, z[1], fve, f_int_c, u1, u2, ref, S_d, b,
                                c_mass, cfilm)  # fmt: skip
            est = dob_update(est, p0, known0, c_mass * z[1], known, h, phi)
            started = False
        f_hat = est if dob_on != 0.0 else 0.0
        cap1, cap2 = input_caps(md, v_max, field_limit, cfilm)
        lu1, lu2, _, S, _, sigma, infeasible = law(
            md, md - rd, z[1] - rv, ra, fve, f_hat, S_d, b, cap1, cap2, law_c
        )
        if not (math.isfinite(lu1) and math.isfinite(lu2)) or min(lu1, lu2) < 0.0:
            return k
        v1c, v2c = pmin(math.sqrt(lu1), v_max), pmin(math.sqrt(lu2), v_max)
        u1, u2 = v1c * v1c, v2c * v2c
        if dob_on != 0.0:  # DisturbanceObserver.start_period
            p0 = c_mass * z[1]
            known0 = known_force(eq38 != 0.0, md, z[1], fve, f_int_c, u1, u2, ref, S_d, b,
                                 c_mass, cfilm)  # fmt: skip
            started = True
        values = (v1c, v2c, z[0], z[1], z[2], z[3], fve, f_hat, S_d, S, alpha_c * (u1 + u2),
                  sigma, b, md - rd, infeasible, v1c, v2c)  # fmt: skip
        row = out[k]
        for i in range(17):
            row[i] = values[i]
    return rows.shape[0]


@kernel
def round_half_even(x: float) -> int:
    """round(x) as Python rounds a float (ties to even), for x >= 0."""
    whole = math.floor(x)
    part = x - whole
    if part > 0.5 or (part == 0.5 and whole % 2 == 1):
        return whole + 1
    return whole


def _recorded_commands(topics: dict[str, Series], t: Array) -> Array:
    """The recorded command answering each measurement: the first one logged at or after it."""
    if "voltage_command" not in topics:
        return np.full((len(t), 2), np.nan)
    cmd = topics["voltage_command"]
    idx = np.searchsorted(cmd["t"], t - 1e-12, side="left")
    ok = idx < len(cmd["t"])
    picked = np.clip(idx, 0, len(cmd["t"]) - 1)
    v = np.column_stack([cmd["V1_command"][picked], cmd["V2_command"][picked]])
    return np.where(ok[:, None], v, np.nan)


def write_outputs(result: Rerun, topics: dict[str, Series], out: Path) -> None:
    """DIR/rerun_bag (the inputs, the new commands and controller states, each message at its
    stamp) and DIR/rerun.csv, both written in bulk."""
    from deva_ros.bag.writer import ContractBagWriter
    from deva_ros.sim.output import write_columns_csv

    out.mkdir(parents=True, exist_ok=True)
    with ContractBagWriter(out / "rerun_bag") as bag:
        for name in ("joint_states", "load_cell"):
            bag.write_periods(topics[name]["t"], topics[name], (name,))
        columns = {"V1_command": result.rerun[:, 0], "V2_command": result.rerun[:, 1]}
        columns |= {name: result.states[:, j] for j, name in enumerate(STATE_COLUMNS)}
        bag.write_periods(result.t, columns, ("voltage_command", "controller_state"))
    s_c, e = STATE_COLUMNS.index("controller_S_c"), STATE_COLUMNS.index("controller_e")
    write_columns_csv({
        "t": result.t, "V1_recorded": result.recorded[:, 0], "V2_recorded": result.recorded[:, 1],
        "V1_rerun": result.rerun[:, 0], "V2_rerun": result.rerun[:, 1],
        "S_c": result.states[:, s_c], "e": result.states[:, e],
    }, out / "rerun.csv")  # fmt: skip
