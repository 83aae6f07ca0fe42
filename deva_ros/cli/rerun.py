"""``rerun BAG --set S_d=80 ... --out DIR``: an open-loop what-if. The recorded measurements
(joint_states, load_cell), references and impedances go through the offline Controller with
changed parameters; the report says how its commands would have differed from the recorded
voltage_command, and DIR/rerun_bag holds the inputs with the new commands and controller state.

Open loop: the plant's response to the new commands is not simulated (use ``sim`` for that);
the question answered is "what would this controller have commanded on that run?". With no
change and the run's controller parameters (``--scenario`` or ``--params``) the rerun
reproduces the recorded commands (a test holds it to 1e-6 V on a ``sim`` bag).

Keys of ``--set`` are ControllerParams keys (``S_d``, ``b``, ``dob_enabled``, ``observer``,
``films.C1``, ...; a ``controller.`` prefix is accepted). Setting ``S_d`` or ``b`` also
replaces the recorded impedance commands by that value.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.analysis.metrics import error_stats
from deva_ros.bag.reader import Aligned, Series, read_topics
from deva_ros.bag.writer import KIT, ContractBagWriter
from deva_ros.control.controller import Controller, ControllerState, Impedance, Reference
from deva_ros.errors import DevaError
from deva_ros.params import (
    ControllerParams,
    load_params,
    parse_override,
    with_overrides,
)
from deva_ros.physics.plant import Measurement
from deva_ros.scenarios import ClosedLoopScenario, load_scenario


@dataclass
class Rerun:
    """The rerun's commands next to the recorded ones, per measurement."""

    t: NDArray[np.float64]
    recorded: NDArray[np.float64]  # (n, 2) V1, V2 [V] recorded (NaN where none)
    rerun: NDArray[np.float64]  # (n, 2) V1, V2 [V] of the changed controller
    states: list[ControllerState]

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


def _range(x: NDArray[np.float64]) -> list[float] | None:
    return [float(x.min()), float(x.max())] if x.size else None


def base_params(scenario: str | None, params_file: Path | None) -> ControllerParams:
    """The run's controller parameters: from a scenario, a params file, or the defaults."""
    if params_file is not None:
        return load_params(ControllerParams, params_file, "controller")
    if scenario is not None:
        sc = load_scenario(scenario)
        if not isinstance(sc, ClosedLoopScenario):
            raise DevaError(f"{scenario}: not a closed-loop scenario")
        return sc.controller
    return ControllerParams()


def rerun(topics: dict[str, Series], params: ControllerParams, fixed: dict[str, float]) -> Rerun:
    """Run the controller on the recorded inputs (each topic's latest value at every
    measurement); ``fixed`` replaces the recorded impedance values."""
    for needed in ("joint_states", "load_cell"):
        if needed not in topics:
            raise DevaError(f"the bag has no {needed}: nothing to feed the controller")
    cols = Aligned(topics, base="joint_states")
    t, delta, force = cols["t"], cols["delta_measured"], cols["force_measured"]
    ref = np.column_stack(
        [_filled(cols[name], 0.0) for name in ("delta_d", "delta_d_dot", "delta_d_ddot")]
    )
    S_d = _filled(cols["S_d_command"], params.S_d, fixed.get("S_d"))
    b = _filled(cols["b_command"], params.b, fixed.get("b"))
    controller = Controller(params)
    out = np.empty((len(t), 2))
    states = []
    for k in range(len(t)):
        (v1, v2), state = controller.step(
            Measurement(float(t[k]), float(delta[k]), float(force[k])),
            Reference(*map(float, ref[k])),
            Impedance(float(S_d[k]), float(b[k])),
        )
        out[k] = v1, v2
        states.append(state)
    return Rerun(t, _recorded_commands(topics, t), out, states)


def _filled(
    values: NDArray[np.float64], missing: float, fixed: float | None = None
) -> NDArray[np.float64]:
    """``values`` with NaN (no message yet) replaced by ``missing``; all ``fixed`` if set."""
    if fixed is not None:
        return np.full(len(values), fixed)
    return np.where(np.isnan(values), missing, values)


def _recorded_commands(topics: dict[str, Series], t: NDArray[np.float64]) -> NDArray[Any]:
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
    """DIR/rerun_bag (inputs, new commands and controller state) and DIR/rerun.csv."""
    out.mkdir(parents=True, exist_ok=True)
    with ContractBagWriter(out / "rerun_bag") as bag:
        js, lc = topics["joint_states"], topics["load_cell"]
        for tk, d in zip(js["t"], js["delta_measured"], strict=True):
            bag.write("joint_states", tk, c.joint_states(KIT, tk, d))
        for tk, f in zip(lc["t"], lc["force_measured"], strict=True):
            bag.write("load_cell", tk, c.load_cell(KIT, tk, f))
        for tk, (v1, v2), state in zip(result.t, result.rerun, result.states, strict=True):
            bag.write("voltage_command", tk, c.voltage_command(KIT, v1, v2))
            bag.write("controller_state", tk, c.controller_state(KIT, state))
    with (out / "rerun.csv").open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(["t", "V1_recorded", "V2_recorded", "V1_rerun", "V2_rerun", "S_c", "e"])
        for k, tk in enumerate(result.t):
            s = result.states[k]
            writer.writerow([f"{tk:.9f}", *(f"{v:.6f}" for v in result.recorded[k]),
                             *(f"{v:.6f}" for v in result.rerun[k]), s.S_c, s.e])  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rerun",
        description="Feed a bag's measurements and references through the offline controller "
        "with changed parameters (open loop) and report how the commands would differ.",
    )
    parser.add_argument("bag", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="folder for rerun_bag, csv")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--scenario", help="the run's controller parameters from a scenario")
    source.add_argument("--params", type=Path, help="... or from a controller params file")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change a controller parameter",
    )
    parser.add_argument("--namespace", default=c.NAMESPACE)
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    return parser  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        changes = dict(parse_override(text) for text in args.overrides)
        changes = {k.removeprefix("controller."): v for k, v in changes.items()}
        params = with_overrides(base_params(args.scenario, args.params), changes)
        fixed = {k: float(changes[k]) for k in ("S_d", "b") if k in changes}
        if (args.out / "rerun_bag").exists():  # (before the work, not after)
            raise DevaError(f"{args.out / 'rerun_bag'}: already exists; choose another --out")
        topics = read_topics(args.bag, args.namespace)
        result = rerun(topics, params, fixed)
        write_outputs(result, topics, args.out)
    except DevaError as err:
        print(f"rerun: error: {err}", file=sys.stderr)
        return 2
    report = result.report() | {"changes": changes, "out": str(args.out)}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key:28s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
