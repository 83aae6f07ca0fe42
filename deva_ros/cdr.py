"""The contract's messages on the wire: their serialised (CDR) bytes checked against the
contract's shape and read without building a message object.

A subscriber that takes commands or measurements gets the raw bytes (rclpy raw
subscriptions) and calls ``read(topic, data)``: the size and every sequence length are checked
at their offsets before anything is decoded, so an oversized or malformed message (a 1 000 000
element voltage_command, a 100 000-name joint_states) costs O(1) and is refused with a
bounded reason (``ShapeError``), never deserialised into Python lists. Contract-shaped messages are
read into plain values (about 1 us instead of ~30 us for rclpy's deserialize_message).

Layout (ROS 2 / XCDR1, little endian): a 4-byte encapsulation header, then the fields, each
aligned to its size relative to the end of that header; strings are a uint32 length (with the
trailing NUL) and the bytes; sequences a uint32 count and the elements. Bytes after the last
field are ignored (rmw's serialiser may leave some: its buffer is sized by an estimate); the
size limit of each topic bounds them.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from deva_ros.contract import JOINT_NAME, TrajectoryPoint

CDR_LE = b"\x00\x01"  # encapsulation kind: plain CDR, little endian
MAX_STRING = 256  # bytes of a name or frame_id
MAX_NAMES = 64  # entries of a JointState's name / position / velocity / effort
MAX_DIMS = 4  # MultiArrayLayout dimensions
MAX_POINTS = 1000  # points of a reference trajectory
MAX_VALUES = {"voltage_command": 16, "impedance": 16}  # Float64MultiArray data lengths
MAX_VALUES_PER_POINT = 16  # entries of a reference point's positions (... effort) each
MAX_BYTES = {  # a contract message larger than this is not one (the recorder refuses it too)
    "joint_states": 64 * 1024, "load_cell": 4096, "external_force": 4096,
    "voltage_command": 4096, "impedance": 4096, "reference": 256 * 1024,
    "plant_state": 64 * 1024, "controller_state": 64 * 1024,
}  # fmt: skip

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_WRENCH = struct.Struct("<6d")


class ShapeError(ValueError):
    """A message that is not of the contract's shape; the text is short and bounded."""


class Stamped(NamedTuple):
    """A stamped scalar read off the wire: time [s] and value (delta [m] or force z [N])."""

    t: float
    value: float


