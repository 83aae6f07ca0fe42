"""An open-loop what-if: a bag's measurements (joint_states, load_cell), references and
impedances through the offline controller with changed parameters, and how its commands would
have differed from the recorded voltage_command.

Open loop: the plant's response to the new commands is not simulated (``sim`` does that);
the question answered is "what would this controller have commanded on that run?". With no
change and the run's controller parameters the rerun reproduces the recorded commands.

The periods run in one compiled kernel (:func:`run_recorded`): the controller's own period
``control.kernels.control_period`` (``Controller.step``, with its safe reactions) over the
recorded rows, so the commands are those of :class:`Controller`, bit for bit; only the
``exact`` observer (it needs the plant's truth, which a bag does not hold) goes through
:class:`Controller` itself, which refuses it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.analysis.results import json_ready
from deva_ros.bag.reader import Aligned, Series
from deva_ros.config_files import load_params
from deva_ros.control.controller import NO_TRUTH
from deva_ros.control.kernels import ControllerConstants, ControlState, Gains, control_period
from deva_ros.control.params import ControllerParams, ObserverMode
from deva_ros.errors import DevaError
from deva_ros.physics.jit import kernel
from deva_ros.sim.loop import put

Array = NDArray[np.float64]
INPUTS = ("t", "delta_measured", "force_measured", "delta_d", "delta_d_dot", "delta_d_ddot",
          "S_d_command", "b_command")  # fmt: skip
NEEDED = ("joint_states", "load_cell", "reference", "impedance", "voltage_command")  # topics read
STATE_COLUMNS = c.COLUMNS["controller_state"]  # controller_<name>, CONTROLLER_STATE_NAMES order
V_COLUMNS = [c.CONTROLLER_STATE_NAMES.index(name) for name in ("V1", "V2")]


@dataclass(frozen=True)
class RerunReport:
    """How the rerun's commands differ from the recorded ones (``rerun``'s report; its JSON
    is :func:`~deva_ros.analysis.results.json_ready` of it, its table one line per key)."""

    periods: int  # measurements run (joint_states messages)
    compared: int  # of them with a recorded command and a finite rerun one
    V1_rms_difference_V: float | None  # V, RMS of V1 rerun - recorded
    V1_max_difference_V: float | None  # V, max |V1 rerun - recorded|
    V1_recorded_range_V: list[float] | None  # V, [min, max] of the recorded V1
    V1_rerun_range_V: list[float] | None  # V, [min, max] of the rerun's V1
    V2_rms_difference_V: float | None
    V2_max_difference_V: float | None
    V2_recorded_range_V: list[float] | None
    V2_rerun_range_V: list[float] | None
    changes: dict[str, object]  # the changed controller parameters (--set)
    out: str  # the output folder

    def lines(self) -> list[str]:
        """The table: one line per key of the JSON."""
        return [f"{key:28s} {value}" for key, value in json_ready(self).items()]


@dataclass
class Rerun:
    """The rerun's commands next to the recorded ones, per measurement."""

    t: Array
    recorded: Array  # (n, 2) V1, V2 [V] recorded (NaN where none)
    rerun: Array  # (n, 2) V1, V2 [V] of the changed controller
    states: Array  # (n, 15) the controller's reports, CONTROLLER_STATE_NAMES order
    compiled: bool  # run by the compiled kernel (else through Controller)

    def report(self, changes: Mapping[str, object], out: Path) -> RerunReport:
        """The differences, with the ``changes`` made and the ``out`` folder."""
        from deva_ros.analysis.metrics import error_stats  # (the metrics: ~0.05 s to import)

        diff = self.rerun - self.recorded
        ok = np.isfinite(diff).all(axis=1)
        v1, v2 = (error_stats(diff[ok, i]) for i in (0, 1))
        return RerunReport(
            len(self.t), int(ok.sum()),
            v1.rms, v1.max_abs, _range(self.recorded[ok, 0]), _range(self.rerun[ok, 0]),
            v2.rms, v2.max_abs, _range(self.recorded[ok, 1]), _range(self.rerun[ok, 1]),
            dict(changes), str(out),
        )  # fmt: skip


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
    if commands is None or states is None:  # (both or neither)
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
    """The run by :func:`run_recorded`, or (None, None) where Controller must run it."""
    from deva_ros.sim.progress import note_compiling

    if ObserverMode.of(params.observer) == ObserverMode.EXACT or len(rows) == 0:
        return None, None
    out = np.zeros((len(rows), len(STATE_COLUMNS)))
    note_compiling(run_recorded, "rerun")
    try:
        run_recorded(rows, out, controller.state, controller.constants, controller.gains)
    except ArithmeticError:  # (Python kernels only) Controller.step reacts to it
        return None, None
    return out[:, V_COLUMNS], out


@kernel
def run_recorded(rows: Array, out: Array, s: ControlState, cc: ControllerConstants,
                 gains: Gains) -> None:  # fmt: skip
    """Controller.step over the recorded rows (INPUTS) from the state ``s``: out row k is the
    period's report (CONTROLLER_STATE_NAMES)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        s, report, _ = control_period(s, r[0], r[1], r[2], (r[3], r[4], r[5]), r[6], r[7],
                                      True, NO_TRUTH, cc, gains)  # fmt: skip
        put(out[k], 0, report)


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
