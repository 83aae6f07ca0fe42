"""``bringup``: run a closed-loop scenario over ROS: recorder, controller, reference and plant as
separate processes, the recorder node writing the bag; the plant stops at the scenario's end,
then the others in order; then what the run lost, end to end.

``bringup --scenario fig8 --mode realtime|lockstep --out DIR [--ns /deva] [--set key=value]
[--strict]`` writes DIR/NAME_bag (the contract topics, as ``sim`` writes them), DIR/NAME.csv,
DIR/NAME.png, DIR/params/*.yaml (the parameter files the nodes were started with) and
DIR/logs/*.log, and prints per topic what was published, recorded and lost, with a WARNING line
for each loss (and its cause) or an overload; ``--strict`` makes any of them exit 1.

Plant and controller are managed (lifecycle) nodes started unconfigured (autostart false);
bringup steps them through their transitions as a lifecycle manager does: configure the
plant, then the controller, activate the plant, then the controller (deva_ros.nodes.
lifecycle_client); a node that goes through error processing during the run ends it (exit 1).
Nothing is lost to DDS matching: every node's start gate waits for its readers (the recorder
among them) and the plant's period 0 for the recorder's ready message; in lockstep the plant
also waits for the recorder's acknowledgements (reader_ack). Besides that client (its DDS
teardown bounded as the nodes' are), bringup starts, watches and stops processes
(deva_ros.processes: each in a session of its own, ended with bringup: PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deva_ros.cli import frame
from deva_ros.config_files import to_ros_yaml, to_yaml
from deva_ros.contract import NAMESPACE
from deva_ros.errors import BagError, DevaError, ProcessError
from deva_ros.node_params import ControllerNodeParams, PlantNodeParams, RecorderNodeParams
from deva_ros.processes import Processes, node_command, node_env

if TYPE_CHECKING:  # (imported where used: rclpy and the kernels take ~1 s, not for --help)
    from deva_ros.nodes.lifecycle_client import LifecycleClient
    from deva_ros.scenarios import ClosedLoopScenario

START_ORDER = ("recorder", "controller", "reference", "plant")  # the plant (the clock) last
MANAGED = ("plant", "controller")  # lifecycle nodes: bringup configures and activates them
STOP_ORDER = (("plant",), ("reference", "controller"), ("recorder",))  # the recorder last
STOP_GRACE = 60.0  # s a node gets to exit after SIGINT, then killed: above its own bounded
# teardown (a recorder writing a backlog and closing its bag: 40 s, then 5 s per DDS step)
READERS = 2  # each loop topic's readers: the node at the other end and the recorder
PRIORITY = 10  # SCHED_FIFO of plant and controller (the recorder: RECORDER_BELOW lower)
RECORDER_BELOW = 5
START_ALLOWANCE = 60.0  # s for the processes to start and match (a loaded machine)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bringup",
        description="Run a closed-loop scenario over ROS 2 (recorder, controller, reference, "
        "plant as separate processes) and record it into a bag in --out.",
    )
    parser.add_argument("--scenario", default="fig8", help="scenario name or YAML path")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--ns", default=NAMESPACE, help="namespace of the nodes and topics")
    frame.add_set(parser, "override a scenario value by dotted key, as for sim")
    parser.add_argument(
        "--priority", type=int, default=PRIORITY, choices=range(0, 100), metavar="0-99",
        help="realtime: SCHED_FIFO priority of plant and controller, the recorder 5 below "
        f"(default {PRIORITY}; 0: normal scheduling; without the privilege: normal, warned)",
    )  # fmt: skip
    parser.add_argument(
        "--strict", action="store_true",
        help="exit 1 if any message was lost or more than 1 %% of the periods were missed",
    )  # fmt: skip
    return parser


def node_params(
    scenario: ClosedLoopScenario, mode: str, bag: Path | None = None, priority: int = PRIORITY
) -> dict[str, str]:
    """ROS params-file texts for the nodes from the scenario. With ``bag`` (bringup): a
    recorder writing it is among the readers every start gate waits for, the plant waits for
    its acknowledgements and stops at the scenario's end, plant and controller start
    unconfigured (bringup steps them through their transitions). Without: plant, controller
    and reference alone, configuring and activating themselves (the caller stops them)."""
    lockstep = mode == "lockstep"
    readers = READERS if bag is not None else 1
    gate: dict[str, Any] = {
        "start_gate": True,
        "start_subscribers": readers,
        "autostart": bag is None,
    }
    plant = PlantNodeParams(
        **vars(scenario.plant),
        time_mode=mode,
        sensor_rate_hz=scenario.controller.control_rate_hz,
        lockstep_sync_inputs=lockstep,
        stop_after=scenario.duration if bag is not None else 0.0,
        acknowledging_readers=1 if bag is not None else 0,
        realtime_priority=priority,
        **gate,
    )
    controller = ControllerNodeParams(
        **vars(scenario.controller), time_mode=mode, lockstep_sync_setpoints=lockstep,
        realtime_priority=priority, supply_bandwidth_hz=scenario.plant.supply.bandwidth_hz,
        **gate,
    )  # fmt: skip
    header = "Written by bringup from the scenario; see config/ for the documented defaults.\n"
    texts = {
        "plant": to_ros_yaml(plant, "plant", header),
        "controller": to_ros_yaml(controller, "controller", header),
    }
    if bag is not None:
        below = max(priority - RECORDER_BELOW, 1) if priority and not lockstep else 0
        recorder = RecorderNodeParams(output=str(bag), acknowledge=True, realtime_priority=below)
        texts["recorder"] = to_ros_yaml(recorder, "recorder", header)
    texts["reference"] = (
        f"/**/reference:\n  ros__parameters:\n    time_mode: {mode}\n"
        f"    rate_hz: {scenario.controller.control_rate_hz!r}\n"
        f"    start_gate: true\n    start_subscribers: {readers}\n"
    )
    if lockstep:  # sim time from the plant's /clock
        for name in ("controller", "reference", "recorder"):
            if name in texts:
                texts[name] += "    use_sim_time: true\n"
    return texts


def _stop(nodes: Processes, groups: Sequence[Sequence[str]] = STOP_ORDER) -> None:
    """SIGINT to each group of nodes in turn (their process groups), waiting for the group;
    SIGKILL after STOP_GRACE."""

    def killed(name: str) -> None:
        print(f"bringup: {name} did not exit within {STOP_GRACE:g} s: killed", file=sys.stderr)

    nodes.stop_in_order(groups, grace=STOP_GRACE, on_kill=killed)


def _check_processes(nodes: Processes) -> bool:
    """Whether the plant has exited 0 (the scenario's end); any other exit is an error."""
    for name, status in nodes.exited().items():
        if name == "plant" and status == 0:
            return True
        raise ProcessError(f"{name} exited with status {status} (see {nodes.log_paths(name)[0]})")
    return False


def _wait_for_plant(nodes: Processes, limit: float, client: LifecycleClient) -> None:
    """Until the plant exits at the scenario's end; any node exiting first, or going through
    error processing (its transition_event), is an error."""
    deadline = time.monotonic() + limit
    while not _check_processes(nodes):
        if client.errors():
            raise ProcessError(f"error processing: {'; '.join(client.errors())} "
                               f"(see {nodes.logs}/*.log)")  # fmt: skip
        if time.monotonic() > deadline:
            raise ProcessError(f"the plant did not reach the scenario's end within {limit:g} s "
                            f"(see {nodes.logs}/*.log)")  # fmt: skip
        client.spin(0.1)


@dataclass(frozen=True)
class Args:
    """The command line of ``bringup``."""

    scenario: str
    mode: str
    out: Path
    ns: str
    overrides: list[str]
    priority: int
    strict: bool


def run(args: Args) -> int:
    """Run the scenario, print the report; the exit status."""
    from deva_ros.nodes.lifecycle_client import LifecycleClient
    from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_path

    scenario = load_scenario(args.scenario, frame.overrides(args.overrides))
    if not isinstance(scenario, ClosedLoopScenario):
        raise DevaError(f"scenario {args.scenario!r}: bringup runs closed-loop scenarios only")
    name = scenario_path(args.scenario).stem
    out: Path = args.out
    bag_path = out / f"{name}_bag"
    if bag_path.exists():
        raise BagError(f"{bag_path}: already exists; remove it or choose another --out")
    (out / "params").mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # (the client's, too)
    nodes = Processes(logs, node_env(localhost=False), joined=True)  # logs/NAME.log
    files = {}
    for node, text in node_params(scenario, args.mode, bag_path.resolve(), args.priority).items():
        files[node] = out / "params" / f"{node}.yaml"
        files[node].write_text(text, encoding="utf-8")
    played = out / "params" / "scenario.yaml"  # the scenario with the --set overrides applied
    played.write_text(to_yaml(scenario), "utf-8")
    extra = {"reference": ["-p", f"scenario:={played.resolve()}"]}
    interrupted = False
    client = None
    try:
        for node in START_ORDER:
            ros_args = ["--params-file", str(files[node]), "-r", f"__ns:={args.ns}"]
            nodes.start(node, node_command(node, *ros_args, *extra.get(node, [])))
        client = LifecycleClient("bringup", args.ns, MANAGED)
        try:
            client.bring_up(time.monotonic() + START_ALLOWANCE,
                            lambda: _check_processes(nodes),
                            lambda line: print(f"bringup: {line}", file=sys.stderr))  # fmt: skip
        except ProcessError as err:  # (a refused configure: the reason is in the node's log)
            raise ProcessError(f"{err} (see {logs}/*.log)") from None
        _wait_for_plant(nodes, START_ALLOWANCE + 3.0 * scenario.duration, client)
    except KeyboardInterrupt:
        interrupted = True
        print("bringup: interrupted; stopping the nodes", file=sys.stderr)
    finally:  # the client first, while the nodes it talks to are alive (teardown.py)
        try:
            if client is not None:
                client.close(130 if interrupted else 1)
        finally:
            _stop(nodes)
    if not bag_path.exists():
        raise ProcessError(f"the recorder wrote no bag (see {logs}/recorder.log)")
    status = _report(bag_path, out, name, scenario, args.ns, args.strict)
    return 130 if interrupted else status


def _report(bag_path: Path, out: Path, name: str, scenario: ClosedLoopScenario, ns: str,
            strict: bool) -> int:  # fmt: skip
    """The CSV, the figure, what was recorded and lost; 1 if strict and anything was."""
    import numpy as np

    from deva_ros.analysis.findings import findings, findings_text
    from deva_ros.analysis.losses import loss_report
    from deva_ros.bag.reader import aligned_columns, read_topics
    from deva_ros.plotting import plot_closed_loop
    from deva_ros.sim.closed_loop import ideal_response
    from deva_ros.sim.output import write_columns_csv

    columns = aligned_columns(read_topics(bag_path, ns))
    write_columns_csv(columns, out / f"{name}.csv")
    needed = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command", "plant_F_int")
    complete = len(columns["t"]) > 2 and all(
        n in columns and np.isfinite(columns[n]).all() for n in needed
    )
    ideal = ideal_response(columns, mass=scenario.controller.mass) if complete else None
    plot_closed_loop(columns, out / f"{name}.png", scenario.description + " (over ROS)", ideal)
    losses = loss_report(bag_path, ns)
    print(losses.table())
    p = scenario.controller
    print(findings_text(findings(columns, d=p.films.d, v_max=p.v_max, mass=p.mass)))
    for line in losses.findings:
        print(f"WARNING: {line}", file=sys.stderr)
    print(f"wrote {bag_path}, {out / name}.csv, {out / name}.png")
    return 1 if strict and losses.findings else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``bringup``."""
    errors = ((ProcessError, frame.Exit.FAILED), *frame.USAGE_ERRORS)
    return frame.main(_parser(), Args, run, argv, errors=lambda: errors,
                      interrupted="bringup: interrupted")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
