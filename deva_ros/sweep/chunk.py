"""One chunk of a sweep, as a Dask task runs it: its members through the batch path
(``deva_ros.sim.batch.run_batch``), reduced to per-member metrics (never time series).

The members of a chunk share their profiles (``spec.group_key``): one ``run_batch`` call. If
the batch path raises SimulationError (a member whose numbers it cannot continue, e.g. an
estimate that diverged to infinity), the chunk is split in halves until that member runs
alone; it is kept as diverged with its error in the ``failure`` column, never dropped.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError, SimulationError
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sim.batch import run_batch
from deva_ros.sweep.columns import FAILURE
from deva_ros.sweep.metrics import member_metrics
from deva_ros.sweep.store import versions

Columns = dict[str, NDArray[np.generic]]


@dataclass(frozen=True)
class ChunkResult:
    """What a task sends back: metric columns (one row per member), its compute time and
    the versions it ran with."""

    columns: Columns
    seconds: float  # wall time of the batch runs and metrics on the worker
    versions: tuple[tuple[str, str], ...]


def _failed(n: int, message: str) -> Columns:
    """Rows of members the batch path could not run: diverged, every metric empty."""
    return {"stable": np.zeros(n, dtype=bool), FAILURE: np.array([message] * n, dtype=object)}


def _missing(like: NDArray[np.generic], n: int) -> NDArray[np.generic]:
    """n empty values for a column like ``like``: NaN for numbers, None (null) otherwise."""
    if like.dtype.kind == "f":
        return np.full(n, np.nan)
    return np.array([None] * n, dtype=object)


def _concat(parts: Sequence[Columns], sizes: Sequence[int]) -> Columns:
    """Stack column sets of consecutive member ranges (missing columns: empty values)."""
    names = list(dict.fromkeys(k for p in parts for k in p))
    out: Columns = {}
    for name in names:
        like = next(p[name] for p in parts if name in p)
        pieces = [part.get(name, _missing(like, n)) for part, n in zip(parts, sizes, strict=True)]
        out[name] = np.concatenate([p.astype(object) for p in pieces]) if any(
            p.dtype != like.dtype for p in pieces) else np.concatenate(pieces)  # fmt: skip
    return out


def _run(members: Sequence[ClosedLoopScenario], record_every: int) -> Columns:
    try:
        result = run_batch(members, record_every=record_every)
    except SimulationError as err:
        if len(members) == 1:
            return _failed(1, str(err))
        half = len(members) // 2
        parts = [_run(members[:half], record_every), _run(members[half:], record_every)]
        return _concat(parts, [half, len(members) - half])
    columns = member_metrics(members, result)
    columns[FAILURE] = np.array([""] * len(members), dtype=object)
    return columns


def run_chunk(members: Sequence[ClosedLoopScenario], record_every: int) -> ChunkResult:
    """The metric columns of ``members`` (one batch; see the module docstring)."""
    t0 = time.perf_counter()
    columns = _run(members, record_every)
    return ChunkResult(columns, time.perf_counter() - t0, versions())


def check_batch_support(cases: Sequence[tuple[str, ClosedLoopScenario]]) -> None:
    """Run each case for one control period through the batch path; a case it refuses
    raises ConfigError naming the case (what the user gave: a --set or --grid value)."""
    for label, scenario in cases:
        probe = dataclasses.replace(scenario, duration=scenario.controller.period)
        try:
            run_batch([probe])
        except ConfigError as err:
            msg = f"{label}: the batch path cannot run it ({err}); sweep refuses it"
            raise ConfigError(msg) from err
