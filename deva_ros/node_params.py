"""Each ROS node's parameters: the model's set plus how the node runs in ROS.

Time mode, lockstep, start gate, executor and real-time priority of the plant, controller and
reference nodes; the recorder's topics, storage, flushing and queue. ROS-free (dataclasses
only): ``config_files`` writes them as config/*.yaml, the nodes declare them as ROS parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from deva_ros.control.params import ControllerParams
from deva_ros.params import Validated, non_negative, param, positive
from deva_ros.physics.params import PlantParams

TIME_MODES = ("realtime", "lockstep")
EXECUTOR_KINDS = ("events", "single")


def realtime_priority_param(
    default: int = 10, when: str = "realtime mode (lockstep ignores it)"
) -> Any:
    """The ``realtime_priority`` parameter of the real-time nodes."""
    return param(
        default, "", f"{when}: SCHED_FIFO priority of the node's executor thread, its "
        "middleware threads one below (1-99; needs CAP_SYS_NICE or an rtprio limit, else a "
        "warning and normal scheduling); 0: normal scheduling", low=0, high=99,
    )  # fmt: skip


def start_gate_param() -> Any:
    """The ``start_gate`` parameter of the real-time nodes."""
    return param(
        False, "", "wait for start_subscribers matched readers of the node's topics before "
        "its first message, so that nothing is lost to DDS matching (bringup: on; a lockstep "
        "plant always waits)",
    )  # fmt: skip


def start_subscribers_param(readers: str) -> Any:
    """The ``start_subscribers`` parameter: how many readers the start gate waits for."""
    return param(1, "", f"readers the start gate waits for: {readers}", low=1, high=64)


def autostart_param() -> Any:
    """The ``autostart`` parameter of the managed (lifecycle) nodes."""
    return param(
        True, "", "configure and activate at start (a standalone node: ros2 run); false: "
        "start unconfigured and wait for a lifecycle manager (bringup, the launch file, "
        "ros2 lifecycle set)",
    )  # fmt: skip


def executor_param() -> Any:
    """The ``executor`` parameter of the nodes (see bench/RESULTS.md for the choice)."""
    return param(
        "events", "", "rclpy executor: events (rclpy.experimental.EventsExecutor, about a third "
        "of the CPU per message) or single (SingleThreadedExecutor)", choices=EXECUTOR_KINDS,
    )  # fmt: skip


@dataclass(frozen=True)
class PlantNodeParams(PlantParams):
    """The plant node: the plant model plus how it runs in ROS."""

    time_mode: str = param(
        "realtime", "", "realtime: wall-clock timer; lockstep: publish /clock, advance one "
        "period per controller answer", choices=TIME_MODES,
    )  # fmt: skip
    sensor_rate_hz: float = param(1000.0, "Hz", "measurement rate (the period in lockstep)",
                                  low=1.0, high=20000.0)  # fmt: skip
    lockstep_sync_inputs: bool = param(
        False, "", "lockstep: wait each period for external_force stamped with that period "
        "(set when a reference node plays the force profile)",
    )  # fmt: skip
    lockstep_timeout: float = positive(10.0, "s", "lockstep: complain after waiting this long")
    start_gate: bool = start_gate_param()
    start_subscribers: int = start_subscribers_param(
        "this many on joint_states and load_cell and one less on plant_state (all but the "
        "controller; bringup: 2, the controller and the recorder), and a voltage_command "
        "publisher, so that they read the plant's topics from period 0 on"
    )
    stop_after: float = non_negative(
        0.0, "s", "stop (exit 0) once the model time reaches this (bringup: the scenario's "
        "duration); 0: run until stopped",
    )  # fmt: skip
    acknowledging_readers: int = param(
        0, "", "readers that must not lose data (bringup: its recorder), acknowledging on "
        "reader_ack: period 0 waits for their ready message and, in lockstep, period k + 1 "
        "for their acknowledgement of period k + 1 - lockstep_window", low=0, high=16,
    )  # fmt: skip
    lockstep_window: int = param(
        50, "", "lockstep: periods the plant may run ahead of the acknowledging readers "
        "(below the lockstep history depth of 1000)", low=1, high=900,
    )  # fmt: skip
    realtime_schedule: str = param(
        "deadline", "", "realtime: deadline runs each period at absolute deadlines t0 + k T from "
        "the spin loop, and one overdue by 5 ms before an input message (a burst of messages "
        "cannot hold it back); timer uses an rclpy timer", choices=("deadline", "timer"),
    )  # fmt: skip
    autostart: bool = autostart_param()
    executor: str = executor_param()
    realtime_priority: int = realtime_priority_param()


@dataclass(frozen=True)
class ControllerNodeParams(ControllerParams):
    """The controller node: the controller plus how it runs in ROS."""

    time_mode: str = param(
        "realtime", "", "realtime: answer each measurement; lockstep: same, with sim time",
        choices=TIME_MODES,
    )  # fmt: skip
    lockstep_sync_setpoints: bool = param(
        False, "", "lockstep: wait each period for the reference stamped with that period and "
        "one impedance message (set when a reference node plays a scenario)",
    )  # fmt: skip
    stale_timeout: float = positive(
        0.05, "s", "no measurement for this long: 0 V and a report, held until one stamped "
        "within it",
    )  # fmt: skip
    enabled: bool = param(True, "", "start enabled (disabled commands 0 V)")
    supply_bandwidth_hz: float = positive(
        500.0, "Hz", "the HV supplies' first-order corner the stability check assumes (the "
        "plant's supply.bandwidth_hz; deva_ros.control.margins)",
    )  # fmt: skip
    allow_unstable: bool = param(
        False, "", "accept a start or run-time impedance the stability check predicts to "
        "diverge (refused otherwise: start fails, the change is refused with the reason)",
    )  # fmt: skip
    start_gate: bool = start_gate_param()
    start_subscribers: int = start_subscribers_param(
        "this many on voltage_command and one less on controller_state (all but the plant; "
        "bringup: 2, the plant and the recorder); the measurements are subscribed only then"
    )
    autostart: bool = autostart_param()
    executor: str = executor_param()
    realtime_priority: int = realtime_priority_param()


@dataclass(frozen=True)
class ReferenceNodeParams(Validated):
    """The reference node: plays a scenario's reference, impedance and force profiles."""

    scenario: str = param("fig8", "", "scenario name in config/scenarios or path to a YAML")
    time_mode: str = param(
        "realtime", "", "realtime: timer; lockstep: publish ahead of the /clock ticks",
        choices=TIME_MODES,
    )  # fmt: skip
    rate_hz: float = param(
        100.0, "Hz", "publish rate in realtime mode; lockstep: the control rate (the /clock "
        "grid)", low=1.0, high=20000.0,
    )  # fmt: skip
    play_external_force: bool = param(True, "", "publish the scenario's external force")
    start_gate: bool = start_gate_param()
    start_subscribers: int = start_subscribers_param(
        "this many on reference, impedance and external_force (bringup: 2, the controller or "
        "the plant, and the recorder); the scenario's time starts then"
    )
    lockstep_lookahead: int = param(
        50, "", "lockstep: publish the inputs of this many periods ahead of /clock (0: each "
        "period's on its tick; needs 1/rate_hz a whole number of ns)", low=0, high=500,
    )  # fmt: skip
    executor: str = executor_param()


