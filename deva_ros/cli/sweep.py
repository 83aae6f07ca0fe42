"""``sweep``: parameter grids and Monte-Carlo studies of a closed-loop scenario on Dask."""

from __future__ import annotations

import argparse
import signal
import sys
import textwrap
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from deva_ros.cli import frame
from deva_ros.errors import BagError, ConfigError, DevaError

if TYPE_CHECKING:  # imported lazily below: `sweep --help` stays light
    from deva_ros.sweep.chunk import ChunkResult
    from deva_ros.sweep.engine import Cluster
    from deva_ros.sweep.spec import Sweep, SweepSpec
    from deva_ros.sweep.store import ResultsFolder, RunEntry, SweepRecord

EPILOG = """\
keys: the dotted keys of `sim --set` (b.offset, S_d.offset, plant.mass, plant.films.C1,
controller.dob_gain, ...). --grid KEY=START:STOP:STEP (STOP included when on the step) or
KEY=V1,V2,... (values in YAML syntax); K1,K2=... ties keys to the same values (e.g.
plant.mass,controller.mass). --spread KEY=REL[,uniform|normal]: member j gets
value * (1 + REL z), z uniform in [-1, 1] (default) or standard normal, from a stream of the
key's own seeded by --seed. Grids and spreads combine: every grid cell gets the same N
Monte-Carlo members. When c0 or c1 of a film set varies, c2 = 1 - c0 - c1 follows. Invalid
keys and values, and inputs the plant refuses (a force beyond 10 kN), are refused before any
work (exit 2). Every mode, observer, DOB variant, the contact wall and noisy sensors run.

execution: a local Dask cluster with one single-threaded worker process per core (--workers
N sizes it), or --scheduler tcp://HOST:PORT for an existing cluster (`dask scheduler`,
`dask worker`, dask-jobqueue, Kubernetes; the workers need deva_ros installed). Members that
share their profiles are run together by the batch path (deva_ros.sim.batch.run_batch), in
chunks of --chunk-size (one chunk = one task); a worker that dies mid-chunk is replaced by
Dask and the chunk runs again.

files in --out DIR: sweep.parquet and sweep.csv (one row per member: member, a column per
axis / spread / derived key named as given, stable, then the metrics below; fractions are
of the samples recorded every --record-every periods), sweep.json (the spec, the scenario with
--set applied, the chunk plan, versions, seed, runs: enough to re-run it exactly), chunks/
(one file per finished chunk, written as they finish), heatmap.png (2-D grid) or grid.png
(1-D grid), montecarlo.png (Monte-Carlo: histograms, worst members).

metrics:{metrics}

Ctrl-C stops cleanly: finished chunks stay; `sweep --resume --out DIR` runs only the others.
`sweep --member DIR ROW` re-runs one member as a normal `sim` run (bag, CSV, PNG), even one
predicted unstable (as the sweep ran it).

exit status: 0 done; 1 the cluster failed the sweep (unreachable, no workers, a chunk
failed): finished chunks stay, --resume continues; 2 usage error or invalid spec;
130 interrupted (Ctrl-C or SIGTERM).
"""


