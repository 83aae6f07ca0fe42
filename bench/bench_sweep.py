"""Sweeps on Dask (issue 12): a 10 000-member fig10 Monte-Carlo as the whole ``sweep``
command on the local cluster against the in-process batch of the same members (one
``run_batch`` call and the same metrics, also a fresh process), both measured in the same run,
in turn; ``--workers 1`` against ``--workers 2``; Dask's cost per task.

Usage: ``python bench/bench_sweep.py [--repeat N]`` (``make bench BENCH=sweep``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import BENCH_DIR, machine, table, write_section

REPO = BENCH_DIR.parent
MEMBERS = 10_000
SETS = ("duration=0.4", "plant.initial_delta=0.002")  # fig10, moving from a 2 mm offset
SPREADS = ("plant.films.C1=0.1", "plant.films.c1=0.2")
SEED = 1


def _spec():  # type: ignore[no-untyped-def]
    from deva_ros.sweep.spec import SweepSpec

    return SweepSpec("fig10", sets=SETS, spreads=SPREADS, samples=MEMBERS, seed=SEED)


def in_process() -> None:
    """Child mode: build the members and run them as one batch here; print the times."""
    from deva_ros.sweep.chunk import run_chunk
    from deva_ros.sweep.spec import build

    t0 = time.perf_counter()
    sweep = build(_spec())
    t1 = time.perf_counter()
    run_chunk(sweep.members, sweep.spec.record_every)
    t2 = time.perf_counter()
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"build": t1 - t0, "batch": t2 - t1,
                      "cpu": cpu.ru_utime + cpu.ru_stime}))  # fmt: skip


def _timed(args: list[str]) -> tuple[float, str]:
    """Wall time [s] of a fresh process and its output."""
    t0 = time.perf_counter()
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{args[:4]}... exit {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    return wall, proc.stdout


def _sweep(workers: int) -> tuple[float, dict[str, float]]:
    """The whole ``sweep`` command on a local cluster of ``workers``: wall [s] and its run."""
    with tempfile.TemporaryDirectory() as tmp:
        flags = ["--scenario", "fig10", "--monte-carlo", str(MEMBERS), "--seed", str(SEED),
                 "--out", f"{tmp}/out", "--workers", str(workers)]  # fmt: skip
        for s in SETS:
            flags += ["--set", s]
        for s in SPREADS:
            flags += ["--spread", s]
        wall, _ = _timed([sys.executable, "-m", "deva_ros.cli.sweep", *flags])
        run = json.loads(Path(f"{tmp}/out/sweep.json").read_text())["runs"][-1]
    return wall, run


def _overhead() -> dict[str, float]:
    """Per-task cost of the local 2-worker cluster [ms]: no-op tasks, and chunks of one
    member running two control periods (wall x workers - compute, per task)."""
    from distributed import wait

    from deva_ros.sweep import engine
    from deva_ros.sweep.chunk import run_chunk
    from deva_ros.sweep.spec import SweepSpec, build

    tiny = build(SweepSpec("fig10", sets=("duration=0.002",), grids=("b.offset=10",),
                           record_every=1))  # fmt: skip
    member = tiny.members[0]
    out = {}
    with engine.connect(None, 2) as cluster:
        client = cluster.client
        wait([client.submit(run_chunk, [member], 1, pure=False) for _ in range(4)], timeout=120)
        n = 400
        t0 = time.perf_counter()
        wait([client.submit(int, k, pure=False) for k in range(n)], timeout=300)
        out["no-op task"] = 1e3 * (time.perf_counter() - t0) * cluster.threads / n
        n = 100
        t0 = time.perf_counter()
        futures = [client.submit(run_chunk, [member], 1, pure=False) for _ in range(n)]
        wait(futures, timeout=300)
        wall = time.perf_counter() - t0
        compute = sum(f.result(timeout=60).seconds for f in futures)
        out["2-period chunk, beyond its compute"] = 1e3 * (wall * cluster.threads - compute) / n
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--in-process", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.in_process:
        in_process()
        return
    load = os.getloadavg()[0]
    overhead = _overhead()
    rows = []
    for _ in range(args.repeat):  # in turn: the machine's drift hits all three alike
        wall_b, out = _timed([sys.executable, str(Path(__file__).resolve()), "--in-process"])
        inner = json.loads(out.strip().splitlines()[-1])
        wall_2, run_2 = _sweep(2)
        wall_1, run_1 = _sweep(1)
        rows.append({"batch": wall_b, "inner": inner, "w2": wall_2, "w1": wall_1,
                     "run2": run_2, "run1": run_1})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)  # kept in the log if a later round fails
    write_section("sweep", "Sweeps on Dask (fig10 Monte-Carlo, 10 000 members)",
                  _report(rows, overhead, load))  # fmt: skip


def _report(rows: list[dict], overhead: dict[str, float], load: float) -> str:  # type: ignore[type-arg]
    def med(xs: list[float]) -> float:
        return statistics.median(xs)

    tp = [r["batch"] / r["w2"] for r in rows]  # throughput ratio = inverse wall ratio
    tp_inner = [r["inner"]["batch"] / r["run2"]["chunk_seconds"] for r in rows]
    scale = [r["w1"] / r["w2"] / 2.0 for r in rows]  # fraction of linear
    scale_inner = [r["run1"]["chunk_seconds"] / r["run2"]["chunk_seconds"] / 2.0 for r in rows]
    cores = med([r["inner"]["cpu"] / r["batch"] for r in rows])
    table_rows = [
        ["in-process batch (fresh process: build + one run_batch + metrics): **baseline**",
         med([r["batch"] for r in rows]), min(r["batch"] for r in rows), 1.0, 1.0],
        ["sweep, local cluster, 2 workers (whole command)", med([r["w2"] for r in rows]),
         min(r["w2"] for r in rows), med(tp), min(tp)],
        ["sweep, local cluster, 1 worker (whole command)", med([r["w1"] for r in rows]),
         min(r["w1"] for r in rows), med([r["batch"] / r["w1"] for r in rows]),
         min(r["batch"] / r["w1"] for r in rows)],
    ]  # fmt: skip
    inner_rows = [
        ["in-process: run_batch + metrics of the 10 000 members",
         med([r["inner"]["batch"] for r in rows]), 1.0],
        ["in-process: building the members", med([r["inner"]["build"] for r in rows]), ""],
        ["sweep, 2 workers: submitting the chunks -> last result",
         med([r["run2"]["chunk_seconds"] for r in rows]), med(tp_inner)],
        ["sweep, 1 worker: same", med([r["run1"]["chunk_seconds"] for r in rows]),
         med([r["inner"]["batch"] / r["run1"]["chunk_seconds"] for r in rows])],
    ]  # fmt: skip
    met = "**met**" if med(tp) >= 0.8 else "**not met**"
    met_s = "**met**" if med(scale) >= 0.8 else "**not met**"
    chunk = rows[0]["run2"]["task_seconds"] / max(rows[0]["run2"]["chunks_run"], 1)
    share = overhead["2-period chunk, beyond its compute"] / 10.0 / chunk  # ms / s -> %
    return f"""{machine()}; load average {load:.1f} before the first run.
