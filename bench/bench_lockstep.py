"""Lockstep over DDS against the offline simulator, same run: control periods per wall second
for fig8 (plant, controller and reference nodes as processes, the parameter files bringup
writes), and the check that the run equals the offline one to 1e-9 m.

``python bench/bench_lockstep.py [--quick] [--seconds S]``: S s of fig8 (default 4, quick 1).
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from common import machine, table, write_section
from dds_probe import cpu_seconds
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from ros_procs import BENCH_DIR, Procs, ros_run
from sensor_msgs.msg import JointState

from deva_ros import contract as c
from deva_ros.cli.bringup import node_params
from deva_ros.config_files import to_yaml
from deva_ros.nodes.common import to_qos
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.closed_loop import run_closed_loop

DELTA = c.PLANT_STATE_NAMES.index("delta")


def offline(scenario: ClosedLoopScenario) -> tuple[float, dict[str, np.ndarray]]:
    """Wall time [s] of the offline closed loop and its columns."""
    t0 = time.perf_counter()
    columns = run_closed_loop(scenario).columns
    return time.perf_counter() - t0, columns


def over_ros(scenario: ClosedLoopScenario, logs: Path) -> dict[str, Any]:
    """Run the scenario in lockstep over DDS; wall time between the first and the last
    plant_state, and the plant's delta by stamp."""
    logs.mkdir(parents=True, exist_ok=True)
    scenario_file = logs / "scenario.yaml"
    scenario_file.write_text(to_yaml(scenario))
    files = {}
    for name, text in node_params(scenario, "lockstep").items():
        files[name] = logs / f"{name}.yaml"
        files[name].write_text(text, encoding="utf-8")
    periods = round(scenario.duration / scenario.controller.period)
    with ros_run(logs) as procs:
        return _observe(procs, files, scenario_file, periods, scenario.duration)


PROFILE = os.environ.get("DEVA_BENCH_PROFILE")  # set: the nodes run under cProfile


def _python(procs: Procs, name: str) -> list[str]:
    """The command prefix of a node: ``python -m`` (under cProfile with DEVA_BENCH_PROFILE)."""
    if PROFILE:
        return [sys.executable, "-m", "cProfile", "-o", str(procs.logs / f"{name}.prof"), "-m"]
    return [sys.executable, "-m"]


def _stamp_ns(raw: bytes) -> int:
    """The header stamp of a CDR JointState [ns] (after the 4-byte encapsulation header)."""
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def _observe(
    procs: Procs, files: dict[str, Path], scenario: Path, periods: int, duration: float
) -> dict:
    ctx = Context()
    domain = int(procs.env["ROS_DOMAIN_ID"])
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_observer", namespace=c.NAMESPACE, context=ctx)
    executor = EventsExecutor(context=ctx)
    executor.add_node(node)
    received: list[tuple[float, bytes]] = []
    qos = to_qos(c.STATE_QOS)
    node.create_subscription(
        JointState, "plant_state", lambda raw: received.append((time.monotonic(), raw)), qos,
        raw=True,
    )  # fmt: skip
    # as bringup's recorder: the plant starts once the controller and this one listen
    node.create_subscription(JointState, "joint_states", lambda raw: None, qos, raw=True)
    last_ns = round((periods - 1) * 1e9 / periods * duration)
    try:
        for name in ("plant", "controller", "reference"):
            extra = ["-p", f"scenario:={scenario}"] if name == "reference" else []
            args = ["--ros-args", "--params-file", str(files[name]), *extra]
            procs.start(name, [*_python(procs, name), f"deva_ros.nodes.{name}_node", *args])
        deadline = time.monotonic() + 60 + periods / 50
        while not received or _stamp_ns(received[-1][1]) < last_ns:
            executor.spin_once(timeout_sec=0.05)
            procs.alive()
            if time.monotonic() > deadline:
                raise TimeoutError(f"{len(received)} of {periods} periods")
            if len(received) == 1:
                cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.procs.items()}
        cpu = {n: cpu_seconds(p.pid) - cpu0[n] for n, p in procs.procs.items()}
    finally:
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    stamps, delta = [], []
    for _, raw in received:
        msg = deserialize_message(raw, JointState)
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        delta.append(msg.position[DELTA])
    wall = received[-1][0] - received[0][0]
    return {"wall": wall, "n": len(received), "stamps": stamps, "delta": delta, "cpu": cpu}


def max_error(ros: dict[str, Any], columns: dict[str, np.ndarray]) -> float:
    """The largest |delta over ROS - delta offline| over the periods received [m]."""
    live = dict(zip(ros["stamps"], ros["delta"], strict=True))
    wanted = np.round(columns["t"] * 1e9).astype(np.int64)
    diffs = [abs(live[int(ns)] - d) for ns, d in zip(wanted, columns["plant_delta"],
                                                      strict=True) if int(ns) in live]  # fmt: skip
    return max(diffs) if diffs else float("nan")


def flat_out(seconds: float, logs: Path) -> float:
    """Round trips per second of a bare back-to-back ping-pong (lockstep's QoS and messages:
    the bound of one plant <-> controller round trip per period)."""
    with ros_run(logs) as procs:
        probe = str(BENCH_DIR / "dds_probe.py")
        procs.python("pong", probe, "pong", "--executor", "events", "--reliable", "1")
        procs.python("ping", probe, "flat", "--executor", "events")
        end = time.monotonic() + seconds + 3.0
        while time.monotonic() < end:
            procs.alive()
            time.sleep(0.2)
        procs.stop(["ping", "pong"])
        return float(procs.result("ping")["round_trips_per_s"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 s of fig8")
    parser.add_argument("--seconds", type=float, help="simulated seconds of fig8 (default 4)")
    args = parser.parse_args()
    seconds = args.seconds or (1.0 if args.quick else 4.0)
    scenario = load_scenario("fig8", {"duration": seconds})
    assert isinstance(scenario, ClosedLoopScenario)
    load0 = os.getloadavg()[0]
    off_wall, columns = offline(scenario)
    ros = over_ros(scenario, BENCH_DIR / "out" / "lockstep")
    bound = flat_out(3.0 if args.quick else 6.0, BENCH_DIR / "out" / "lockstep_flat")
    err = max_error(ros, columns)
    rate = 1.0 / scenario.controller.period
    ros_pps = (ros["n"] - 1) / ros["wall"]
    off_pps = len(columns["t"]) / off_wall
    rows = [
        ["offline (run_closed_loop)", off_pps, off_pps / rate, 1.0, ""],
        ["lockstep over DDS", ros_pps, ros_pps / rate, ros_pps / off_pps, f"{err:.1e}"],
        ["bound: bare back-to-back ping-pong (round trips / s)", bound, bound / rate,
         bound / off_pps, ""],
    ]  # fmt: skip
    cpu = ", ".join(f"{n} {s / ros['wall'] * 100:.0f} %" for n, s in ros["cpu"].items())
    body = f"""
{table(["run", "periods / wall s", "x real time", "/ offline", "max delta error [m]"], rows)}

fig8, {seconds:g} s at {rate:g} Hz ({ros["n"]} periods), plant + controller + reference nodes
(lockstep, bringup's parameter files) and this process subscribing plant_state; the ROS rate
is over the wall time between the first and the last plant_state. CPU of the nodes over the
run: {cpu}. Load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end;
{machine()}. Target >= 5x real time: **{"met" if ros_pps >= 5 * rate else "not met"}**;
exactness (<= 1e-9 m): **{"kept" if err <= 1e-9 else "BROKEN"}**.
"""
    write_section("lockstep", "Lockstep over DDS against the offline simulator", body)
    return 0 if err <= 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
