"""The topic contract: names, message types, QoS, and how plain values become messages.

This is the one place that knows the topics. The offline simulator writes its bag through it
(with rosbags' message classes), the ROS nodes publish through it (with rclpy's), and the
analysis reads through it; ``msg_docs/`` documents the same table. Message classes come from a
*kit*, so the builders below are identical for both back ends.
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from deva_ros.control.controller import STATE_FIELDS, ControllerState
from deva_ros.physics.plant import PlantState

NAMESPACE = "/deva"
DIAGNOSTICS_TOPIC = "/diagnostics"  # global: every node's diagnostic_msgs/DiagnosticArray
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
JOINT_NAME = "deva_output"  # the actuator's single prismatic joint (position = delta)

CONTROLLER_STATE_NAMES = STATE_FIELDS  # every ControllerState field but t and fault
PLANT_STATE_NAMES = (
    "delta", "delta_dot", "gamma1", "gamma2", "F_ve", "F_em", "F_int", "V1", "V2", "E1", "E2",
    "fault",
)  # fmt: skip


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile in plain terms (converted to rclpy's or rosbags' form at the edges)."""

    name: str
    reliable: bool
    transient_local: bool
    depth: int


SENSOR_QOS = QosSpec(
    "sensor", reliable=False, transient_local=False, depth=5
)  # rclpy's sensor data
# Depths are the publishers' history (what they keep for a lagging reliable reader, e.g. a
# recorder starved by the loop: 1 s of commands, 5 s of state at 1 kHz); readers choose their
# own (the plant keeps 10 commands, the controller acts on the newest measurement)
COMMAND_QOS = QosSpec("command", reliable=True, transient_local=False, depth=1000)
STATE_QOS = QosSpec("state", reliable=True, transient_local=False, depth=5000)
SETPOINT_QOS = QosSpec(
    "setpoint", reliable=True, transient_local=True, depth=1
)  # latched: late joiners


@dataclass(frozen=True)
class Topic:
    """One topic of the contract (name relative to the namespace)."""

    name: str
    msgtype: str
    qos: QosSpec
    summary: str


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("joint_states", "sensor_msgs/msg/JointState", SENSOR_QOS,
              "measured position delta [m] in position[0], name 'deva_output'"),
        Topic("load_cell", "geometry_msgs/msg/WrenchStamped", SENSOR_QOS,
              "measured interaction force F_int [N] in wrench.force.z"),
        Topic("voltage_command", "std_msgs/msg/Float64MultiArray", COMMAND_QOS,
              "HV supply commands data = [V1, V2] [V]"),
        Topic("reference", "trajectory_msgs/msg/JointTrajectory", SETPOINT_QOS,
              "desired delta_d [m], delta_d' [m/s], delta_d'' [m/s^2] (one point)"),
        Topic("impedance", "std_msgs/msg/Float64MultiArray", SETPOINT_QOS,
              "desired impedance data = [S_d [N/m], b [N s/m]]"),
        Topic("controller_state", "sensor_msgs/msg/JointState", STATE_QOS,
              "controller estimates and figures, named vector in position[]"),
        Topic("plant_state", "sensor_msgs/msg/JointState", STATE_QOS,
              "plant ground truth, named vector in position[]"),
        Topic("external_force", "geometry_msgs/msg/WrenchStamped", COMMAND_QOS,
              "force other nodes apply to the output [N] in wrench.force.z (part of F_int)"),
    )
}  # fmt: skip


# Flow control (not recorded): a reader that must not lose data (a recorder) publishes its node
# name in frame_id and in stamp either a negative time (ready: matched with the loop's
# publishers) or t_k, the last period whose plant_state and controller_state it has received;
# the plant waits for it before period 0 and, in lockstep, before running ahead of it
# (acknowledging_readers, lockstep_window)
READER_ACK_TOPIC = "reader_ack"
READER_ACK_TYPE = "std_msgs/msg/Header"
ACK_QOS = QosSpec("ack", reliable=True, transient_local=False, depth=100)


def full_name(topic: str, namespace: str = NAMESPACE) -> str:
    """``/deva/joint_states`` from ``joint_states``."""
    return f"{namespace.rstrip('/')}/{topic}"


class Kit(Protocol):
    """Supplies message classes by ROS type name (``sensor_msgs/msg/JointState``)."""

    def __call__(self, msgtype: str) -> Any: ...


@functools.cache
def message_class(msgtype: str) -> Any:
    """The class of ``pkg/msg/Name`` in the installed ROS Python packages (imported on first
    use, then cached: an import per message costs ~15 us)."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class RclpyKit:
    """Message classes of the installed ROS Python packages (for nodes)."""

    def __call__(self, msgtype: str) -> Any:
        return message_class(msgtype)


class RosbagsKit:
    """Message classes of a rosbags typestore (for bags, no ROS needed)."""

    def __init__(self, typestore: Any) -> None:
        self.typestore = typestore

    def __call__(self, msgtype: str) -> Any:
        return self.typestore.types[msgtype]


# --- builders: plain values -> messages -------------------------------------------------


def _sec_nanosec(t: float) -> tuple[int, int]:
    """A stamp of t [s], rounded to the ns (lockstep pairs messages by it)."""
    return divmod(round(t * 1e9), 1_000_000_000)


def _time(kit: Kit, t: float) -> Any:
    sec, nanosec = _sec_nanosec(t)
    return kit("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def set_stamp(msg: Any, t: float) -> None:
    """Stamp a reused message with t [s] as the builders do."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = _sec_nanosec(t)


