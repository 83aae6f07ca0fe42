"""Batch mode (issue 11): N closed loops of fig10 (Monte-Carlo over the plant films, 10 %
spread) on every core, against the fused scalar loop (``run_closed_loop``, one core) measured
in the same run: the batch's plant-seconds per wall second over cores x the scalar loop's.

Each figure is the best of REPEAT runs; the scalar loop is measured right before each batch
size (the machine is shared: the best of both is the least disturbed)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numba
from common import machine, table, write_section

from deva_ros.physics import jit
from deva_ros.scenarios import load_scenario
from deva_ros.sim.batch import perturbed, run_batch
from deva_ros.sim.closed_loop import run_closed_loop

REPEAT = 3
SCALAR_S = 20.0  # s simulated by each scalar run
SIZES = ((100, 10.0), (1000, 2.0), (10000, 1.0))  # members, s simulated by each
TARGET = 0.8


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall and CPU seconds (this process's, every thread) of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def scalar_rate() -> tuple[float, float]:
    """Plant-seconds per wall second of the fused scalar loop on fig10, and per CPU second,
    of its best of REPEAT runs."""
    sc = load_scenario("fig10", {"duration": SCALAR_S})
    wall, cpu = min(timed(lambda: run_closed_loop(sc)) for _ in range(REPEAT))
    return SCALAR_S / wall, SCALAR_S / cpu


def batch_rate(n: int, duration: float) -> tuple[float, float]:
    """Plant-seconds per wall second of run_batch over n perturbed fig10 members, and the
    cores it had in that run (its CPU seconds per wall second: below the threads when the
    machine's other work took some), best of REPEAT runs."""
    members = perturbed(load_scenario("fig10", {"duration": duration}), n=n, spread=0.1)
    wall, cpu = min(timed(lambda: run_batch(members, record_every=100)) for _ in range(REPEAT))
    return n * duration / wall, cpu / wall


def main() -> None:
    load_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    run_closed_loop(load_scenario("fig10", {"duration": 0.01}))  # load / compile the kernels
    run_batch(perturbed(load_scenario("fig10", {"duration": 0.01}), n=2, spread=0.1))
    warm = time.perf_counter() - t0
    cores = numba.get_num_threads()
    rows, ratios = [], []
    for n, duration in SIZES:
        scalar, scalar_cpu = scalar_rate()
        rate, had = batch_rate(n, duration)
        ratio = rate / (cores * scalar)
        ratios.append(ratio)
        per_cpu = rate / had / scalar_cpu  # the same work per CPU second: the cost of parallel
        rows.append([f"run_batch, N = {n}", n, duration, rate, had, scalar, ratio, per_cpu])
    met = "**met**" if min(ratios) >= TARGET else "**not met**"
    mode = "numba-compiled kernels" if jit.ENABLED else "pure-Python kernels"
    body = f"""{machine()}; {mode}; {cores} threads (numba threading layer
`{numba.threading_layer()}`); kernels loaded (or compiled) in {warm:.1f} s before the timing.
Each member runs the fused loop's period (`deva_ros/sim/loop.py`: SDIRK3 at 5 kHz, 1 kHz
controller, DOB on) on a core of its own (numba `prange`); the baseline is the fused scalar
loop (`run_closed_loop`, fig10, {SCALAR_S:g} s) measured right before each size. Best of
{REPEAT} runs each; record_every = 100. The last column sets the plant-seconds per CPU second
of both against each other: what running in parallel costs, apart from the cores that the
machine's other work left to the batch.
Target: batch >= {TARGET} x ({cores} cores x the scalar loop) at every size: {met}
(load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end).

{
        table(
            [
                "path",
                "N",
                "simulated s each",
                "batch plant-s per wall s",
                "cores the batch had (CPU s / wall s)",
                "scalar loop plant-s per wall s",
                "batch / (cores x scalar)",
                "batch / scalar per CPU s",
            ],
            rows,
        )
    }
"""
    write_section("batch", "Batch mode (fig10 Monte-Carlo)", body)


if __name__ == "__main__":
    main()
