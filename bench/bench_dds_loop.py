"""Closed loop over DDS in real time at 1 kHz against a bare rclpy ping-pong, same run.

The loop: the plant node (instrumented, bench/dds_probe.py) and the controller node as two
processes; the latency is from the plant publishing joint_states to the plant receiving the
voltage_command that answers it. The baseline: two bare rclpy processes exchanging the same
message types with the same QoS (JointState + WrenchStamped out, Float64MultiArray back).

``python bench/bench_dds_loop.py [--quick] [--explore] [--seconds S]``: by default two 10 s
ping-pongs (normal priority: the baseline, and SCHED_FIFO as the default nodes) then a 60 s
loop with the nodes' defaults; ``--quick`` 10 s + 15 s; ``--explore`` also runs the other
executor / schedule / priority combinations (the configuration table).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from common import machine, table, write_section
from dds_probe import cpu_seconds, match_loop
from ros_procs import BENCH_DIR, ros_run

RATE = 1000.0
PROBE = str(BENCH_DIR / "dds_probe.py")
# plant executor, plant schedule, controller executor, SCHED_FIFO priority (0: none)
DEFAULT = ("events", "deadline", "events", 10)
EXPLORE = [
    ("single", "timer", "single", 0),
    ("events", "timer", "events", 0),
    ("events", "deadline", "events", 0),
    DEFAULT,
]


def ping_pong(
    executor: str, schedule: str, seconds: float, logs: Path, priority: int = 0
) -> dict[str, Any]:
    """The bare two-process ping-pong."""
    with ros_run(logs) as procs:
        procs.python("pong", PROBE, "pong", "--executor", executor, "--priority", str(priority))
        procs.python("ping", PROBE, "ping", "--executor", executor, "--schedule", schedule,
                     "--rate", str(RATE), "--priority", str(priority))  # fmt: skip
        _run_for(procs, seconds)
        cpu = {n: cpu_seconds(procs.procs[n].pid) for n in ("ping", "pong")}
        procs.stop(["ping", "pong"])
        return procs.result("ping") | {"cpu": cpu, "seconds": seconds}


def loop(config: tuple[str, str, str, int], seconds: float, logs: Path) -> dict[str, Any]:
    """Plant (instrumented) and controller nodes in real time."""
    plant_exec, schedule, ctrl_exec, priority = config
    prio = f"realtime_priority:={priority}"
    with ros_run(logs) as procs:
        procs.python("controller", PROBE, "controller", "--ros-args",
                     "-p", f"executor:={ctrl_exec}", "-p", f"control_rate_hz:={RATE}",
                     "-p", prio)  # fmt: skip
        procs.python("plant", PROBE, "plant", "--ros-args", "-p", f"executor:={plant_exec}",
                     "-p", f"realtime_schedule:={schedule}", "-p", f"sensor_rate_hz:={RATE}",
                     "-p", prio)  # fmt: skip
        _run_for(procs, seconds)
        cpu = {n: cpu_seconds(procs.procs[n].pid) for n in ("plant", "controller")}
        procs.stop(["plant", "controller"])
        traces = [dict(np.load(procs.logs / f"{n}.npz")) for n in ("plant", "controller")]
        return match_loop(*traces) | {"cpu": cpu, "seconds": seconds}


def _run_for(procs: Any, seconds: float) -> None:
    end = time.monotonic() + seconds + 3.0  # + discovery
    while time.monotonic() < end:
        procs.alive()
        time.sleep(0.2)


def _row(name: str, r: dict[str, Any], base: dict[str, Any]) -> list[object]:
    cpu = sum(r["cpu"].values()) / (r["seconds"] + 3.0) * 100
    return [
        name, r["lat_p50_ms"], r["lat_p99_ms"], r["lat_max_ms"],
        r["lat_p50_ms"] / base["lat_p50_ms"], r["lat_p99_ms"] / base["lat_p99_ms"],
        f"{100 * r['no_fresh_fraction']:.3f} %", r["jitter_p99_ms"], r["jitter_max_ms"],
        f"{cpu:.0f} %",
    ]  # fmt: skip


HEADER = [
    "run (plant exec / schedule / controller exec / FIFO priority)",
    "p50 [ms]", "p99 [ms]", "max [ms]",
    "p50 / ping-pong", "p99 / ping-pong", "periods without fresh command", "jitter p99 [ms]",
    "jitter max [ms]", "CPU (2 procs)",
]  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="15 s loop (ping-pongs: 10 s)")
    parser.add_argument("--explore", action="store_true", help="every executor/schedule")
    parser.add_argument("--seconds", type=float, help="loop run length [s] (default 60)")
    args = parser.parse_args()
    loop_s = args.seconds or (15.0 if args.quick else 60.0)
    ping_s = min(loop_s, 10.0)
    logs = BENCH_DIR / "out" / "dds_loop"
    load0 = os.getloadavg()[0]
    base = ping_pong(DEFAULT[0], DEFAULT[1], ping_s, logs / "pingpong")
    fifo = ping_pong(DEFAULT[0], DEFAULT[1], ping_s, logs / "pingpong_fifo", DEFAULT[3])
    rows = [
        _row(f"bare ping-pong ({DEFAULT[0]} / {DEFAULT[1]}): **the baseline**", base, base),
        _row(f"bare ping-pong, SCHED_FIFO {DEFAULT[3]}", fifo, base),
    ]
    results = {}
    for config in EXPLORE if args.explore else [DEFAULT]:
        name = " / ".join(map(str, config))
        results[name] = loop(config, loop_s, logs / name.replace(" / ", "_"))
        rows.append(_row(f"loop {name}" + (" (default)" if config == DEFAULT else ""),
                         results[name], base))  # fmt: skip
    best = results[" / ".join(map(str, DEFAULT))]
    body = f"""
{table(HEADER, rows)}

Ratios are against the bare ping-pong at normal priority (the baseline); the default loop
against the ping-pong under the same SCHED_FIFO priority: p50 {_ratio(best, fifo, "p50")},
p99 {_ratio(best, fifo, "p99")}. Plant and controller nodes at {RATE:g} Hz, {loop_s:g} s per
loop run ({best["periods"]} periods of the default after the warm-up), ping-pongs {ping_s:g} s,
each run in a ROS domain of its own; latency = the plant publishes joint_states -> the plant
receives the voltage_command answering it (median publish -> controller sends:
{best["to_controller_p50_ms"]:.3f} ms); "without fresh command": that answer had not arrived
when the next period started; jitter = |tick interval - 1 ms|; CPU = both processes' CPU time
over the run. Load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (the
machine is shared); {machine()}.
Target (p50 and p99 within 1.3x of the ping-pong, < 0.5 % without fresh command):
**{"met" if _met(best, base) else "not met"}** against the baseline,
**{"met" if _met(best, fifo) else "not met"}** against the SCHED_FIFO ping-pong.
"""
    write_section("dds_loop", "Closed loop over DDS, real time, 1 kHz", body)
    return 0


def _ratio(r: dict[str, Any], base: dict[str, Any], q: str) -> str:
    return f"{r[f'lat_{q}_ms'] / base[f'lat_{q}_ms']:.2f}x"


def _met(r: dict[str, Any], base: dict[str, Any]) -> bool:
    return (
        r["lat_p50_ms"] <= 1.3 * base["lat_p50_ms"]
        and r["lat_p99_ms"] <= 1.3 * base["lat_p99_ms"]
        and r["no_fresh_fraction"] < 0.005
    )


if __name__ == "__main__":
    sys.exit(main())
