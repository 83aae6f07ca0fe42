"""Analysis (issue 6, item 5): seconds to ``analyze`` a 1-hour 1 kHz bag against merely
iterating it with rosbags' AnyReader, both measured in the same run.

The bag is generated, not simulated: what a recorder writes in real-time mode over an hour
(joint_states, load_cell, voltage_command, controller_state, plant_state at 1 kHz; reference,
impedance, external_force at 100 Hz), with plausible fig8-like values
(steps of delta_d and F_int, first-order responses). Messages are built by patching the float
fields of one serialised template per topic with numpy, then written with ContractBagWriter.
Iteration and analysis each run in a fresh process (same start-up cost; peak RSS measured).

Usage: ``python bench/bench_analysis.py [--minutes M] [--bag DIR]`` (default 60 minutes, in
a temporary folder; the run takes about 3-4 minutes, most of it writing and reading the bag).
"""

from __future__ import annotations

import argparse
import resource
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


def timed_child(args: list[str]) -> tuple[float, int]:
    """Wall time [s] of a fresh Python process and its peak RSS [MiB]."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss // 1024


def _bag(folder: Path, minutes: float) -> tuple[int, str]:
    """Generate the bag in ``folder`` unless a complete one is there; (messages, how)."""
    if (folder / "metadata.yaml").is_file():
        meta = yaml.safe_load((folder / "metadata.yaml").read_text(encoding="utf-8"))
        return int(meta["rosbag2_bagfile_information"]["message_count"]), "reused"
    t0 = time.perf_counter()
    count = generate(folder, minutes)
    return count, f"generated in {time.perf_counter() - t0:.0f} s with ContractBagWriter"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="recorded duration")
    parser.add_argument(
        "--bag", type=Path, help="keep the bag here, and reuse it if it is there (~3.5 GiB)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_analysis_") as tmp:
        bag = args.bag or Path(tmp) / "hour_bag"
        count, how = _bag(bag, args.minutes)
        size = sum(p.stat().st_size for p in bag.iterdir()) / 2**30
        iterate, rss_iter = timed_child(["-c", ITERATE, str(bag)])
        argv = ["-m", "deva_ros.cli.analyze", str(bag), "--out", str(Path(tmp) / "analysis")]
        analysis, rss_analysis = timed_child([*argv, "--no-csv"])
    rows = [
        ["iterate with AnyReader (baseline)", iterate, count / iterate / 1e6, 1.0, rss_iter],
        ["analyze BAG --out DIR --no-csv (metrics, JSON, PNG)", analysis,
         count / analysis / 1e6, analysis / iterate, rss_analysis],
    ]  # fmt: skip
    body = f"""{machine()}.
Bag: {args.minutes:g} min at 1 kHz, {count / 1e6:.2f} M messages ({size:.2f} GiB MCAP, {how}).
Each row is a fresh process (Python start-up included); peak RSS is the largest of the
processes so far (the iteration runs first). Target: analyze < 3x the iteration time.

{table(["run", "wall [s]", "M msg/s", "ratio to iteration", "peak RSS [MiB]"], rows)}
"""
    write_section("analysis", f"Analysis of a {args.minutes:g}-minute 1 kHz bag", body)


if __name__ == "__main__":
    main()
