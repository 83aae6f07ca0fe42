"""Analysis (issue 10): ``analyze`` of a 60-minute 1 kHz bag against merely iterating it with
rosbags' AnyReader, both measured in the same run as fresh processes, and the peak RSS of
both; then ``analyze`` of a 10-hour bag, whose peak RSS must be that of the hour's (the bag
is read in one pass in bounded memory).

The bags are generated, not simulated: what a recorder writes in real-time mode (joint_states,
load_cell, voltage_command, controller_state, plant_state at 1 kHz; reference, impedance,
external_force at 100 Hz, logged a little after their stamps), with plausible fig8-like values
(steps of delta_d and F_int, first-order responses), encoded in bulk by the contract and
written with ContractBagWriter.write_rows. The 10-hour bag (190 M messages) is written with
zstd chunks (~15x smaller: it fits the disk cache) and deleted afterwards.

Usage: ``python bench/bench_analysis.py [--minutes M] [--hours H] [--bag DIR]`` (defaults 60
minutes and 10 hours, in a temporary folder; about 12 minutes, mostly the AnyReader baseline
and generating the long bag; ``--hours 0`` skips the long bag).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from common import machine, table, write_section
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.bag.writer import ContractBagWriter, contract_layout

RATE = 1000  # Hz, sensor and control rate
SLOW = 10  # reference, impedance and external_force: every 10th period (100 Hz)
BLOCK = 10_000  # periods generated at once
Array = NDArray[np.float64]

ITERATE = """
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader
with AnyReader([Path(sys.argv[1])]) as reader:
    n = sum(1 for _ in reader.messages())
print(n)
"""


def signals(k: NDArray[np.int64]) -> dict[str, Array]:
    """fig8-like columns at periods k: delta_d steps every 60 s, F_int steps every 20 s,
    delta following delta_d + F_int / S_d with a 0.19 s time constant (Eq 28)."""
    t = k / RATE
    delta_d = np.where((t // 60) % 2 == 1, 0.002, 0.0)
    force = np.array([0.0, 0.05, -0.05, 0.1])[(t // 20).astype(int) % 4]
    since = np.minimum(t % 20, t % 60)
    target = delta_d + force / 50.0
    delta = target - 1e-3 * np.exp(-since / 0.19) * np.sign(force + 1e-9)
    velocity = 1e-3 / 0.19 * np.exp(-since / 0.19) * np.sign(force + 1e-9)
    f_ve = 280.0 * delta
    v1 = 4000.0 + 2e5 * delta
    v2 = np.maximum(1.0, 4000.0 - 2e5 * delta)
    return {"t": t, "delta_d": delta_d, "F_int": force, "delta": delta, "velocity": velocity,
            "F_ve": f_ve, "V1": v1, "V2": v2}  # fmt: skip


def topic_values(s: dict[str, Array]) -> dict[str, list[Array]]:
    """Each topic's float columns (in contract.NAMES order) from the signals."""
    n = len(s["t"])
    zero, one = np.zeros(n), np.ones(n)
    e = s["delta"] - s["delta_d"]
    f_em = 1.49e-6 * (
        0.02 * (s["V2"] ** 2 - s["V1"] ** 2) - s["delta"] * (s["V1"] ** 2 + s["V2"] ** 2)
    )
    s_c = 1.49e-6 * (s["V1"] ** 2 + s["V2"] ** 2)
    controller = {"delta_hat": s["delta"], "delta_dot_hat": s["velocity"],
                  "gamma1_hat": 0.1 * s["F_ve"], "gamma2_hat": -0.02 * s["F_ve"],
                  "F_ve_hat": s["F_ve"], "F_dist_hat": zero,
                  "S_d": 50 * one, "S": 50 * one, "S_c": s_c, "sigma": zero - 1.0, "b": 10 * one,
                  "e": e, "infeasible": zero, "V1": s["V1"], "V2": s["V2"]}  # fmt: skip
    plant = [s["delta"], s["velocity"], 0.1 * s["F_ve"], -0.02 * s["F_ve"], s["F_ve"], f_em,
             s["F_int"], s["V1"], s["V2"], s["V1"] / 8e-5, s["V2"] / 8e-5, zero]  # fmt: skip
    return {
        "joint_states": [s["delta"]],
        "load_cell": [s["F_int"]],
        "voltage_command": [s["V1"], s["V2"]],
        "reference": [s["delta_d"], zero, zero],
        "impedance": [50 * one, 10 * one],
        "controller_state": [controller[name] for name in c.CONTROLLER_STATE_NAMES],
        "plant_state": plant,
        "external_force": [s["F_int"]],
    }


FAST = ("joint_states", "load_cell", "plant_state", "controller_state", "voltage_command")
SLOW_TOPICS = ("reference", "impedance", "external_force")  # every SLOW-th period


def _entries(writer: ContractBagWriter, first: int, rows: int) -> list:
    """Rows of SLOW periods each, from period ``first``: per row the slow topics logged 20 us
    after the row's first period, then each period's fast topics logged 100 us after it (as
    a recorder in real time logs them), payloads encoded in bulk by the contract."""
    k = np.arange(first, first + rows * SLOW)
    values = topic_values(signals(k))
    entries = []
    for topic in SLOW_TOPICS:
        pick = slice(0, None, SLOW)
        data = c.encode(contract_layout(topic), k[pick] / RATE, [v[pick] for v in values[topic]])
        entries.append((writer.connection(topic), k[pick] * 1_000_000 + 20_000, data))
    for j in range(SLOW):
        pick = slice(j, None, SLOW)
        for topic in FAST:
            columns = [v[pick] for v in values[topic]]
            data = c.encode(contract_layout(topic), k[pick] / RATE, columns)
            entries.append((writer.connection(topic), k[pick] * 1_000_000 + 100_000, data))
    return entries