class _Cursor:
    """Bounds-checked little-endian reading of one CDR payload."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[:2] != CDR_LE:
            raise ShapeError(f"not little-endian CDR ({len(data)} bytes)")
        self.data = data
        self.pos = 4

    def _take(self, size: int, align: int) -> int:
        pos = self.pos + (-(self.pos - 4) % align)
        if pos + size > len(self.data):
            raise ShapeError(f"truncated at byte {pos} of {len(self.data)}")
        self.pos = pos + size
        return pos

    def count(self, limit: int, what: str) -> int:
        n = _U32.unpack_from(self.data, self._take(4, 4))[0]
        if n > limit:
            raise ShapeError(f"{what}: {n} entries, at most {limit}")
        return n

    def skip_string(self, what: str) -> None:
        n = self.count(MAX_STRING, f"{what} length")
        self._take(n, 1)

    def string(self, what: str) -> str:
        n = self.count(MAX_STRING, f"{what} length")
        start = self._take(n, 1)
        return self.data[start : start + max(n - 1, 0)].decode("utf-8", errors="replace")

    def stamp(self) -> float:
        sec, nanosec = _STAMP.unpack_from(self.data, self._take(8, 4))
        return sec + nanosec * 1e-9

    def doubles(self, limit: int, what: str) -> tuple[float, ...]:
        n = self.count(limit, what)
        if n == 0:
            return ()
        start = self._take(8 * n, 8)
        return struct.unpack_from(f"<{n}d", self.data, start)

    def skip_doubles(self, limit: int, what: str) -> None:
        n = self.count(limit, what)
        if n:
            self._take(8 * n, 8)

    def header(self) -> float:
        t = self.stamp()
        self.skip_string("frame_id")
        return t


def _check_size(topic: str, data: bytes) -> None:
    limit = MAX_BYTES[topic]
    if len(data) > limit:
        raise ShapeError(f"{len(data)} bytes, at most {limit}")


class ForeignJointError(ShapeError):
    """A well-formed JointState without a position for 'deva_output' (another joint's, or
    empty): not a measurement of this actuator (the controller refuses it as a value)."""


def joint_states(data: bytes) -> Stamped:
    """(stamp, position of 'deva_output') of a sensor_msgs/JointState. A NaN position is read
    as it is (the controller reports it as a measurement fault); a message without a position
    for that joint raises ForeignJointError."""
    _check_size("joint_states", data)
    cur = _Cursor(data)
    t = cur.header()
    names = [cur.string("name") for _ in range(cur.count(MAX_NAMES, "name"))]
    position = cur.doubles(MAX_NAMES, "position")
    cur.skip_doubles(MAX_NAMES, "velocity")
    cur.skip_doubles(MAX_NAMES, "effort")
    try:
        return Stamped(t, position[names.index(JOINT_NAME)])
    except (ValueError, IndexError):
        raise ForeignJointError(
            f"no position for a joint named '{JOINT_NAME}' among "
            f"{len(names)} names and {len(position)} positions"
        ) from None


def wrench_stamped(topic: str, data: bytes) -> Stamped:
    """(stamp, force.z) of a geometry_msgs/WrenchStamped (load_cell, external_force)."""
    _check_size(topic, data)
    cur = _Cursor(data)
    t = cur.header()
    values = _WRENCH.unpack_from(data, cur._take(48, 8))
    return Stamped(t, values[2])


def float_array(topic: str, data: bytes) -> tuple[float, ...]:
    """data of a std_msgs/Float64MultiArray (voltage_command, impedance); the layout (at
    most MAX_DIMS dimensions) is checked and ignored."""
    _check_size(topic, data)
    cur = _Cursor(data)
    for _ in range(cur.count(MAX_DIMS, "layout.dim")):
        cur.skip_string("dim.label")
        cur._take(8, 4)  # size, stride
    cur._take(4, 4)  # data_offset
    values = cur.doubles(MAX_VALUES[topic], "data")
    return values


def trajectory(data: bytes) -> tuple[float, list[str], list[TrajectoryPoint]]:
    """(stamp, joint_names, points) of a trajectory_msgs/JointTrajectory (reference), each
    point (time_from_start [s], positions, velocities, accelerations), within the limits."""
    _check_size("reference", data)
    cur = _Cursor(data)
    t = cur.header()
    names = [cur.string("joint name") for _ in range(cur.count(MAX_NAMES, "joint_names"))]
    points: list[TrajectoryPoint] = []
    for _ in range(cur.count(MAX_POINTS, "points")):
        positions = cur.doubles(MAX_VALUES_PER_POINT, "positions")
        velocities = cur.doubles(MAX_VALUES_PER_POINT, "velocities")
        accelerations = cur.doubles(MAX_VALUES_PER_POINT, "accelerations")
        cur.skip_doubles(MAX_VALUES_PER_POINT, "effort")
        points.append((cur.stamp(), positions, velocities, accelerations))  # time_from_start
    return t, names, points


def stamp_of(data: bytes) -> float:
    """The header stamp [s] of a stamped contract message (first field: JointState,
    WrenchStamped, JointTrajectory), read at its fixed offset."""
    return _Cursor(data).stamp()


def describe_values(values: tuple[float, ...] | list[float], first: int = 4) -> str:
    """A bounded description of a sequence: its length and its first few values."""
    head = ", ".join(f"{v:.6g}" for v in values[:first])
    more = f", ... ({len(values)} values)" if len(values) > first else ""
    return f"[{head}{more}]"
