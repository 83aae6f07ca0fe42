"""Files of a closed-loop run: the rosbag2 bag (contract topics), the CSV, the figure."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.bag.writer import KIT, ContractBagWriter
from deva_ros.sim.closed_loop import ClosedLoopResult, ideal_response


def write_bag(result: ClosedLoopResult, path: Path, *, storage: str = "mcap") -> None:
    """One message per control period on each contract topic, stamped and logged at t_k."""
    with ContractBagWriter(path, storage=storage) as bag:
        for p in result.periods:
            t, r = p.measurement.t, p.reference
            bag.write("joint_states", t, c.joint_states(KIT, t, p.measurement.delta))
            bag.write("load_cell", t, c.load_cell(KIT, t, p.measurement.force))
            bag.write("reference", t, c.reference(KIT, t, r.delta, r.velocity, r.acceleration))
            bag.write("impedance", t, c.impedance(KIT, p.impedance.S_d, p.impedance.b))
            bag.write("voltage_command", t, c.voltage_command(KIT, *p.command))
            bag.write("controller_state", t, c.controller_state(KIT, p.controller))
            bag.write("plant_state", t, c.plant_state(KIT, p.plant))
            bag.write("external_force", t, c.load_cell(KIT, t, p.external_force))


CSV_BLOCK = 20000  # rows formatted at once (a long run never becomes Python floats at once)


def write_columns_csv(columns: Mapping[str, NDArray[np.float64]], path: Path) -> None:
    """Named columns (of equal length) as CSV, one row per sample (SI units), as the shortest
    round-trip decimal."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(names)
        for start in range(0, n, CSV_BLOCK):
            block = (columns[name][start : start + CSV_BLOCK].tolist() for name in names)
            writer.writerows(zip(*block, strict=True))


def write_csv(result: ClosedLoopResult, path: Path) -> None:
    """All columns of the run, one row per control period (SI units)."""
    write_columns_csv(result.columns, path)


def write_outputs(result: ClosedLoopResult, out: Path, name: str) -> list[Path]:
    """Bag ``out/NAME_bag``, ``out/NAME.csv`` and ``out/NAME.png``; returns the paths."""
    from deva_ros.plotting import plot_closed_loop

    bag, table, figure = out / f"{name}_bag", out / f"{name}.csv", out / f"{name}.png"
    write_bag(result, bag)
    write_csv(result, table)
    ideal = ideal_response(result.columns, mass=result.scenario.controller.mass)
    plot_closed_loop(result.columns, figure, result.scenario.description, ideal)
    return [bag, table, figure]