def generate(path: Path, minutes: float, *, compression: str = "none") -> int:
    """Write the bag (BLOCK periods at a time, in bulk); returns the number of messages."""
    periods = round(minutes * 60 * RATE) // SLOW * SLOW
    with ContractBagWriter(path, compression=compression) as bag:
        for first in range(0, periods, BLOCK):
            bag.write_rows(_entries(bag, first, min(BLOCK, periods - first) // SLOW))
    return periods * len(FAST) + periods // SLOW * len(SLOW_TOPICS)


PEAK = """
import atexit, runpy, sys
report, how, target, *rest = sys.argv[1:]
def peak():  # the process's own high-water RSS (ru_maxrss would carry the parent's over fork)
    with open("/proc/self/status") as status:
        kb = next(line.split()[1] for line in status if line.startswith("VmHWM"))
    with open(report, "w") as out:
        out.write(kb)
atexit.register(peak)
sys.argv = [target, *rest]
if how == "-m":
    runpy.run_module(target, run_name="__main__", alter_sys=True)
else:
    runpy.run_path(target, run_name="__main__")
"""


def timed_child(args: list[str], folder: Path) -> tuple[float, float, int]:
    """Wall and CPU time [s] of a fresh Python process (``-m MODULE ...`` or ``SCRIPT ...``)
    and its own peak RSS [MiB]."""
    report = folder / "peak_kb"
    command = [sys.executable, "-c", PEAK, str(report), *(args if args[0] == "-m" else
                                                          ["-s", *args])]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status):
        raise subprocess.CalledProcessError(os.waitstatus_to_exitcode(status), command)
    return wall, usage.ru_utime + usage.ru_stime, int(report.read_text()) // 1024


def _bag(folder: Path, minutes: float, compression: str = "none") -> tuple[int, str]:
    """Generate the bag in ``folder`` unless a complete one is there; (messages, how)."""
    if (folder / "metadata.yaml").is_file():
        meta = yaml.safe_load((folder / "metadata.yaml").read_text(encoding="utf-8"))
        return int(meta["rosbag2_bagfile_information"]["message_count"]), "reused"
    t0 = time.perf_counter()
    count = generate(folder, minutes, compression=compression)
    return count, f"generated in {time.perf_counter() - t0:.0f} s"


def _size(bag: Path) -> float:
    return sum(p.stat().st_size for p in bag.iterdir()) / 2**30


def _analyze(bag: Path, out: Path) -> tuple[float, float, int]:
    argv = ["-m", "deva_ros.cli.analyze", str(bag), "--out", str(out), "--no-csv"]
    return timed_child(argv, out.parent)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="the compared bag [min]")
    parser.add_argument("--hours", type=float, default=10.0, help="the long bag [h] (0: none)")
    parser.add_argument(
        "--bag", type=Path, help="keep the compared bag here, and reuse it if it is there"
    )
    args = parser.parse_args()
    rows, long_rows = [], []
    with tempfile.TemporaryDirectory(prefix="bench_analysis_") as tmp:
        bag = args.bag or Path(tmp) / "hour_bag"
        count, how = _bag(bag, args.minutes)
        size = _size(bag)
        script = Path(tmp) / "iterate.py"
        script.write_text(ITERATE, encoding="utf-8")
        iterate = timed_child([str(script), str(bag)], Path(tmp))
        analysis = _analyze(bag, Path(tmp) / "analysis")
        for name, (wall, cpu, rss) in (("iterate with AnyReader (baseline)", iterate),
                                       ("analyze BAG --out DIR --no-csv (metrics, JSON, PNG)",
                                        analysis)):  # fmt: skip
            rows.append([name, wall, cpu, count / wall / 1e6, iterate[0] / wall, rss])
        if args.hours:
            long_bag = Path(tmp) / "long_bag"
            long_count, long_how = _bag(long_bag, 60 * args.hours, compression="zstd")
            long_size = _size(long_bag)
            wall, cpu, rss = _analyze(long_bag, Path(tmp) / "long_analysis")
            shutil.rmtree(long_bag)
            long_rows.append([f"analyze, {args.hours:g} h bag ({long_count / 1e6:.0f} M "
                              f"messages, {long_size:.2f} GiB, zstd; {long_how})", wall, cpu,
                              long_count / wall / 1e6, rss, rss / analysis[2]])  # fmt: skip
    ratio = iterate[0] / analysis[0]
    body = f"""{machine()}.
Bag: {args.minutes:g} min at 1 kHz, {count / 1e6:.2f} M messages ({size:.2f} GiB MCAP, {how}).
Each row is a fresh process (Python start-up included), its own peak RSS (VmHWM).
Target: analyze >= 3x faster than the iteration, peak RSS <= 400 MiB; the same peak RSS for
a 10-hour bag. Measured: **{ratio:.1f}x** faster, peak {analysis[2]} MiB.

{table(["run", "wall [s]", "CPU [s]", "M msg/s", "speed-up vs iteration", "peak RSS [MiB]"],
       rows)}
"""  # fmt: skip
    if long_rows:
        body += f"""
The long bag, analysed the same way (generated, analysed, deleted in this run):

{table(["run", "wall [s]", "CPU [s]", "M msg/s", "peak RSS [MiB]", "RSS / the hour's"],
       long_rows)}
"""  # fmt: skip
    write_section("analysis", f"Analysis of a {args.minutes:g}-minute 1 kHz bag", body)


if __name__ == "__main__":
    main()
