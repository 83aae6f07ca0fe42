"""``sweep`` on real Dask clusters: the local one it starts, and a ``dask scheduler`` with
``dask worker`` processes started here on 127.0.0.1. Each gives the table of the in-process
batch exactly; a worker killed mid-sweep and a Ctrl-C followed by ``--resume`` do too.

Every process a test starts is killed by the test (by pid); the sweep's own worker
processes must be gone when it exits; every wait has a deadline.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from deva_ros.sweep.chunk import run_chunk
from deva_ros.sweep.spec import SweepSpec, build, plan_chunks
from deva_ros.sweep.store import ResultsFolder, chunk_table

REPO = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).parent / "dask"
# fig10 from a 2 mm offset for 0.15 s, b T / m = 1, 2, 2.5, 3 (m = 0.1 kg), 3 Monte-Carlo
# members over the plant's C1 each: 12 members, 4 batches (one per b), 8 chunks of <= 2
SPEC = SweepSpec(
    "fig10", sets=("duration=0.15", "plant.initial_delta=0.002"),
    grids=("b.offset=100,200,250,300",), spreads=("plant.films.C1=0.1",), samples=3, seed=7,
    record_every=5,
)  # fmt: skip
CHUNKS = 8
# Ctrl-C after the first chunk, or a worker killed while it holds one, must land while
# others still run: 6 chunks of one 120 s member each (~0.3-3 s apiece here), where SPEC's
# chunks take milliseconds after the first (ci of stop 22: all 8 were done before a poll)
RESUME_SPEC = SweepSpec(
    "fig10", sets=("duration=120", "plant.initial_delta=0.002"), grids=("b.offset=100,200",),
    spreads=("plant.films.C1=0.1",), samples=3, seed=7, record_every=50,
)  # fmt: skip
RESUME_CHUNKS = 6
RUN_TIMEOUT = 240.0


def spec_flags(spec: SweepSpec = SPEC) -> list[str]:
    flags = ["--scenario", spec.scenario, "--monte-carlo", str(spec.samples),
             "--seed", str(spec.seed), "--record-every", str(spec.record_every),
             "--chunk-size", "2"]  # fmt: skip
    for flag, values in (("--set", spec.sets), ("--grid", spec.grids),
                         ("--spread", spec.spreads)):  # fmt: skip
        for v in values:
            flags += [flag, v]
    return flags


def in_process_table(spec: SweepSpec, folder: ResultsFolder, batches: int) -> pa.Table:
    """The table of the in-process batch: each batch whole, one run_batch call, here."""
    sweep = build(spec)
    plan = plan_chunks(sweep.members, chunk_size=sweep.size)
    assert len(plan) == batches
    for i, members in enumerate(plan):
        result = run_chunk([sweep.members[m] for m in members], spec.record_every)
        folder.write_chunk(i, chunk_table(sweep, members, result.columns))
    return folder.assemble(plan)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> pa.Table:
    return in_process_table(SPEC, ResultsFolder(tmp_path_factory.mktemp("in_process")), 4)


@pytest.fixture(scope="module")
def resume_reference(tmp_path_factory: pytest.TempPathFactory) -> pa.Table:
    folder = ResultsFolder(tmp_path_factory.mktemp("in_process_resume"))
    return in_process_table(RESUME_SPEC, folder, 2)


def assert_same_table(table: pa.Table, expected: pa.Table) -> None:
    """Equal column names and values, exactly (NaN equals NaN)."""
    assert table.column_names == expected.column_names
    for name in expected.column_names:
        got, want = table.column(name).to_pylist(), expected.column(name).to_pylist()
        same = [g == w or (isinstance(g, float) and isinstance(w, float) and math.isnan(g)
                           and math.isnan(w)) for g, w in zip(got, want, strict=True)]  # fmt: skip
        assert all(same), f"{name}: {got} != {want}"


def wait_for(condition: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``condition`` until it returns something true, at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def _alive(pids: set[int]) -> list[int]:
    """The processes of ``pids`` still running (not zombies)."""
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


class Sweep:
    """A ``sweep`` process; remembers its descendants (the local cluster's workers)."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self.out = open(log, "w")  # noqa: SIM115 (closed in finish)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "deva_ros.cli.sweep", *args], cwd=REPO, stdout=self.out,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        self.descendants: set[int] = set()

    def watch(self) -> None:
        try:
            children = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return
        self.descendants |= {c.pid for c in children}

    def finish(self, timeout: float = RUN_TIMEOUT) -> tuple[int, str]:
        """Wait for the exit (killing it after ``timeout``); then every descendant must be
        gone within 30 s. Returns (exit status, output)."""
        deadline = time.monotonic() + timeout
        try:
            while self.proc.poll() is None and time.monotonic() < deadline:
                self.watch()
                time.sleep(0.1)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait(timeout=30)
            self.out.close()
        text = self.log.read_text()
        assert time.monotonic() < deadline, f"sweep did not finish in {timeout:g} s:\n{text}"
        try:
            wait_for(lambda: not _alive(self.descendants), 30.0, "the sweep's workers to exit")
        finally:
            for pid in _alive(self.descendants):  # a leak fails the test; never leave it
                os.kill(pid, signal.SIGKILL)
        return self.proc.returncode, text


def run_sweep(args: list[str], tmp_path: Path, name: str = "sweep") -> tuple[int, str]:
    return Sweep(args, tmp_path / f"{name}.log").finish()


@contextmanager
def dask_cluster(tmp_path: Path, workers: int) -> Iterator[tuple[str, Any]]:
    """``dask scheduler`` and ``workers`` x ``dask worker --no-nanny`` processes on 127.0.0.1
    (ports of their own; no nanny: a killed worker stays dead); yields (address, a Client of
    the test). Everything is killed at the end."""
    from distributed import Client

    procs: list[subprocess.Popen[bytes]] = []
    logs = []
    client = None

    def start(args: list[str], name: str) -> None:
        log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 (closed below)
        logs.append(log)
        procs.append(subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, cwd=tmp_path))  # fmt: skip

    try:
        file = tmp_path / "scheduler.json"
        start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
               "--scheduler-file", str(file)], "scheduler")  # fmt: skip

        def address() -> str | None:
            try:
                return json.loads(file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                return None

        addr = wait_for(address, 60.0, "the scheduler's address")
        for k in range(workers):
            start(["worker", addr, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                   "--local-directory", str(tmp_path / f"worker{k}"), "--no-nanny"],
                  f"worker{k}")  # fmt: skip
        client = Client(addr, timeout="30s")
        client.wait_for_workers(workers, timeout=90)
        yield addr, client
    finally:
        if client is not None:
            client.close(timeout=10)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        for log in logs:
            log.close()


def table_of(out: Path) -> pa.Table:
    return pq.read_table(out / "sweep.parquet")


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    """``sweep`` on its local cluster of 2 workers: (DIR, exit status, output)."""
    tmp = tmp_path_factory.mktemp("local")
    out = tmp / "out"
    status, text = run_sweep([*spec_flags(), "--out", str(out), "--workers", "2"], tmp)
    return out, status, text


@pytest.mark.slow
def test_local_cluster_equals_in_process_batch(
    reference: pa.Table, local_run: tuple[Path, int, str]
) -> None:
    out, status, text = local_run
    assert status == 0, text
    assert "on local cluster, 2 workers" in text and "12 members" in text
    assert_same_table(table_of(out), reference)
    assert (out / "sweep.csv").read_text().count("\n") == 13  # header + 12 rows
    assert (out / "grid.png").stat().st_size > 10_000
    assert (out / "montecarlo.png").stat().st_size > 10_000
    record = json.loads((out / "sweep.json").read_text())
    assert record["status"] == "complete" and len(record["chunks"]) == CHUNKS
    assert record["spec"] == SPEC.to_json() and record["versions"]["numpy"]


@pytest.mark.slow
@pytest.mark.parametrize("row", [4, 10])  # b = 200 (stable), b = 300 (diverged)
def test_member_reruns_as_a_sim_run(
    local_run: tuple[Path, int, str], row: int, tmp_path: Path
) -> None:
    """``sweep --member DIR ROW``: the scalar simulator on that member's parameters gives
    the figures of the table (the batch path equals it to 1e-12 m)."""
    out, status, _ = local_run
    assert status == 0
    proc = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.sweep", "--member", str(out), str(row), "--out",
         str(tmp_path / "m")], cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    expected = table_of(out).to_pylist()[row]
    assert f"member {row}: b.offset={expected['b.offset']}" in proc.stdout
    name = f"fig10_member{row}"
    assert (tmp_path / "m" / f"{name}_bag").is_dir() and (tmp_path / "m" / f"{name}.png").is_file()
    data = np.genfromtxt(tmp_path / "m" / f"{name}.csv", delimiter=",", names=True)
    e = (data["plant_delta"] - data["delta_d"])[:: SPEC.record_every]
    assert np.sqrt(np.mean(e**2)) == pytest.approx(expected["rms_error"], rel=1e-8)
    assert np.max(np.abs(e)) == pytest.approx(expected["max_error"], rel=1e-8)


