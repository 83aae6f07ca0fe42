"""The topic contract: names, message types, QoS, and how plain values become messages.

This is the one place that knows the topics. The offline simulator writes its bag through it
(with rosbags' message classes), the ROS nodes publish through it (with rclpy's), and the
analysis reads through it; ``msg_docs/`` documents the same table. Message classes come from a
*kit*, so the builders below are identical for both back ends.

Long because: it is the one place that knows the topics (names, types, QoS, builders, parsers,
byte layouts).
"""

from __future__ import annotations

import functools
import importlib
import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.state import STATE_FIELDS

if TYPE_CHECKING:
    from deva_ros.control.state import ControllerState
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
# own (the plant keeps 50 commands and acts on the newest, the controller keeps 50
# measurements and steps on each)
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
    seconds: float = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return seconds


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


TrajectoryPoint = tuple[float, Sequence[float], Sequence[float], Sequence[float]]
"""A point as it comes: time_from_start [s], positions, velocities, accelerations."""


def trajectory_points(msg: Any, now: float) -> list[tuple[float, float, float, float]]:
    """(t, delta_d, delta_d', delta_d'') of each point of a JointTrajectory for 'deva_output';
    times are header.stamp + time_from_start (a zero stamp means ``now`` [s])."""
    points = [(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9, p.positions,
               p.velocities, p.accelerations) for p in msg.points]  # fmt: skip
    return trajectory_samples(stamp_seconds(msg), list(msg.joint_names), points, now)


def trajectory_samples(
    stamp: float, joint_names: Sequence[str], points: Sequence[TrajectoryPoint], now: float
) -> list[tuple[float, float, float, float]]:
    """(t, delta_d, delta_d', delta_d'') of each point for 'deva_output' (the only joint when
    none is named); t = stamp + time_from_start, a zero stamp meaning ``now`` [s]."""
    try:
        column = list(joint_names).index(JOINT_NAME) if len(joint_names) else 0
    except ValueError as err:
        raise ValueError(f"reference: no joint named {JOINT_NAME!r}") from err
    start = stamp or now

    def at(values: Sequence[float]) -> float:
        return float(values[column]) if len(values) > column else 0.0

    out = []
    for offset, positions, velocities, accelerations in points:
        if len(positions) <= column:
            raise ValueError("reference: a point has no position")
        out.append((start + offset, at(positions), at(velocities), at(accelerations)))
    if not out:
        raise ValueError("reference: the trajectory has no point")
    return out


# --- columns: a run's values as CDR payloads at once, and back (bag I/O) -------------------
#
# Once its strings and array lengths are fixed, a message's float64 values and header stamp sit
# at fixed byte offsets of its CDR payload. A run's messages of one topic are then a template's
# bytes repeated with each row's stamp and values written at those offsets (and read back from
# them) with numpy, instead of one Python message object per period.

COLUMNS: dict[str, tuple[str, ...]] = {  # the values each topic carries, as named columns
    "joint_states": ("delta_measured",),
    "load_cell": ("force_measured",),
    "external_force": ("external_force",),
    "voltage_command": ("V1_command", "V2_command"),
    "impedance": ("S_d_command", "b_command"),
    "reference": ("delta_d", "delta_d_dot", "delta_d_ddot"),
    "controller_state": tuple(f"controller_{n}" for n in CONTROLLER_STATE_NAMES),
    "plant_state": tuple(f"plant_{n}" for n in PLANT_STATE_NAMES),
}


def message(kit: Kit, topic: str, t: float, values: Sequence[float]) -> Any:
    """The builders' message of ``topic`` stamped t [s] (unstamped types: no stamp) carrying
    ``values`` in COLUMNS[topic] order."""
    if topic == "joint_states":
        return joint_states(kit, t, values[0])
    if topic in ("load_cell", "external_force"):
        return load_cell(kit, t, values[0])
    if topic in ("voltage_command", "impedance"):
        return float_array(kit, values[:2])
    if topic == "reference":
        return reference(kit, t, values[0], values[1], values[2])
    if topic == "controller_state":
        return named_vector(kit, t, CONTROLLER_STATE_NAMES, values)
    if topic == "plant_state":
        return named_vector(kit, t, PLANT_STATE_NAMES, values)
    raise KeyError(topic)


def message_time(msg: Any, log_ns: int) -> float:
    """Header stamp [s] when the message has one, else the log time [s]."""
    return stamp_seconds(msg) if getattr(msg, "header", None) is not None else log_ns * 1e-9


