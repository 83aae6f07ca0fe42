"""The results folder of a sweep.

- ``sweep.json`` (:class:`SweepRecord`): the spec, the base scenario (YAML, ``--set``
  applied), the chunk plan, versions, the runs and their status, the summary once complete:
  enough to re-run the sweep exactly.
- ``chunks/NNNNN.parquet``: one file per finished chunk, written (atomically) as it arrives;
  ``--resume`` runs the chunks without a file.
- ``sweep.parquet`` and ``sweep.csv``: the table, one row per member, in member order.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import shlex
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq

from deva_ros.analysis.results import OPTIONAL, json_ready
from deva_ros.config_files import to_yaml
from deva_ros.errors import ConfigError
from deva_ros.sweep.columns import FAILURE, METRICS, SEGMENT_PREFIX
from deva_ros.sweep.report import Summary
from deva_ros.sweep.spec import Sweep, SweepSpec

RECORD = "sweep.json"
TABLE = "sweep.parquet"
CSV = "sweep.csv"
FORMAT = "deva_ros sweep 1"
VERSIONED = ("deva_ros", "numpy", "scipy", "numba", "dask", "distributed", "pyarrow")


def _write_atomic(path: Path, write: Any) -> None:
    """``write(tmp_path)`` then rename over ``path``: readers never see half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


class ResultsFolder:
    """``DIR`` of ``sweep --out DIR``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.chunks = path / "chunks"

    def has_record(self) -> bool:
        """Whether a sweep was started here."""
        return (self.path / RECORD).is_file()

    def read_record(self) -> SweepRecord:
        """sweep.json; ConfigError if it is missing or not a sweep record."""
        path = self.path / RECORD
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError as err:
            raise ConfigError(f"{path}: no such file (not a sweep folder)") from err
        except (OSError, ValueError) as err:
            raise ConfigError(f"{path}: cannot read the sweep record ({err})") from err
        if not isinstance(record, dict) or record.get("format") != FORMAT:
            raise ConfigError(f"{path}: not a sweep record of this version ({FORMAT})")
        try:
            return SweepRecord.from_json(record)
        except (KeyError, TypeError) as err:
            raise ConfigError(f"{path}: not a complete sweep record ({err!r} is wrong)") from err

    def write_record(self, record: SweepRecord) -> None:
        """Write sweep.json (atomically)."""
        self.path.mkdir(parents=True, exist_ok=True)
        text = json.dumps(json_ready(record), indent=1, allow_nan=False) + "\n"
        _write_atomic(self.path / RECORD, lambda p: p.write_text(text, encoding="utf-8"))

    def chunk_path(self, index: int) -> Path:
        """File of chunk ``index``."""
        return self.chunks / f"{index:05d}.parquet"

    def write_chunk(self, index: int, table: pa.Table) -> None:
        """Write one finished chunk (atomically)."""
        self.chunks.mkdir(parents=True, exist_ok=True)
        _write_atomic(self.chunk_path(index), lambda p: pq.write_table(table, p))

    def done(self, plan: Sequence[Sequence[int]]) -> set[int]:
        """Chunks with a readable file holding exactly their members."""
        out = set()
        for index, members in enumerate(plan):
            path = self.chunk_path(index)
            if not path.is_file():
                continue
            try:
                column = pq.read_table(path, columns=["member"]).column("member").to_pylist()
            except (OSError, pa.ArrowException):
                continue  # unreadable: run it again
            if column == list(members):
                out.add(index)
        return out

    def assemble(self, plan: Sequence[Sequence[int]]) -> pa.Table:
        """The table of every chunk, in member order; written as sweep.parquet and sweep.csv."""
        tables = [pq.read_table(self.chunk_path(i)) for i in range(len(plan))]
        table = pa.concat_tables(tables, promote_options="default").sort_by("member")
        table = table.select(_ordered(table.column_names))
        _write_atomic(self.path / TABLE, lambda p: pq.write_table(table, p))
        _write_atomic(self.path / CSV, lambda p: pa_csv.write_csv(table, p))
        return table


def _ordered(names: Iterable[str]) -> list[str]:
    """Column order: member, parameters, the metrics, the segments by start time, failure."""
    names = list(names)
    metrics = [m.name for m in METRICS]
    segments = sorted((n for n in names if n.startswith(SEGMENT_PREFIX)),
                      key=lambda n: float(n.removeprefix(SEGMENT_PREFIX)))  # fmt: skip
    tail = set(metrics) | set(segments) | {FAILURE, "member"}
    params = [n for n in names if n not in tail]
    known = [n for n in metrics if n in names]
    return ["member", *params, *known, *segments, *([FAILURE] if FAILURE in names else [])]


def chunk_table(sweep: Sweep, members: Sequence[int], columns: dict[str, np.ndarray]) -> pa.Table:
    """One chunk's rows: member index, its parameter values, then the metric columns."""
    data: dict[str, pa.Array] = {"member": pa.array(list(members), pa.int64())}
    rows = [sweep.parameters(i) for i in members]
    for name in sweep.columns:
        data[name] = pa.array([r[name] for r in rows])
    for name, values in columns.items():
        data[name] = pa.array(values.tolist() if values.dtype == object else values)
    return pa.table(data)