def _epilog() -> str:
    from deva_ros.sweep.columns import METRICS, SEGMENT_PREFIX

    items = [(f"{m.name}{f' [{m.unit}]' if m.unit and m.unit != '1' else ''}", m.description)
             for m in METRICS]  # fmt: skip
    items.append((f"{SEGMENT_PREFIX}S [m]", "e_ss - F_int/S_d of the segment starting at S s"))
    items.append(("failure", "the batch path's error for a member it could not run"))
    lines = [textwrap.fill(f"{name}: {text}", width=92, initial_indent="  ",
                           subsequent_indent="      ") for name, text in items]  # fmt: skip
    return EPILOG.format(metrics="\n" + "\n".join(lines))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sweep",
        description="Run a grid and/or a Monte-Carlo study of a closed-loop scenario on Dask "
        "(a local cluster by default) and write a table, figures and the record to re-run it.",
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", help="scenario name (config/scenarios) or YAML path")
    p.add_argument("--out", type=Path, help="results folder (created)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=START:STOP:STEP|V1,V2",
        help="a grid axis (repeatable; the first varies slowest)",
    )
    p.add_argument(
        "--monte-carlo",
        type=int,
        default=0,
        metavar="N",
        help="N Monte-Carlo members (per grid cell)",
    )
    p.add_argument(
        "--spread",
        action="append",
        default=[],
        metavar="KEY=REL[,uniform|normal]",
        help="a Monte-Carlo spread (repeatable)",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0)")
    frame.add_set(p, "fix a value as in `sim --set` (repeatable)")
    p.add_argument(
        "--record-every",
        type=int,
        default=None,
        metavar="N",
        help="periods between the samples the metrics use (default 10)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on this Dask scheduler instead of a local cluster",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    p.add_argument(
        "--chunk-size",
        type=int,
        metavar="N",
        help="members per task (default: the largest batch over 2 tasks per "
        "worker, bounded by memory)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="finish the interrupted sweep in --out (its spec from sweep.json)",
    )
    p.add_argument(
        "--member",
        nargs=2,
        metavar=("DIR", "ROW"),
        help="re-run member ROW of the sweep in DIR as a sim run (into --out, "
        "default DIR/member_ROW)",
    )
    return p


@dataclass(frozen=True)
class Args:
    """The command line of ``sweep``."""

    scenario: str | None
    out: Path | None
    grid: list[str]
    monte_carlo: int
    spread: list[str]
    seed: int | None
    overrides: list[str]
    record_every: int | None
    scheduler: str | None
    workers: int | None
    chunk_size: int | None
    resume: bool
    member: list[str] | None


def _spec_given(args: Args) -> bool:
    return bool(args.scenario or args.grid or args.spread or args.overrides or args.monte_carlo
                or args.seed is not None or args.record_every is not None)  # fmt: skip


def _spec(args: Args) -> SweepSpec:
    from deva_ros.sweep.spec import DEFAULT_RECORD_EVERY, SweepSpec

    if not args.scenario:
        raise ConfigError("--scenario is required (or --resume / --member)")
    return SweepSpec(
        scenario=args.scenario, sets=tuple(args.overrides), grids=tuple(args.grid),
        spreads=tuple(args.spread), samples=args.monte_carlo,
        seed=0 if args.seed is None else args.seed,
        record_every=DEFAULT_RECORD_EVERY if args.record_every is None else args.record_every,
    )  # fmt: skip


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM stops the sweep like Ctrl-C (KeyboardInterrupt)."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class ReportedInterruptError(Exception):
    """Ctrl-C or SIGTERM during the chunks or the assembly (already reported)."""


@dataclass
class _Run:
    """The bookkeeping of one invocation (one entry of sweep.json's runs)."""

    where: str = ""
    threads: int = 0
    chunks_run: int = 0
    task_seconds: float = 0.0  # compute time the tasks reported
    chunk_seconds: float = 0.0  # wall time from submitting the chunks to the last result
    started: float = field(default_factory=time.time)
    worker_versions: list[list[list[str]]] = field(default_factory=list)

    def entry(self, status: str) -> RunEntry:
        from deva_ros.sweep.store import RunEntry

        return RunEntry(
            started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.started)),
            where=self.where, worker_threads=self.threads, chunks_run=self.chunks_run,
            seconds=round(time.time() - self.started, 3),
            chunk_seconds=round(self.chunk_seconds, 3),
            task_seconds=round(self.task_seconds, 3), status=status,
            worker_versions=self.worker_versions,
        )  # fmt: skip


def _prepare(args: Args, folder: ResultsFolder) -> tuple[Sweep, SweepRecord | None]:
    """(sweep, stored record or None) after every check that needs no cluster."""
    from deva_ros.params import load_yaml_text
    from deva_ros.scenarios import scenario_from_mapping
    from deva_ros.sweep.chunk import check_batch_support
    from deva_ros.sweep.spec import build, support_cases

    if not args.resume:
        if folder.has_record():
            raise ConfigError(f"{folder.path}: holds a sweep already; --resume finishes it, "
                              "or choose another --out")  # fmt: skip
        sweep = build(_spec(args))
        check_batch_support(support_cases(sweep))
        return sweep, None
    record = folder.read_record()
    stored = record.spec
    if _spec_given(args):
        given = _spec(args)
        diff = [k for k, v in given.to_json().items() if stored.to_json()[k] != v]
        if diff:
            raise ConfigError(f"--resume: {', '.join(diff)} differ from the sweep in "
                              f"{folder.path} ({record.command})")  # fmt: skip
    if args.chunk_size is not None and args.chunk_size != record.chunk_size:
        raise ConfigError(f"--chunk-size: a resumed sweep keeps its chunks "
                          f"({record.chunk_size} members each)")  # fmt: skip
    base = scenario_from_mapping(load_yaml_text(record.scenario), "sweep.json scenario")
    return build(stored, base, check_members=False), record  # type: ignore[arg-type]  # a stored sweep scenario is closed-loop