def message_values(topic: str, msg: Any) -> tuple[float, ...]:
    """The COLUMNS[topic] values of any message of the topic's type (NaN where absent: a
    missing name or data entry; 0.0 for an empty velocity or acceleration of a reference)."""
    if topic == "joint_states":
        return (joint_position(msg),)
    if topic in ("load_cell", "external_force"):
        return (axial_force(msg),)
    if topic in ("voltage_command", "impedance"):
        return tuple([*map(float, msg.data), math.nan, math.nan][:2])
    if topic == "reference":
        if not msg.points:
            return (math.nan, math.nan, math.nan)
        p = msg.points[0]
        return tuple(
            float(v[0]) if len(v) else 0.0 for v in (p.positions, p.velocities, p.accelerations)
        )
    if topic == "controller_state":
        return tuple(vector_values(msg, CONTROLLER_STATE_NAMES).values())
    if topic == "plant_state":
        return tuple(vector_values(msg, PLANT_STATE_NAMES).values())
    raise KeyError(topic)


_SENTINEL = 2.0**900  # probe values (1 + k/2^20) * 2^900: finite, never in real data
_STAMP_PROBE = (0x2BADF00D, 0x1EE7C0DE)  # sec, nanosec


def _sentinels(n: int, first: int) -> NDArray[np.float64]:
    return (1.0 + np.arange(first, first + n) / 2.0**20) * _SENTINEL


Slot = int | float  # the sentinel index of a column, or the constant it takes (NaN, 0.0)
Probe = tuple[Any, list[Slot], list[int]]  # probe message, column slots, sentinels placed


def _probe_vector(msg: Any, names: Sequence[str]) -> Probe:
    """JointState as a named vector (the last entry of a name wins, as in vector_values)."""
    n = len(msg.position)
    where = {name: j for j, name in enumerate(msg.name) if j < n}
    slots: list[Slot] = [where.get(name, math.nan) for name in names]
    return replace(msg, position=_sentinels(n, 0)), slots, list(range(n))


def _probe(topic: str, msg: Any) -> Probe:
    """A copy of ``msg`` with sentinel floats, where each column of COLUMNS[topic] comes from,
    and which sentinels were placed."""
    if topic == "joint_states":
        return _probe_vector(msg, (JOINT_NAME,))
    if topic == "controller_state":
        return _probe_vector(msg, CONTROLLER_STATE_NAMES)
    if topic == "plant_state":
        return _probe_vector(msg, PLANT_STATE_NAMES)
    if topic in ("load_cell", "external_force"):  # force.z
        force = replace(msg.wrench.force, z=float(_sentinels(1, 0)[0]))
        return replace(msg, wrench=replace(msg.wrench, force=force)), [0], [0]
    if topic in ("voltage_command", "impedance"):  # data[0], data[1]
        n = len(msg.data)
        slots: list[Slot] = [k if k < n else math.nan for k in (0, 1)]
        return replace(msg, data=_sentinels(n, 0)), slots, list(range(n))
    if topic == "reference":  # points[0]: positions[0], velocities[0], accelerations[0]
        if not msg.points:
            return msg, [math.nan] * 3, []
        point, fields, slots = msg.points[0], {}, []
        placed: list[int] = []
        for k, name in enumerate(("positions", "velocities", "accelerations")):
            n = len(getattr(point, name))
            fields[name] = _sentinels(n, 64 * k)
            slots.append(64 * k if n else 0.0)
            placed += range(64 * k, 64 * k + n)
        points = [replace(point, **fields), *msg.points[1:]]
        return replace(msg, points=points), slots, placed
    raise KeyError(topic)


def _stamp_probe(msg: Any) -> tuple[Any, bytes | None]:
    """``msg`` with a sentinel header stamp, and that stamp's bytes (None: no header)."""
    header = getattr(msg, "header", None)
    if header is None:
        return msg, None
    sec, nanosec = _STAMP_PROBE
    stamp = replace(header.stamp, sec=sec, nanosec=nanosec)
    return replace(msg, header=replace(header, stamp=stamp)), struct.pack("<iI", sec, nanosec)


@dataclass(frozen=True)
class Layout:
    """Where the columns and the stamp sit in a topic's messages of one length [bytes]."""

    length: int
    spans: tuple[tuple[int, int], ...]  # byte ranges that must equal the template's
    template: bytes
    offsets: tuple[int | float, ...]  # byte offset of each float64 column, or its constant
    stamp: int | None  # offset of header.stamp (int32 sec, uint32 nanosec); None: log time


