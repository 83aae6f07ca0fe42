"""Offline simulator speed (issue 6, item 1): fig8 simulated seconds per wall second against
the same model integrated by solve_ivp (LSODA) restarted at every control period with the
voltages held, measured in the same run; cost against control rate and run length; accuracy
of both against a reference solution."""

from __future__ import annotations

import time

import numpy as np
from baseline_lsoda import run_lsoda_loop
from common import best_of, machine, table, write_section

from deva_ros.physics import jit
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import run_closed_loop

SHORT = {  # fig8 compressed into 2.5 s (as test_lockstep): force steps and the reference step
    "duration": 2.5,
    "external_force.step_times": [0.4, 0.9, 1.4, 45.0],
    "delta_d.step_times": [1.8],
}


def wall(fn) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def fast(duration: float, rate: float = 1000.0, *, fused_loop: bool = True) -> float:
    """Wall time [s] of run_closed_loop(fig8) (what ``sim --scenario fig8`` runs, with its
    progress callback) for ``duration`` s at ``rate`` Hz; the best of two runs."""
    sc = load_scenario("fig8", {"duration": duration, "controller.control_rate_hz": rate})
    return best_of(lambda: run_closed_loop(sc, lambda _: None, fused_loop=fused_loop), 2)


def main() -> None:
    run_closed_loop(load_scenario("fig8", {"duration": 0.01}))  # load / compile the kernels
    base_s = 10.0
    t_base = wall(lambda: run_lsoda_loop(load_scenario("fig8", {"duration": base_s})))
    t_60 = fast(60.0)
    t_class = fast(10.0, fused_loop=False)
    rt_base, rt_fast, rt_class = base_s / t_base, 60.0 / t_60, 10.0 / t_class
    mode = "numba-compiled kernels" if jit.ENABLED else "pure-Python kernels (numba absent)"
    head = table(
        ["path", "simulated s", "wall s", "x real time", "periods/s", "ratio to baseline"],
        [
            ["baseline: LSODA restarted each period (ZOH)", base_s, t_base, rt_base,
             1000 * rt_base, 1.0],
            [f"run_closed_loop class path (ClosedLoop, as the nodes), {mode}", 10.0, t_class,
             rt_class, 1000 * rt_class, rt_class / rt_base],
            [f"run_closed_loop (sim's path: fused loop), SDIRK3 5 kHz, {mode}", 60.0, t_60,
             rt_fast, 1000 * rt_fast, rt_fast / rt_base],
        ],
    )  # fmt: skip
    rates = []
    for rate in (100.0, 1000.0, 10000.0):
        t = fast(5.0, rate)
        rates.append([f"{rate:g} Hz", 5.0 * rate / t, 5.0 / t, 1e6 * t / (5.0 * rate)])
    lengths = [[f"{d:g} s", d / t, 1e6 * t / (1000 * d)] for d, t in
               ((5.0, fast(5.0)), (20.0, fast(20.0)), (60.0, t_60))]  # fmt: skip
    ref = run_closed_loop(load_scenario("fig8", {**SHORT, "plant.physics_rate_hz": 40000.0}))
    ref_delta = ref.columns["plant_delta"]
    lsoda_tight = run_lsoda_loop(load_scenario("fig8", SHORT), rtol=1e-11, atol=1e-14)
    fast_delta = run_closed_loop(load_scenario("fig8", SHORT)).columns["plant_delta"]
    lsoda_delta = run_lsoda_loop(load_scenario("fig8", SHORT))
    acc = table(
        ["solution", "max abs(delta - SDIRK3 at 40 kHz) [m]", "max abs(delta - LSODA tight) [m]"],
        [[name, float(np.max(np.abs(x - ref_delta))), float(np.max(np.abs(x - lsoda_tight)))]
         for name, x in (("fast path (SDIRK3, 5 kHz)", fast_delta),
                         ("baseline LSODA rtol 1e-6", lsoda_delta),
                         ("LSODA rtol 1e-11, atol 1e-14", lsoda_tight))],
    )  # fmt: skip
    body = f"""{machine()}; kernels: {mode}. Target: >= 100x real time and >= 5x the baseline.
The fused loop (`deva_ros/sim/loop.py`) runs the plant and controller kernels of the class
path in one compiled loop (equal results, `test/test_fused_loop.py`); the class path is the
per-period `ClosedLoop` (Plant, Controller objects, as the ROS nodes run them).

{head}

Cost against the control rate (fig8, 5 s):

{table(["control rate", "periods/s", "x real time", "us per period"], rates)}

Cost against the run length (fig8, 1 kHz, fused loop; the fixed part is the set-up, mostly
the observer's gains: 8 Riccati solves):

{table(["length", "x real time", "us per period"], lengths)}

Accuracy (fig8 compressed into 2.5 s: force steps and the 8 mm reference step; the two
references agree with each other to ~1e-10 m):

{acc}
"""
    write_section("offline", "Offline simulator (fig8)", body)


if __name__ == "__main__":
    main()