@lru_cache(maxsize=1)
def versions() -> tuple[tuple[str, str], ...]:
    """(name, version) of Python, the packages that make the numbers, and DEVA_ROS_JIT."""
    out = [("python", platform.python_version())]
    for name in VERSIONED:
        try:
            out.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            out.append((name, "not installed"))
    out.append(("DEVA_ROS_JIT", os.environ.get("DEVA_ROS_JIT", "")))
    return tuple(out)


@dataclass(frozen=True)
class AxisRecord:
    """A grid axis of sweep.json: its column, the keys it sets, its values."""

    column: str
    keys: list[str]
    values: list[Any]  # each key's type (float, int, bool, str)


@dataclass(frozen=True)
class SpreadRecord:
    """A Monte-Carlo spread of sweep.json: the factor 1 + rel z of a key's nominal value."""

    key: str
    rel: float
    distribution: str  # uniform or normal
    nominal: float  # the key's value in the base scenario (its unit)


@dataclass(frozen=True)
class RunEntry:
    """One invocation of ``sweep`` on the folder (sweep.json's runs)."""

    started: str  # UTC, ISO 8601
    where: str  # the cluster's description
    worker_threads: int
    chunks_run: int
    seconds: float  # s, wall time of the invocation
    chunk_seconds: float  # s, from submitting the chunks to the last result
    task_seconds: float  # s, compute time the tasks reported
    status: str  # complete, interrupted, failed
    worker_versions: list[list[list[str]]]  # each distinct versions() the workers ran


@dataclass
class SweepRecord:
    """sweep.json (see the module docs); its JSON is ``json_ready`` of it, in field order."""

    format: str  # FORMAT
    command: str  # the sweep command that gives the spec
    spec: SweepSpec
    scenario: str  # the base scenario as YAML (--set applied)
    members: int
    axes: list[AxisRecord]
    spreads: list[SpreadRecord]
    derived: list[str]  # "KEY = 1 - c0 - c1"
    metrics: dict[str, dict[str, str]]  # column -> unit, description
    chunk_size: int  # members per chunk
    chunks: list[list[int]]  # the members of each chunk
    versions: dict[str, str]  # of this process (versions())
    runs: list[RunEntry]
    status: str  # running, complete, interrupted, failed
    summary: Summary | None = field(default=None, metadata=OPTIONAL)  # once complete

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SweepRecord:
        """The record of a parsed sweep.json; KeyError / TypeError when it is not one."""
        summary = data.get("summary")
        return cls(
            data["format"], data["command"], SweepSpec.from_json(data["spec"]),
            data["scenario"], data["members"], [AxisRecord(**a) for a in data["axes"]],
            [SpreadRecord(**x) for x in data["spreads"]], data["derived"], data["metrics"],
            data["chunk_size"], data["chunks"], data["versions"],
            [RunEntry(**r) for r in data["runs"]], data["status"],
            None if summary is None else Summary(**summary),
        )  # fmt: skip


def new_record(sweep: Sweep, plan: list[list[int]], chunk_size: int) -> SweepRecord:
    """sweep.json of a new sweep (status running, no run yet)."""
    return SweepRecord(
        format=FORMAT,
        command=command_line(sweep.spec),
        spec=sweep.spec,
        scenario=to_yaml(sweep.base),
        members=sweep.size,
        axes=[AxisRecord(a.name, list(a.keys), list(a.values)) for a in sweep.axes],
        spreads=[
            SpreadRecord(s.key, s.rel, s.distribution.value, s.nominal) for s in sweep.spreads
        ],
        derived=[f"{k} = 1 - c0 - c1" for k in sweep.derived],
        metrics={m.name: {"unit": m.unit, "description": m.description} for m in METRICS},
        chunk_size=chunk_size,
        chunks=plan,
        versions=dict(versions()),
        runs=[],
        status="running",
    )


def command_line(spec: SweepSpec) -> str:
    """The ``sweep`` command that gives this spec."""
    words = ["sweep", "--scenario", spec.scenario]
    for flag, values in (("--set", spec.sets), ("--grid", spec.grids),
                         ("--spread", spec.spreads)):  # fmt: skip
        for v in values:
            words += [flag, v]
    if spec.samples:
        words += ["--monte-carlo", str(spec.samples)]
    words += ["--seed", str(spec.seed), "--record-every", str(spec.record_every)]
    return shlex.join(words)