def _spans(length: int, variable: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """The byte ranges of [0, length) outside the 8-byte fields that start at ``variable``."""
    mask = np.ones(length + 2, dtype=np.int8)
    mask[0] = mask[-1] = 0
    for start in variable:
        mask[start + 1 : start + 9] = 0
    edges = np.flatnonzero(np.diff(mask))
    return tuple((int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True))


def _unique_offset(data: bytes, pattern: bytes) -> int | None:
    return data.index(pattern) if data.count(pattern) == 1 else None


Serialize = Callable[[Any, str], Any]  # (message, type name) -> CDR bytes (a typestore's)


def find_layout(topic: str, raw: bytes, msg: Any, serialize: Serialize) -> Layout | None:
    """The layout of ``raw`` (``msg`` deserialised), or None when the probe cannot place it."""
    probe, slots, placed = _probe(topic, msg)
    probe, stamp_bytes = _stamp_probe(probe)
    data = bytes(serialize(probe, TOPICS[topic].msgtype))
    if len(data) != len(raw):
        return None
    at = {k: _unique_offset(data, struct.pack("<d", _sentinels(1, k)[0])) for k in placed}
    stamp = None if stamp_bytes is None else _unique_offset(data, stamp_bytes)
    if None in at.values() or (stamp_bytes is not None and stamp is None):
        return None
    variable = [*at.values(), *([] if stamp is None else [stamp])]
    spans = _spans(len(raw), variable)  # type: ignore[arg-type]  # no None in it: returned above
    if any(raw[a:b] != data[a:b] for a, b in spans):
        return None  # the probe changed more than the floats: not understood
    offsets = tuple(slot if isinstance(slot, float) else at[slot] for slot in slots)
    return Layout(len(raw), spans, bytes(raw), offsets, stamp)  # type: ignore[arg-type]  # no None offset: returned above


def layout_of(topic: str, kit: Kit, serialize: Serialize) -> Layout:
    """The layout of the builders' messages of ``topic`` (:func:`message`)."""
    msg = message(kit, topic, 0.0, [0.0] * len(COLUMNS[topic]))
    layout = find_layout(topic, bytes(serialize(msg, TOPICS[topic].msgtype)), msg, serialize)
    assert layout is not None, topic  # the builders' messages always have one
    return layout


def stamps_ns(t: NDArray[np.float64]) -> NDArray[np.int64]:
    """Times t [s] in ns, rounded as the builders round a stamp (half to even)."""
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def encode(
    layout: Layout, t: NDArray[np.float64] | None, columns: Sequence[NDArray[np.float64]]
) -> NDArray[np.uint8]:
    """n messages as an (n, layout.length) byte array: the template with row k's stamp t[k]
    [s] (rounded to the ns, as :func:`set_stamp`) and column values written in; the same bytes
    as serialising each message. ``t`` is ignored for an unstamped layout."""
    n = len(columns[0]) if columns else (0 if t is None else len(t))
    rows = np.empty((n, layout.length), dtype=np.uint8)
    rows[:] = np.frombuffer(layout.template, dtype=np.uint8)
    if layout.stamp is not None:
        assert t is not None, "a stamped layout needs times"
        sec, nanosec = np.divmod(stamps_ns(t), 1_000_000_000)
        at = layout.stamp
        rows[:, at : at + 4] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
        rows[:, at + 4 : at + 8] = nanosec.astype("<u4").view(np.uint8).reshape(n, 4)
    if len(columns) != len(layout.offsets):
        raise ValueError(f"{len(layout.offsets)} columns expected, got {len(columns)}")
    for offset, values in zip(layout.offsets, columns, strict=True):
        if isinstance(offset, float):
            raise ValueError("a layout with constant columns cannot be encoded")
        column = np.ascontiguousarray(values, dtype="<f8")
        rows[:, offset : offset + 8] = column.view(np.uint8).reshape(n, 8)
    return rows


def decode(
    layout: Layout, rows: NDArray[np.uint8]
) -> tuple[NDArray[np.bool_], NDArray[np.float64] | None, NDArray[np.float64]]:
    """Messages of ``layout.length`` bytes, rows (n, length): which match the layout, their
    stamps [s] (None without a header) and their columns, shape (n, columns)."""
    n = len(rows)
    fixed = np.zeros(layout.length, dtype=np.uint8)  # 0xff where a byte must be the template's
    for a, b in layout.spans:
        fixed[a:b] = 0xFF
    differ = np.bitwise_xor(rows, np.frombuffer(layout.template, dtype=np.uint8))
    differ &= fixed
    ok = cast(NDArray[np.bool_], ~differ.any(axis=1))  # rows is 2-D: one bool per row
    values = np.empty((n, len(layout.offsets)))
    for j, offset in enumerate(layout.offsets):
        if isinstance(offset, float):
            values[:, j] = offset
        else:
            values[:, j] = _field(rows, offset, "<f8")
    if layout.stamp is None:
        return ok, None, values
    sec = _field(rows, layout.stamp, "<i4")
    nanosec = _field(rows, layout.stamp + 4, "<u4")
    return ok, sec + nanosec * 1e-9, values


def _field(rows: NDArray[np.uint8], offset: int, dtype: str) -> NDArray[Any]:
    """The scalar field at byte ``offset`` of each row, as a 1-D array of ``dtype``."""
    field = rows[:, offset : offset + np.dtype(dtype).itemsize]
    if field.strides[-1] != 1:
        field = np.ascontiguousarray(field)
    return field.view(dtype)[:, 0]


def columns_of(values: Mapping[str, NDArray[np.float64]], topic: str) -> list[NDArray[Any]]:
    """The COLUMNS[topic] arrays of a mapping of named columns (a run's, a bag's)."""
    return [values[name] for name in COLUMNS[topic]]
