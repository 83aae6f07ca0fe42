"""Files of a closed-loop run: the rosbag2 bag (contract topics), the CSV, the figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np
import orjson
from numpy.typing import NDArray

from deva_ros.bag.writer import ContractBagWriter
from deva_ros.sim.closed_loop import ClosedLoopResult, ideal_response

BAG_ORDER = ("joint_states", "load_cell", "reference", "impedance", "voltage_command",
             "controller_state", "plant_state", "external_force")  # fmt: skip


def external_force(result: ClosedLoopResult) -> NDArray[np.float64]:
    """The external force [N] applied in each period (part of F_int), as the loop sampled the
    scenario's profile at t_k = k T."""
    if "external_force" in result.columns:
        return result.columns["external_force"]
    t = np.arange(len(result.columns["t"]), dtype=np.float64) * result.scenario.controller.period
    return result.scenario.external_force.sample_array(t)[0]


def write_bag(result: ClosedLoopResult, path: Path, *, storage: str = "mcap") -> None:
    """One message per control period on each contract topic (BAG_ORDER within a period),
    stamped and logged at t_k; the bytes of building and serialising each message, encoded in
    bulk from the run's columns."""
    columns = {**result.columns, "external_force": external_force(result)}
    with ContractBagWriter(path, storage=storage) as bag:
        bag.write_periods(result.columns["t"], columns, BAG_ORDER)


CSV_BLOCK = 20000  # rows formatted at once (a long run is never all text at once)
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def csv_rows(table: NDArray[np.float64]) -> bytes:
    """Rows (n, columns) as CSV lines (CRLF), each value the shortest decimal that reads back
    to the same float; NaN and infinities as ``nan``, ``inf``, ``-inf``."""
    if not len(table):
        return b""
    table = np.ascontiguousarray(table, dtype=np.float64)
    text = orjson.dumps(table, option=_NUMPY)[2:-2].replace(b"],[", b"\r\n") + b"\r\n"
    odd = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if not len(odd):
        return text
    lines = text.split(b"\r\n")  # rows with NaN or inf (orjson writes null for them)
    for k in odd.tolist():
        row = table[k]
        cells = lines[k].split(b",")
        for j in np.flatnonzero(~np.isfinite(row)).tolist():
            cells[j] = repr(float(row[j])).encode()
        lines[k] = b",".join(cells)
    return b"\r\n".join(lines)


def write_columns_csv(columns: Mapping[str, NDArray[np.float64]], path: Path) -> None:
    """Named columns (of equal length) as CSV, one row per sample (SI units), as the shortest
    round-trip decimal."""
    with path.open("wb") as stream:
        write_csv_header(stream, list(columns))
        write_csv_block(stream, columns)


def write_csv_header(stream: BinaryIO, names: Sequence[str]) -> None:
    """The CSV's first line: the column names."""
    stream.write((",".join(names) + "\r\n").encode())


def write_csv_block(stream: BinaryIO, columns: Mapping[str, NDArray[np.float64]]) -> None:
    """Rows of named columns (in the header's order), CSV_BLOCK at a time."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    for start in range(0, n, CSV_BLOCK):
        block = [np.asarray(columns[name][start : start + CSV_BLOCK]) for name in names]
        stream.write(csv_rows(np.column_stack(block)))


def write_csv(result: ClosedLoopResult, path: Path) -> None:
    """All columns of the run, one row per control period (SI units)."""
    write_columns_csv(result.columns, path)


def write_outputs(
    result: ClosedLoopResult, out: Path, name: str, *, csv: bool = True, png: bool = True
) -> list[Path]:
    """Bag ``out/NAME_bag``, ``out/NAME.csv`` and ``out/NAME.png`` (unless ``csv`` or ``png``
    is off); returns the paths written."""
    bag, table, figure = out / f"{name}_bag", out / f"{name}.csv", out / f"{name}.png"
    write_bag(result, bag)
    written = [bag]
    if csv:
        write_csv(result, table)
        written.append(table)
    if png:
        from deva_ros.plotting import plot_closed_loop

        ideal = ideal_response(result.columns, mass=result.scenario.controller.mass)
        plot_closed_loop(result.columns, figure, result.scenario.description, ideal)
        written.append(figure)
    return written
