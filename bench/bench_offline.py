"""Offline tools' speed. Issue 10: ``sim --scenario fig8 --out DIR`` and ``rerun`` of its bag
timed as a user runs them (fresh processes, numba's cache warm, and once cold), with the time
of each phase (import, set-up, loop, bag, CSV, PNG) beside the loop-only figure; ``--help`` of
every executable. Issue 6: the fig8 loop in simulated seconds per wall second against the same
model integrated by solve_ivp (LSODA) restarted at every control period, measured in the same
run; cost against control rate and run length; accuracy against a reference solution."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


REPEAT = 3  # warm runs of each command (min and median reported)
EXECUTABLES = ("sim", "analyze", "rerun", "replay", "repair", "plant", "controller",
               "reference", "recorder", "bringup")  # fmt: skip

PHASES = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import ideal_response, run_closed_loop
from deva_ros.sim.output import write_bag, write_csv
t1 = time.perf_counter()
scenario = load_scenario("fig8")
result = run_closed_loop(scenario)
t2 = time.perf_counter()
run_closed_loop(scenario)
t3 = time.perf_counter()
out = Path(sys.argv[1])
write_bag(result, out / "fig8_bag")
t4 = time.perf_counter()
write_csv(result, out / "fig8.csv")
t5 = time.perf_counter()
from deva_ros.plotting import plot_closed_loop
ideal = ideal_response(result.columns, mass=scenario.controller.mass)
plot_closed_loop(result.columns, out / "fig8.png", scenario.description, ideal)
t6 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "set-up (gains, kernels loaded)": (t2 - t1) - (t3 - t2),
                  "loop": t3 - t2, "bag": t4 - t3, "CSV": t5 - t4, "PNG": t6 - t5}))
"""


def command(argv: list[str], env: dict[str, str] | None = None) -> float:
    """Wall time [s] of a fresh process running ``argv`` (output discarded)."""
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env)  # fmt: skip
    return time.perf_counter() - t0