def _header(kit: Kit, t: float, frame_id: str = "") -> Any:
    return kit("std_msgs/msg/Header")(stamp=_time(kit, t), frame_id=frame_id)


def _array(values: Sequence[float]) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


def named_vector(kit: Kit, t: float, names: Sequence[str], values: Sequence[float]) -> Any:
    """A JointState used as a stamped named vector: values in position[]."""
    return kit("sensor_msgs/msg/JointState")(
        header=_header(kit, t),
        name=list(names),
        position=_array(values),
        velocity=_array(()),
        effort=_array(()),
    )


def joint_states(kit: Kit, t: float, delta: float) -> Any:
    """Measured output position delta [m] at time t [s]."""
    return named_vector(kit, t, (JOINT_NAME,), (delta,))


def load_cell(kit: Kit, t: float, force: float) -> Any:
    """A force [N] along the actuator axis (force.z): load_cell and external_force."""
    vector = kit("geometry_msgs/msg/Vector3")
    wrench = kit("geometry_msgs/msg/Wrench")(
        force=vector(x=0.0, y=0.0, z=force), torque=vector(x=0.0, y=0.0, z=0.0)
    )
    return kit("geometry_msgs/msg/WrenchStamped")(header=_header(kit, t), wrench=wrench)


def float_array(kit: Kit, values: Sequence[float]) -> Any:
    """A Float64MultiArray with an empty layout."""
    layout = kit("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
    return kit("std_msgs/msg/Float64MultiArray")(layout=layout, data=_array(values))


def voltage_command(kit: Kit, v1: float, v2: float) -> Any:
    """HV supply commands [V1, V2] [V]."""
    return float_array(kit, (v1, v2))


def impedance(kit: Kit, S_d: float, b: float) -> Any:
    """Desired impedance [S_d, b] [N/m, N s/m]."""
    return float_array(kit, (S_d, b))


def reference(kit: Kit, t: float, delta: float, velocity: float, acceleration: float) -> Any:
    """A one-point trajectory: the reference sample to track now."""
    point = kit("trajectory_msgs/msg/JointTrajectoryPoint")(
        positions=_array((delta,)),
        velocities=_array((velocity,)),
        accelerations=_array((acceleration,)),
        effort=_array(()),
        time_from_start=kit("builtin_interfaces/msg/Duration")(sec=0, nanosec=0),
    )
    return kit("trajectory_msgs/msg/JointTrajectory")(
        header=_header(kit, t), joint_names=[JOINT_NAME], points=[point]
    )


def plant_state_values(s: PlantState) -> tuple[float, ...]:
    """Ground truth in the order of PLANT_STATE_NAMES (fault: 1.0 while a supply is tripped)."""
    return (
        s.delta, s.velocity, s.gamma[0], s.gamma[1], s.f_ve, s.f_em, s.f_int,
        s.voltage[0], s.voltage[1], s.field[0], s.field[1], float(bool(s.faults)),
    )  # fmt: skip


def plant_state(kit: Kit, s: PlantState, t: float | None = None) -> Any:
    """The plant's ground truth as a named vector, stamped t [s] (default: its own time)."""
    return named_vector(kit, s.t if t is None else t, PLANT_STATE_NAMES, plant_state_values(s))


def controller_state_values(s: ControllerState) -> tuple[float, ...]:
    """Controller report in the order of CONTROLLER_STATE_NAMES (infeasible: 1.0 / 0.0)."""
    return tuple(float(getattr(s, name)) for name in CONTROLLER_STATE_NAMES)


def controller_state(kit: Kit, s: ControllerState) -> Any:
    """The controller's report as a named vector."""
    return named_vector(kit, s.t, CONTROLLER_STATE_NAMES, controller_state_values(s))


# --- parsers: messages -> plain values --------------------------------------------------


def stamp_seconds(msg: Any) -> float:
    """Header stamp of a stamped message [s]."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def vector_values(msg: Any, names: Sequence[str]) -> dict[str, float]:
    """Values of a named vector (JointState) by name; missing names give NaN."""
    by_name = dict(zip(msg.name, msg.position, strict=False))
    return {n: float(by_name.get(n, math.nan)) for n in names}


def axial_force(msg: Any) -> float:
    """force.z [N] of a WrenchStamped (load_cell, external_force)."""
    return float(msg.wrench.force.z)


def voltages(msg: Any) -> tuple[float, ...]:
    """data of a voltage_command [V] (its length is checked by the receiver)."""
    return tuple(float(v) for v in msg.data)


def joint_position(msg: Any) -> float:
    """position of 'deva_output' in a joint_states message [m] (NaN when absent)."""
    return vector_values(msg, (JOINT_NAME,))[JOINT_NAME]


def trajectory_points(msg: Any, now: float) -> list[tuple[float, float, float, float]]:
    """(t, delta_d, delta_d', delta_d'') of each point of a JointTrajectory for 'deva_output';
    times are header.stamp + time_from_start (a zero stamp means ``now`` [s])."""
    try:
        column = list(msg.joint_names).index(JOINT_NAME) if len(msg.joint_names) else 0
    except ValueError as err:
        raise ValueError(f"reference: no joint named {JOINT_NAME!r}") from err
    start = stamp_seconds(msg) or now
    out = []
    for p in msg.points:
        if len(p.positions) <= column:
            raise ValueError("reference: a point has no position")

        def at(values: Sequence[float]) -> float:
            return float(values[column]) if len(values) > column else 0.0

        offset = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        out.append((start + offset, at(p.positions), at(p.velocities), at(p.accelerations)))
    if not out:
        raise ValueError("reference: the trajectory has no point")
    return out