# A model's parameter set -> its node's (which adds how the node runs)
NODE_PARAMS: dict[type[Any], type[Any]] = {
    PlantParams: PlantNodeParams,
    ControllerParams: ControllerNodeParams,
}

STORAGE_IDS = ("mcap", "sqlite3")


@dataclass(frozen=True)
class RecorderNodeParams(Validated):
    """The recorder node: which topics go into which bag, and how it is written."""

    output: str = param("", "", "bag folder to create; empty: deva_YYYYmmdd-HHMMSS here")
    overwrite: bool = param(False, "", "replace an existing bag of that name")
    namespaces: str = param(
        "", "", "comma-separated namespaces to record; empty: the node's own (/deva)"
    )  # fmt: skip
    topics: str = param(
        "", "", "comma-separated topics (relative: in each namespace); empty: every contract "
        "topic of each namespace",
    )  # fmt: skip
    diagnostics: bool = param(True, "", "also record /diagnostics")
    storage: str = param("mcap", "", "storage format", choices=STORAGE_IDS)
    compression: str = param(
        "none", "", "zstd: compressed MCAP chunks / sqlite3 messages", choices=("none", "zstd")
    )  # fmt: skip
    flush_period: float = param(
        0.25, "s", "write everything received to disk this often: at most this much (plus the "
        "queue) is lost if the recorder is killed", low=0.01, high=1.0,
    )  # fmt: skip
    split_size_mib: float = non_negative(0.0, "MiB", "start a new file at this size; 0: never")
    split_duration: float = non_negative(0.0, "s", "start a new file after this span; 0: never")
    queue_size: int = param(
        200000, "", "messages buffered between the subscriptions and the writer thread; when "
        "full, new messages are dropped and counted", low=100,
    )  # fmt: skip
    discovery_period: float = param(
        0.2, "s", "how often the graph is searched for publishers: of the topics not subscribed "
        "at start-up, and of contract topics with a QoS the contract cannot match", low=0.01,
        high=10.0,
    )  # fmt: skip
    max_message_bytes: int = param(
        8 * 2**20, "B", "larger messages are not recorded (counted per topic as refused), so a "
        "flood of huge messages cannot fill the disk or stall the other topics",
        low=1024, high=2**31 - 1,
    )  # fmt: skip
    queue_bytes: int = param(
        512 * 2**20, "B", "bytes buffered between the subscriptions and the writer thread; "
        "when full, new messages are dropped and counted", low=2**20, high=2**31 - 1,
    )  # fmt: skip
    acknowledge: bool = param(
        False, "", "publish reader_ack: ready once the loop's topics of the node's namespace "
        "have publishers matched, then the last period whose plant_state and controller_state "
        "were received (the plant's acknowledging_readers waits for it; bringup: on)",
    )  # fmt: skip
    realtime_priority: int = realtime_priority_param(
        5, "always (bringup: 5 below the loop's in real time, 0 in lockstep)"
    )