def exe(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def repeated(make: object, repeat: int = REPEAT) -> tuple[float, float]:
    """(min, median) of ``make()`` (a wall time) over ``repeat`` calls."""
    times = [make() for _ in range(repeat)]  # type: ignore[operator]
    return min(times), statistics.median(times)


# what sim cannot do without, imported and nothing else: numpy, numba loading one cached kernel
# (its first load initialises the compiler and imports scipy.linalg), rosbags' Jazzy types and
# matplotlib's Agg figure; the process ends as sim's does (frame.main: gc.freeze)
FLOOR = """
from deva_ros.physics.kernels import f_in_slope, film_constants
from deva_ros.physics.params import FilmParams
f_in_slope(0.0, film_constants(FilmParams()))
from rosbags.typesys import Stores, get_typestore
get_typestore(Stores.ROS2_JAZZY)
import matplotlib.figure, matplotlib.backends.backend_agg
import gc
gc.freeze()
"""


def whole_commands() -> str:
    """The section on sim and rerun as the user runs them, and --help."""
    with tempfile.TemporaryDirectory(prefix="bench_offline_") as tmp:
        folder = Path(tmp)
        runs = iter(range(1000))

        def sim(env: dict[str, str] | None = None, *only: str) -> float:
            return command([exe("sim"), "--scenario", "fig8", "--out",
                            str(folder / f"sim{next(runs)}"), *only], env)  # fmt: skip

        command([exe("sim"), "--scenario", "fig8", "--out", str(folder / "bag")])  # warm up
        bag = folder / "bag" / "fig8_bag"

        def rerun(env: dict[str, str] | None = None) -> float:
            return command([exe("rerun"), str(bag), "--scenario", "fig8", "--out",
                            str(folder / f"rerun{next(runs)}")], env)  # fmt: skip

        def analyze() -> float:
            return command([exe("analyze"), str(bag), "--out", str(folder / f"a{next(runs)}")])

        sim_warm, rerun_warm, analyze_warm = repeated(sim), repeated(rerun), repeated(analyze)
        sim_bag = repeated(lambda: sim(None, "--no-csv", "--no-plots"))
        cold = dict(os.environ, NUMBA_CACHE_DIR=str(folder / "empty_numba_cache"))
        sim_cold, rerun_cold = sim(cold), rerun(cold)
        (folder / "phases").mkdir()
        ran = subprocess.run([sys.executable, "-c", PHASES, str(folder / "phases")], check=True,
                             capture_output=True, text=True)  # fmt: skip
        phases = json.loads(ran.stdout)
        start = repeated(lambda: command([sys.executable, "-c", "pass"]))
        floor = repeated(lambda: command([sys.executable, "-c", FLOOR]))
        helps = [[name, *repeated(lambda name=name: command([exe(name), "--help"]))]
                 for name in EXECUTABLES]  # fmt: skip
    rows = [
        ["python -c pass (the floor)", *start, 60.0 / start[0], ""],
        ["sim's imports alone (numpy, numba and a cached kernel, rosbags' types, matplotlib)",
         *floor, 60.0 / floor[0], ""],
        ["sim --scenario fig8 --out DIR (bag, CSV, PNG), warm", *sim_warm,
         60.0 / sim_warm[0], ">= 30x"],
        ["sim ... --no-csv --no-plots (the bag alone), warm", *sim_bag, 60.0 / sim_bag[0], ""],
        ["sim ..., cold (numba compiles the kernels)", sim_cold, sim_cold, 60.0 / sim_cold, ""],
        ["rerun BAG --scenario fig8 --out DIR, warm", *rerun_warm, 60.0 / rerun_warm[0],
         ">= 30x"],
        ["rerun ..., cold", rerun_cold, rerun_cold, 60.0 / rerun_cold, ""],
        ["analyze BAG --out DIR (CSV, PNG, JSON)", *analyze_warm, 60.0 / analyze_warm[0], ""],
    ]  # fmt: skip
    loop = phases["loop"]
    phase_rows = [[name, seconds, seconds / loop] for name, seconds in phases.items()]
    total = sum(phases.values())
    phase_rows.append(["total (one process, no start-up)", total, total / loop])
    return f"""Whole commands, each a fresh process ({REPEAT} runs: min and median; fig8 = 60 s of
simulated time at 1 kHz, 480 000 messages in the bag):

{table(["command", "min wall [s]", "median wall [s]", "x real time (min)", "target"], rows)}

Phases of the same work in one process (sim's steps, timed one after the other; the loop is
the fused kernel's second run, the set-up the first run's excess: the observer's gains and
loading the compiled kernels):

{table(["phase", "wall [s]", "/ loop"], phase_rows)}

Target: the bag <= 5x the loop: **{"met" if phases["bag"] <= 5 * loop else "not met"}**
({phases["bag"] / loop:.1f}x). Target: sim (bag, CSV, PNG) >= 30x real time, i.e. 2.0 s:
**{"met" if sim_warm[0] <= 2.0 else "not met"}** ({60.0 / sim_warm[0]:.1f}x); the imports it
needs take {floor[0]:.2f} s of those 2.0 s ({50.0 * floor[0]:.0f} %) before any work. rerun
>= 30x: **{"met" if rerun_warm[0] <= 2.0 else "not met"}** ({60.0 / rerun_warm[0]:.1f}x).

`--help` of every executable (fresh process; target < 0.5 s):

{table(["executable", "min [s]", "median [s]"], helps)}
"""


def main() -> None:
    commands = whole_commands()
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
    body = f"""{machine()}; kernels: {mode}.

{commands}
The loop alone (issue 6). Target: >= 100x real time and >= 5x the baseline.
The fused loop (`deva_ros/sim/loop.py`) runs the plant and controller kernels of the class
path in one compiled loop (equal results, `test/sim/test_fused_loop.py`); the class path is the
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