def _check_execution(args: Args) -> Path:
    """The --out folder, after checking the execution options."""
    from deva_ros.sweep.engine import check_address

    if args.out is None:
        raise ConfigError("--out DIR is required")
    if args.scheduler is not None:
        check_address(args.scheduler)
        if args.workers is not None:
            raise ConfigError("--workers sizes the local cluster; not with --scheduler")
    for flag, value in (("--workers", args.workers), ("--chunk-size", args.chunk_size)):
        if value is not None and value < 1:
            raise ConfigError(f"{flag}: must be >= 1, got {value}")
    return args.out


class _Chunks:
    """The chunks of one invocation: which to run, and each result as it arrives."""

    def __init__(
        self, folder: ResultsFolder, sweep: Sweep, record: SweepRecord, run: _Run
    ) -> None:
        from deva_ros.sim.progress import progress_bar

        self.folder, self.sweep, self.record, self.run = folder, sweep, record, run
        self.plan = record.chunks
        finished = folder.done(self.plan)
        self.todo = [i for i in range(len(self.plan)) if i not in finished]
        self.done_members = sweep.size - sum(len(self.plan[i]) for i in self.todo)
        self.show = progress_bar("sweep")

    def on_result(self, index: int, result: ChunkResult) -> None:
        """Write the chunk, note its cost and versions, move the progress bar."""
        from deva_ros.sweep.store import chunk_table, versions

        self.folder.write_chunk(index, chunk_table(self.sweep, self.plan[index], result.columns))
        self.run.chunks_run += 1
        self.run.task_seconds += result.seconds
        theirs = [list(v) for v in result.versions]
        if theirs not in self.run.worker_versions:
            self.run.worker_versions.append(theirs)
            if result.versions != versions():
                print(f"sweep: warning: a worker runs other versions: {theirs}", file=sys.stderr)
        self.done_members += len(self.plan[index])
        if self.show is not None:
            self.show(self.done_members / self.sweep.size)

    def execute(self, cluster: Cluster) -> None:
        """Run the missing chunks; the record notes how it ended (also when interrupted)."""
        from deva_ros.sweep import engine

        plan, todo, status = self.plan, self.todo, "interrupted"
        self.run.where, self.run.threads = cluster.description, cluster.threads
        if 0 < len(todo) < len(plan):
            print(f"sweep: resuming: {len(plan) - len(todo)} of {len(plan)} chunks done, "
                  f"running {len(todo)}", flush=True)  # fmt: skip
        t0 = time.monotonic()
        try:
            jobs = {i: self.sweep.pick(plan[i]) for i in todo}
            engine.run_chunks(cluster, jobs, self.sweep.spec.record_every, self.on_result)
            status = "complete"
        except KeyboardInterrupt:
            missing = len(todo) - self.run.chunks_run
            print(f"\nsweep: interrupted: {len(plan) - missing} of {len(plan)} chunks are in "
                  f"{self.folder.chunks}; `sweep --resume --out {self.folder.path}` runs the "
                  f"other {missing}", file=sys.stderr)  # fmt: skip
            raise ReportedInterruptError from None
        except engine.SweepError:
            status = "failed"
            raise
        finally:
            self.run.chunk_seconds = time.monotonic() - t0
            self.record.runs.append(self.run.entry(status))
            self.record.status = status
            self.folder.write_record(self.record)


