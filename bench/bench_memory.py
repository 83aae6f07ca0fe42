"""Memory of the nodes over a 1 kHz real-time run: VmRSS of plant, controller and recorder
(plus the reference playing fig8) sampled every second from /proc/PID/status.

Growth = the mean VmRSS of the last window over that of the first window (after a warm-up);
the 10-minute projection extrapolates the least-squares slope after the warm-up.
``python bench/bench_memory.py [--quick | --full] [--seconds S]``: default 75 s (windows of
16 s), ``--quick`` 40 s, ``--full`` the 10-minute run (windows of 60 s).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from common import machine, table, write_section
from ros_procs import BENCH_DIR, Procs, ros_run

from deva_ros.processes import status_kib

WATCHED = ("plant", "controller", "recorder")
WARMUP = 10.0  # s: imports, discovery, first bag chunks


def start_nodes(procs: Procs, bag: Path) -> None:
    """Plant, controller and reference (fig8) in real time at 1 kHz, and the recorder."""
    node = [sys.executable, "-m"]
    procs.start("recorder", [*node, "deva_ros.nodes.recorder_node", "-o", str(bag)])
    procs.start("controller", [*node, "deva_ros.nodes.controller_node"])
    procs.start("reference", [*node, "deva_ros.nodes.reference_node"])
    procs.start("plant", [*node, "deva_ros.nodes.plant_node"])


def sample(procs: Procs, seconds: float) -> dict[str, np.ndarray]:
    """(time [s], VmRSS [MiB]) rows per watched node, one a second."""
    rows: dict[str, list[tuple[float, float]]] = {n: [] for n in WATCHED}
    t0 = time.monotonic()
    while (now := time.monotonic() - t0) < seconds:
        procs.alive()
        for name in WATCHED:
            kib = status_kib(procs.procs[name].pid)
            if kib is not None:
                rows[name].append((now, kib / 1024))
        time.sleep(max(0.0, 1.0 - (time.monotonic() - t0 - now)))
    return {n: np.array(r) for n, r in rows.items()}


def growth(series: np.ndarray, window: float) -> tuple[float, float, float, float]:
    """First-window mean, last-window mean [MiB], growth between them, projected growth over
    10 minutes (linear fit after the warm-up)."""
    t, rss = series[:, 0], series[:, 1]
    after = t >= WARMUP
    first = rss[after & (t < WARMUP + window)].mean()
    last = rss[t >= t[-1] - window].mean()
    slope = np.polyfit(t[after], rss[after], 1)[0]  # MiB/s
    return first, last, last / first - 1.0, slope * 600.0 / first


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 s")
    parser.add_argument("--full", action="store_true", help="the 10-minute run")
    parser.add_argument("--seconds", type=float, help="run length [s]")
    args = parser.parse_args()
    seconds = args.seconds or (600.0 if args.full else 40.0 if args.quick else 75.0)
    window = 60.0 if seconds >= 300 else max(10.0, (seconds - WARMUP) / 4)
    logs = BENCH_DIR / "out" / "memory"
    bag = logs / "bag"
    shutil.rmtree(bag, ignore_errors=True)
    load0 = os.getloadavg()[0]
    try:
        with ros_run(logs) as procs:
            start_nodes(procs, bag)
            series = sample(procs, seconds)
            peaks = {n: _hwm_mib(procs.procs[n].pid) for n in WATCHED}
    finally:
        shutil.rmtree(bag, ignore_errors=True)
    rows, worst = [], 0.0
    for name in WATCHED:
        first, last, grown, projected = growth(series[name], window)
        worst = max(worst, grown, projected)
        rows.append([name, first, last, f"{100 * grown:+.2f} %", f"{100 * projected:+.2f} %",
                     peaks[name]])  # fmt: skip
    header = ["node", "first window [MiB]", "last window [MiB]", "growth",
              "projected over 10 min", "peak (VmHWM) [MiB]"]  # fmt: skip
    body = f"""
{table(header, rows)}

{seconds:g} s of fig8 in real time at 1 kHz (plant, controller, reference and the recorder
writing every contract topic and /diagnostics to MCAP), VmRSS every second; windows of
{window:g} s after a {WARMUP:g} s warm-up; the projection extrapolates the linear trend after
the warm-up to 600 s (``--full`` measures the 10 minutes). Load average {load0:.1f} at the
start, {os.getloadavg()[0]:.1f} at the end; {machine()}.
Target (growth < 5 %): **{"met" if worst < 0.05 else "not met"}**.
"""
    write_section("memory", "Memory of the nodes over a 1 kHz run", body)
    return 0


def _hwm_mib(pid: int) -> float:
    kib = status_kib(pid, "VmHWM")
    return float("nan") if kib is None else kib / 1024


if __name__ == "__main__":
    sys.exit(main())
