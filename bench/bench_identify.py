"""Identification (issue 16): the whole ``identify`` command on a 60 s identify_excitation bag
(60 000 samples, 8 parameters, 5 starts) against a naive finite-difference least squares over
the uncompiled model, both fresh processes measured in the same run, in turn.

The naive baseline is what one writes first: every residual evaluation rebuilds the plant
from the parameters and recomputes the whole force along the record (Fin, the supplies'
outputs, Eq 14's relaxation, F_em, m delta'', MODEL.md Eq 4-21) with the package's numba
kernels off (``DEVA_ROS_JIT=0``), then smooths and samples it like ``identify``;
scipy.optimize.least_squares with its finite-difference Jacobian, the same scaling, bounds and
tolerances. It runs only identify's first start (from the base values): its five starts would
take ~15 min here. ``identify`` factors the model (Eq 6 linear in C1-C3, F_em in chi, the
inertia in m: only the relaxation is recomputed per evaluation, by a compiled recursion).

Usage: ``python bench/bench_identify.py [--repeat N]`` (``make bench BENCH=identify``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import BENCH_DIR, machine, table, write_section

REPO = BENCH_DIR.parent
# the device recorded: the paper's films and mass, several of them off (as in the README)
DEVICE = ("plant.films.C1=33000", "plant.films.v2=1.2", "plant.films.chi=1.1",
          "plant.mass=0.06")  # fmt: skip


def naive(bag: Path) -> None:
    """Child mode: read the bag, fit from identify's first start by the naive model; print
    the times and the estimates as JSON."""
    import numpy as np
    from scipy.optimize import least_squares

    from deva_ros.identify.fit import MAX_EVALUATIONS, TOLERANCE, Problem
    from deva_ros.identify.model import (
        DEFAULT_NAMES,
        ForceModel,
        second_difference,
        smooth,
        with_values,
    )
    from deva_ros.identify.recording import read_recording
    from deva_ros.physics.films import FilmModel
    from deva_ros.physics.imposed_motion import relaxation_states
    from deva_ros.physics.params import PlantParams
    from deva_ros.physics.supply import output_series

    t0 = time.perf_counter()
    rec = read_recording(bag)
    base = PlantParams()
    problem = Problem(ForceModel(rec, base), DEFAULT_NAMES)  # scaling, bounds, starts only
    at, measured = problem.model.at, problem.model.measured
    t1 = time.perf_counter()

    def residuals(x: np.ndarray) -> np.ndarray:
        plant = with_values(base, problem.values(x))
        films = FilmModel(plant.films)
        volts = output_series(plant.supply, rec.commands, rec.period)
        fin = films.f_in(rec.delta)
        force = films.D * fin
        for gamma in relaxation_states(fin, rec.period, films.v_rates, films.B):
            force = force + gamma
        force = force + films.f_em(rec.delta, volts[:, 0] ** 2, volts[:, 1] ** 2)
        force = force + plant.mass * second_difference(rec.delta) / rec.period**2
        return smooth(force)[at] - measured

    calls = 0

    def counted(x: np.ndarray) -> np.ndarray:
        nonlocal calls
        calls += 1
        return residuals(x)

    found = least_squares(
        counted, problem.x0, bounds=(problem.lower, problem.upper), method="trf",
        ftol=TOLERANCE, xtol=TOLERANCE, gtol=TOLERANCE, max_nfev=MAX_EVALUATIONS,
    )  # fmt: skip
    t2 = time.perf_counter()
    estimates = problem.values(found.x)
    print(json.dumps({"read": t1 - t0, "fit": t2 - t1, "calls": calls,
                      "status": int(found.status), "estimates": estimates}))  # fmt: skip


def compiled(bag: Path) -> None:
    """Child mode: identify's read and fit (all starts, standard errors) in process; print
    the times as JSON."""
    from deva_ros.identify.fit import fit
    from deva_ros.identify.model import DEFAULT_NAMES, ForceModel
    from deva_ros.identify.recording import read_recording
    from deva_ros.physics.params import PlantParams

    t0 = time.perf_counter()
    model = ForceModel(read_recording(bag), PlantParams())
    t1 = time.perf_counter()
    fit(model, DEFAULT_NAMES)
    t2 = time.perf_counter()
    print(json.dumps({"read": t1 - t0, "fit": t2 - t1}))


def _timed(args: list[str], env: dict[str, str] | None = None) -> tuple[float, str]:
    """Wall time [s] of a fresh process and its output."""
    t0 = time.perf_counter()
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=1800,
                          env=env)  # fmt: skip
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{args[:4]}... exit {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    return wall, proc.stdout


def _bag(folder: Path) -> Path:
    """The 60 s excitation bag of DEVICE, with the scenario's sensor noise (seed 0)."""
    sets = [a for s in DEVICE for a in ("--set", s)]
    _timed([sys.executable, "-m", "deva_ros.cli.sim", "--scenario", "identify_excitation",
            "--out", str(folder), "--no-csv", "--no-plots", *sets])  # fmt: skip
    return folder / "identify_excitation_bag"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--naive", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--compiled", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.naive or args.compiled:
        naive(args.naive) if args.naive else compiled(args.compiled)
        return
    load = os.getloadavg()[0]
    # as the identify command sets it (its matrices are small: BLAS threads only contend)
    one_thread = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    uncompiled = dict(one_thread, DEVA_ROS_JIT="0")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bag = _bag(Path(tmp) / "run")
        _timed([sys.executable, "-m", "deva_ros.cli.identify", str(bag), "--out", f"{tmp}/w"])
        for _ in range(args.repeat):  # in turn: the machine's drift hits both alike
            wall_id, _ = _timed([sys.executable, "-m", "deva_ros.cli.identify", str(bag),
                                 "--out", f"{tmp}/id"])  # fmt: skip
            result = json.loads(Path(f"{tmp}/id/identify.json").read_text(encoding="utf-8"))
            wall_nv, out = _timed([sys.executable, str(Path(__file__).resolve()), "--naive",
                                   str(bag)], uncompiled)  # fmt: skip
            _, fast = _timed([sys.executable, str(Path(__file__).resolve()), "--compiled",
                              str(bag)], one_thread)  # fmt: skip
            rows.append({"identify": wall_id, "result": result, "naive": wall_nv,
                         "inner": json.loads(out.strip().splitlines()[-1]),
                         "fast": json.loads(fast.strip().splitlines()[-1])})  # fmt: skip
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "result"}), flush=True)
    write_section("identify", "Identification of a 60 s excitation bag", _report(rows, load))


