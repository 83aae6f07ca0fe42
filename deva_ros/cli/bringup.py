"""``bringup``: run a scenario over ROS: plant, controller and reference as separate processes,
recorded into a bag, stopped cleanly after the scenario (or on Ctrl-C).

``bringup --scenario fig8 --mode realtime|lockstep --out DIR [--ns /deva] [--set key=value]``
writes DIR/NAME_bag (the contract topics, as ``sim`` writes them), DIR/NAME.csv, DIR/NAME.png
and DIR/params/*.yaml (the parameter files the nodes were started with, from the scenario).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.experimental import EventsExecutor

from deva_ros.contract import NAMESPACE
from deva_ros.errors import BagError, DevaError
from deva_ros.nodes.common import spin_once
from deva_ros.nodes.recording import ContractRecorder
from deva_ros.params import (
    ControllerNodeParams,
    PlantNodeParams,
    parse_override,
    to_ros_yaml,
    to_yaml,
)
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_path

NODES = ("plant", "controller", "reference")
STOP_GRACE = 5.0  # s a node gets to exit after SIGINT before it is killed


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bringup",
        description="Run a closed-loop scenario over ROS 2 (plant, controller, reference as "
        "separate processes) and record it into a bag in --out.",
    )
    parser.add_argument("--scenario", default="fig8", help="scenario name or YAML path")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--ns", default=NAMESPACE, help="namespace of the nodes and topics")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario value by dotted key, as for sim",
    )  # fmt: skip
    return parser


def node_params(scenario: ClosedLoopScenario, mode: str) -> dict[str, str]:
    """ROS params-file texts for plant, controller and reference from the scenario."""
    lockstep = mode == "lockstep"
    plant = PlantNodeParams(
        **vars(scenario.plant),
        time_mode=mode,
        sensor_rate_hz=scenario.controller.control_rate_hz,
        lockstep_sync_inputs=lockstep,
        lockstep_subscribers=2,  # the controller and bringup's recorder
    )
    controller = ControllerNodeParams(
        **vars(scenario.controller), time_mode=mode, lockstep_sync_setpoints=lockstep
    )
    header = "Written by bringup from the scenario; see config/ for the documented defaults.\n"
    texts = {
        "plant": to_ros_yaml(plant, "plant", header),
        "controller": to_ros_yaml(controller, "controller", header),
    }
    texts["reference"] = (
        f"/**/reference:\n  ros__parameters:\n    time_mode: {mode}\n"
        f"    rate_hz: {scenario.controller.control_rate_hz!r}\n"
    )
    if lockstep:  # sim time from the plant's /clock
        for name in ("controller", "reference"):
            texts[name] += "    use_sim_time: true\n"
    return texts


def _spawn(name: str, params: Path, ns: str, extra: Sequence[str], log: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"deva_ros.nodes.{name}_node", "--ros-args",
           "--params-file", str(params), "-r", f"__ns:={ns}", *extra]  # fmt: skip
    stream = log.open("w", encoding="utf-8")
    return subprocess.Popen(cmd, stdout=stream, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE
    for proc in procs.values():
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run(args: argparse.Namespace) -> str:
    """Run the scenario; return a report of where everything is."""
    from deva_ros.bag.writer import ContractBagWriter

    scenario = load_scenario(args.scenario, dict(map(parse_override, args.overrides)))
    if not isinstance(scenario, ClosedLoopScenario):
        raise DevaError(f"scenario {args.scenario!r}: bringup runs closed-loop scenarios only")
    name = scenario_path(args.scenario).stem
    out: Path = args.out
    bag_path = out / f"{name}_bag"
    if bag_path.exists():
        raise BagError(f"{bag_path}: already exists; remove it or choose another --out")
    (out / "params").mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    files = {}
    for node, text in node_params(scenario, args.mode).items():
        files[node] = out / "params" / f"{node}.yaml"
        files[node].write_text(text, encoding="utf-8")
    played = out / "params" / "scenario.yaml"  # the scenario with the --set overrides applied
    played.write_text(to_yaml(scenario), "utf-8")
    extra = {"reference": ["-p", f"scenario:={played.resolve()}"]}
    lockstep = args.mode == "lockstep"
    period = scenario.controller.period
    rclpy.init(args=["bringup", "--ros-args", "-p", f"use_sim_time:={str(lockstep).lower()}"])
    procs: dict[str, subprocess.Popen] = {}
    executor = EventsExecutor()  # ~1/3 of the CPU per message of SingleThreadedExecutor
    try:
        with ContractBagWriter(bag_path, namespace=args.ns) as bag:
            recorder = ContractRecorder(bag, namespace=args.ns, reliable=lockstep)
            executor.add_node(recorder)
            for node in ("controller", "reference", "plant"):  # the plant (clock) last
                procs[node] = _spawn(
                    node, files[node], args.ns, extra.get(node, []), out / "logs" / f"{node}.log"
                )
            _wait(executor, recorder, procs, scenario.duration - 0.5 * period, lockstep)
            _stop(procs)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:  # drain what is still in flight
                spin_once(executor, 0.05)
            recorder.destroy_node()
    finally:
        _stop(procs)
        executor.shutdown()
        rclpy.try_shutdown()
    return _finish(bag_path, out, name, scenario, recorder.counts)


def _wait(
    executor: Executor,
    recorder: ContractRecorder,
    procs: dict[str, subprocess.Popen],
    duration: float,
    lockstep: bool,
) -> None:
    """Record until the plant's time reaches the scenario's end (or a node dies)."""
    start = None
    checked = time.monotonic()
    while True:
        spin_once(executor, 0.01)
        if time.monotonic() - checked < 0.05:
            continue
        checked = time.monotonic()
        if not rclpy.ok():
            raise KeyboardInterrupt
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise DevaError(f"{name} exited with status {proc.returncode} (see its log)")
        now = recorder.get_clock().now().nanoseconds * 1e-9
        if recorder.counts["plant_state"] and start is None:
            start = 0.0 if lockstep else now
        if start is not None and now - start >= duration:
            return


def _finish(bag_path: Path, out: Path, name: str, scenario: ClosedLoopScenario,
            counts: dict[str, int]) -> str:  # fmt: skip
    import numpy as np

    from deva_ros.bag.reader import aligned_columns, read_topics
    from deva_ros.plotting import plot_closed_loop
    from deva_ros.sim.closed_loop import ideal_response
    from deva_ros.sim.output import write_columns_csv

    columns = aligned_columns(read_topics(bag_path))
    write_columns_csv(columns, out / f"{name}.csv")
    needed = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command", "plant_F_int")
    complete = len(columns["t"]) > 2 and all(
        n in columns and np.isfinite(columns[n]).all() for n in needed
    )
    ideal = ideal_response(columns, mass=scenario.controller.mass) if complete else None
    plot_closed_loop(columns, out / f"{name}.png", scenario.description + " (over ROS)", ideal)
    recorded = ", ".join(f"{k} {v}" for k, v in counts.items())
    return f"recorded: {recorded}\nwrote {bag_path}, {out / name}.csv, {out / name}.png"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bringup``."""
    args = _parser().parse_args(argv)
    try:
        print(run(args))
    except (DevaError, OSError) as err:
        print(f"bringup: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException, RCLError):
        print("bringup: interrupted; the nodes were stopped", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
