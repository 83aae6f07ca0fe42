"""Batch mode (issue 6, item 1): N closed loops of fig10 (Monte-Carlo over the plant films,
10 % spread) advanced together, vectorised over N; plant-seconds per wall second against one
scalar run_closed_loop of the same scenario measured in the same run."""

from __future__ import annotations

import time

from common import machine, table, write_section

from deva_ros.physics import jit
from deva_ros.scenarios import load_scenario
from deva_ros.sim.batch import perturbed, run_batch
from deva_ros.sim.closed_loop import run_closed_loop


def main() -> None:
    scalar_s = 2.0
    sc = load_scenario("fig10", {"duration": scalar_s})
    run_closed_loop(load_scenario("fig10", {"duration": 0.01}))  # load / compile the kernels
    t0 = time.perf_counter()
    run_closed_loop(sc)
    rt_scalar = scalar_s / (time.perf_counter() - t0)
    rows = [["scalar run_closed_loop (baseline)", 1, scalar_s, rt_scalar, 1.0]]
    for n, duration in ((1, 1.0), (100, 1.0), (10000, 0.05)):
        members = perturbed(load_scenario("fig10", {"duration": duration}), n=n, spread=0.1)
        t0 = time.perf_counter()
        run_batch(members, record_every=1000)
        aggregate = n * duration / (time.perf_counter() - t0)
        rows.append([f"run_batch, N = {n}", n, duration, aggregate, aggregate / rt_scalar])
    mode = "numba-compiled kernels" if jit.ENABLED else "pure-Python kernels"
    body = f"""{machine()}; scalar path: {mode}; batch: numpy over N, SDIRK3 at 5 kHz.
Target: >= 10 000x real time in aggregate at N = 10 000.

{table(["path", "N", "simulated s each", "plant-s per wall s", "ratio to scalar"], rows)}
"""
    write_section("batch", "Batch mode (fig10 Monte-Carlo)", body)


if __name__ == "__main__":
    main()