def _report(rows: list[dict], load: float) -> str:  # type: ignore[type-arg]
    def med(xs: list[float]) -> float:
        return statistics.median(xs)

    nv = [r["naive"] for r in rows]
    ident = [r["identify"] for r in rows]
    starts = rows[0]["result"]["starts"]
    first = starts[0]["evaluations"]
    table_rows = [
        ["naive FD least squares, uncompiled model, identify's first start only (fresh "
         "process: read + fit): **baseline**", med(nv), min(nv), 1.0, 1.0],
        [f"`identify BAG --out DIR` (whole command: read, fit with all {len(starts)} starts, "
         "standard errors, plant.yaml, JSON, figure)", med(ident), min(ident),
         med([a / b for a, b in zip(nv, ident, strict=True)]),
         min(a / b for a, b in zip(nv, ident, strict=True))],
    ]  # fmt: skip
    inner = [r["inner"] for r in rows]
    fast = [r["fast"]["fit"] for r in rows]
    slow = [i["fit"] for i in inner]
    table_rows += [
        ["in process: the baseline's fit (1 start)", med(slow), min(slow), 1.0, 1.0],
        [f"in process: identify's fit ({len(starts)} starts, standard errors)", med(fast),
         min(fast), med([a / b for a, b in zip(slow, fast, strict=True)]),
         min(a / b for a, b in zip(slow, fast, strict=True))],
    ]  # fmt: skip
    per_call = [i["fit"] / i["calls"] for i in inner]
    estimates = {e["name"]: e for e in rows[0]["result"]["estimates"]}
    agree = max(abs(inner[0]["estimates"][n] / e["value"] - 1.0) for n, e in estimates.items())
    devices = ", ".join(f"`{s}`" for s in DEVICE)
    return f"""
Measured on {machine()} (load average {load:.1f}); {len(rows)} rounds, in turn; the bag:
`sim --scenario identify_excitation` with {devices} (60 000 samples at 1 kHz, the scenario's
1 um / 2 mN sensor noise), the default 8 parameters fitted.

{table(["command", "median [s]", "min [s]", "speed-up (median)", "speed-up (min)"], table_rows)}

- The baseline fits from one start; identify from {len(starts)} (the base values, then the
  relaxation rates 3x slower and faster): per start the gap is about {len(starts)} times the
  ratios above. The baseline's fit took {inner[0]["calls"]} model evaluations (Jacobian
  columns included), {med(per_call):.3g} s each (median); identify's first start took
  {first} evaluations besides its Jacobians, as the baseline's.
- Same estimator, same answer: the baseline's estimates are within {agree:.1e} (relative) of
  identify's (baseline status {inner[0]["status"]}; identify's residual rms
  {rows[0]["result"]["residual_rms"] * 1e3:.3g} mN).
- Reading the bag and setting the model up: {med([i["read"] for i in inner]):.3g} s in the
  baseline (uncompiled), {med([r["fast"]["read"] for r in rows]):.3g} s in identify (median).
  The rest of identify's whole command is its imports and the figure (matplotlib).
"""


if __name__ == "__main__":
    main()