@pytest.mark.slow
def test_fig10_grid_over_b_diverges_above_the_sampled_data_bound(reference: pa.Table) -> None:
    """b T / m = 1 stays stable, 2.5 and 3 diverge (saturated within 0.1 s), for every
    Monte-Carlo member; 2 is the edge (the ideal supply's bound: only the 500 Hz lag holds
    the linear loop, and the slew limit defeats it on the 2 mm offset with the DOB's
    predicted estimate): some members diverge there. All are predicted stable by the linear
    check."""
    rows = reference.to_pylist()
    for r in rows:
        if abs(r["bT_over_m"] - 2.0) > 1e-9:
            assert r["stable"] == (r["bT_over_m"] < 2.0), r
        assert r["predicted_stable"], r
    diverged = [r for r in rows if not r["stable"]]
    assert 7 <= len(diverged) <= 9 and max(r["diverged_at"] for r in diverged) < 0.1
    assert all(r["V_max"] == 10000.0 for r in diverged)  # at the supply limit
    assert all(r["rms_dev_ideal"] < 2e-5 for r in rows if r["stable"])  # Eq 28 holds


@pytest.mark.slow
def test_dask_scheduler_and_workers_with_one_killed_mid_sweep(
    resume_reference: pa.Table, tmp_path: Path
) -> None:
    """A ``dask scheduler`` and two ``dask worker`` processes started here: one worker is
    killed (SIGKILL) while it holds a chunk; Dask runs that chunk on the other one and the
    table is the in-process batch's, exactly."""
    out = tmp_path / "out"
    flags = [*spec_flags(RESUME_SPEC), "--chunk-size", "1", "--out", str(out)]
    with dask_cluster(tmp_path, workers=2) as (address, client):
        pids = client.run(os.getpid)  # {worker address: pid}
        sweep = Sweep([*flags, "--scheduler", address], tmp_path / "sweep.log")

        def busy() -> str | None:  # a worker running (or holding) a chunk of the sweep now
            held = client.processing().items()
            return next((w for w, keys in held if any("sweep-chunk-" in str(k) for k in keys)),
                        None)  # fmt: skip

        try:
            victim = wait_for(busy, 120.0, "a worker holding a chunk")
            done_before = len(list((out / "chunks").glob("*.parquet")))
            os.kill(pids[victim], signal.SIGKILL)
        finally:
            status, text = sweep.finish()
        assert done_before < RESUME_CHUNKS  # killed mid-sweep, holding a chunk
        assert status == 0, text
        assert f"on {address}" in text
        assert victim not in client.nthreads()  # the killed worker is gone
    assert_same_table(table_of(out), resume_reference)