fig10 with `--set {" --set ".join(SETS)}`, `--monte-carlo {MEMBERS}` `--spread
{" --spread ".join(SPREADS)}` `--seed {SEED}`: 10 000 members sharing their profiles, so the
in-process baseline is one batch; the sweep splits it in chunks of
{MEMBERS // (2 * 2)} (2 workers) / {MEMBERS // 2} (1 worker), one task each. Each row is a
fresh process (Python start-up, imports, the cluster's start and stop, the table and the
figures included); {len(rows)} rounds, the three commands in turn; throughput ratio =
baseline wall / wall (same members). The in-process batch used {cores:.2f} cores (CPU / wall:
the batch path is numpy over N today, one core).

{
        table(
            [
                "run",
                "wall median [s]",
                "wall min [s]",
                "throughput / baseline (median)",
                "(worst round)",
            ],
            table_rows,
        )
    }

Inside the commands (medians):

{table(["phase", "wall [s]", "throughput / in-process batch"], inner_rows)}

Scaling from 1 to 2 workers: {med(scale):.2f} of linear for the whole command (worst round
{min(scale):.2f}), {med(scale_inner):.2f} for the chunks alone.

Dask's cost per task on the local 2-worker cluster (wall x workers - compute, per task):
{", ".join(f"{k} {v:.2f} ms" for k, v in overhead.items())}; a chunk of this Monte-Carlo
computes for {chunk:.1f} s, so the per-task cost is {share:.4f} % of it.

Targets: throughput of the local cluster >= 0.8 x the in-process batch: {met}
({med(tp):.2f}); scaling 1 -> 2 workers >= 0.8 x linear: {met_s} ({med(scale):.2f}).
"""


if __name__ == "__main__":
    main()