def run_sweep(args: Args) -> int:
    """Validate, run the missing chunks, assemble and draw; returns the exit status."""
    from deva_ros.sweep import engine
    from deva_ros.sweep.figures import draw
    from deva_ros.sweep.report import summarise
    from deva_ros.sweep.spec import auto_chunk_size, plan_chunks
    from deva_ros.sweep.store import CSV, RECORD, TABLE, ResultsFolder, new_record

    folder = ResultsFolder(_check_execution(args))
    sweep, record = _prepare(args, folder)
    started, run = time.monotonic(), _Run()
    if record is not None and not _Chunks(folder, sweep, record, run).todo:
        run.where = "this process (every chunk was done already)"
    else:
        with engine.connect(args.scheduler, args.workers) as cluster:
            if record is None:
                size = args.chunk_size or auto_chunk_size(
                    sweep.members, cluster.threads, sweep.spec.record_every)  # fmt: skip
                record = new_record(sweep, plan_chunks(sweep.members, size), size)
                folder.write_record(record)
            _Chunks(folder, sweep, record, run).execute(cluster)
    try:
        table = folder.assemble(record.chunks)
        figures = draw(table, sweep, folder.path)
    except KeyboardInterrupt:
        print(f"\nsweep: interrupted: every chunk is in {folder.chunks}; `sweep --resume "
              f"--out {folder.path}` writes the table and figures", file=sys.stderr)  # fmt: skip
        raise ReportedInterruptError from None
    summary = summarise(table)
    record.summary = summary
    record.status = "complete"
    folder.write_record(record)
    files = ", ".join([TABLE, CSV, RECORD, *(p.name for p in figures)])
    print(summary.line(time.monotonic() - started, run.where, f"{folder.path}/{{{files}}}"))
    return frame.Exit.OK


def run_member(args: Args, member: Sequence[str]) -> int:
    """``--member DIR ROW``: one member as a sim run (bag, CSV, PNG)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from deva_ros.cli.sim import run_closed_loop_case
    from deva_ros.params import load_yaml_text
    from deva_ros.scenarios import scenario_from_mapping
    from deva_ros.sweep.spec import build
    from deva_ros.sweep.store import TABLE, ResultsFolder

    directory, row_text = member
    try:
        row = int(row_text)
    except ValueError as err:
        raise ConfigError(f"--member: ROW must be an integer, got {row_text!r}") from err
    folder = ResultsFolder(Path(directory))
    record = folder.read_record()
    base = scenario_from_mapping(load_yaml_text(record.scenario), "sweep.json scenario")
    sweep = build(record.spec, base, check_members=False)  # type: ignore[arg-type]  # closed-loop, as stored
    scenario = sweep.member(row)
    given = ", ".join(f"{k}={v}" for k, v in sweep.parameters(row).items())
    print(f"member {row}: {given}")
    table_path = folder.path / TABLE
    if table_path.is_file():
        found = pq.read_table(table_path).filter(pc.field("member") == row)
        if found.num_rows:
            r = found.to_pylist()[0]
            print(f"sweep: stable {r['stable']}, rms error {r['rms_error']:.6g} m, "
                  f"rms(delta - delta_ideal) {r['rms_dev_ideal']:.6g} m, "
                  f"max S_c {r['S_c_max']:.6g} N/m")  # fmt: skip
    out = args.out or folder.path / f"member_{row:05d}"
    out.mkdir(parents=True, exist_ok=True)
    name = f"{Path(sweep.spec.scenario).stem}_member{row}"
    print(run_closed_loop_case(scenario, out, name, allow_unstable=True))  # (as it ran)
    return frame.Exit.OK


def run(args: Args) -> int:
    """The sweep (or ``--member``); SIGTERM stops it like Ctrl-C."""
    try:
        with _sigterm_interrupts():
            if args.member is not None:
                if args.resume or _spec_given(args):
                    raise ConfigError("--member DIR ROW takes no spec (and no --resume)")
                return run_member(args, args.member)
            return run_sweep(args)
    except ReportedInterruptError:
        return frame.Exit.INTERRUPTED


def _errors() -> frame.Errors:
    # SweepError (a DevaError): the cluster failed the sweep
    return (((ConfigError, BagError), frame.Exit.USAGE), ((DevaError, OSError), frame.Exit.FAILED))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sweep``: one line on stderr for a mistake (exit 2) or a failure
    (exit 1); 130 after Ctrl-C / SIGTERM."""
    return frame.main(_parser(), Args, run, argv, errors=_errors,
                      interrupted="\nsweep: interrupted")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