@pytest.mark.slow
def test_resume_after_ctrl_c_runs_only_the_missing_chunks(
    resume_reference: pa.Table, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    flags = [*spec_flags(RESUME_SPEC), "--chunk-size", "1", "--out", str(out)]
    sweep = Sweep([*flags, "--workers", "1"], tmp_path / "first.log")
    try:
        wait_for(lambda: list((out / "chunks").glob("*.parquet")), 120.0, "a chunk")
        sweep.watch()
        sweep.proc.send_signal(signal.SIGINT)
    finally:
        status, text = sweep.finish(timeout=60.0)
    assert status == 130, text
    assert "sweep: interrupted:" in text and "--resume" in text and "Traceback" not in text
    record = json.loads((out / "sweep.json").read_text())
    assert record["status"] == "interrupted"
    done = len(list((out / "chunks").glob("*.parquet")))
    assert 1 <= done < RESUME_CHUNKS and not (out / "sweep.parquet").exists()

    status, text = run_sweep(["--resume", "--out", str(out), "--workers", "2"], tmp_path, "2nd")
    assert status == 0, text
    left = RESUME_CHUNKS - done
    assert f"resuming: {done} of {RESUME_CHUNKS} chunks done, running {left}" in text
    record = json.loads((out / "sweep.json").read_text())
    assert [r["chunks_run"] for r in record["runs"]] == [done, left]
    assert record["status"] == "complete"
    assert_same_table(table_of(out), resume_reference)
