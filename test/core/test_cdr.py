"""The contract's messages read off their serialised bytes (deva_ros.cdr) equal what rclpy
deserialises, for odd frame ids, names and lengths; anything beyond the contract's limits, or
truncated, or mangled, is a ShapeError (never another exception), without reading its body."""

from __future__ import annotations

import contextlib
import math
import struct
import tracemalloc

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from deva_ros import cdr
from deva_ros import contract as c

KIT = c.RclpyKit()
FRAMES = ["", "a", "ab", "abc", "abcd", "encoder-17", "ü" * 5]
TIMES = [0.0, 1e-3, 0.123456789, 1.7e9 + 0.0004999]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("t", TIMES)
def test_stamped_contract_messages_read_as_rclpy_deserialises_them(t: float, frame: str) -> None:
    joint = c.joint_states(KIT, t, -0.012345)
    joint.header.frame_id = frame
    data = serialize_message(joint)
    back = deserialize_message(data, JointState)
    assert cdr.joint_states(data) == (c.stamp_seconds(back), back.position[0])
    assert cdr.stamp_of(data) == c.stamp_seconds(back)
    for topic in ("load_cell", "external_force"):
        wrench = c.load_cell(KIT, t, 3.25)
        wrench.header.frame_id = frame
        data = serialize_message(wrench)
        back = deserialize_message(data, WrenchStamped)
        assert cdr.wrench_stamped(topic, data) == (c.stamp_seconds(back), 3.25)


@pytest.mark.parametrize(
    "names",
    [["deva_output"], ["other", "deva_output"], ["deva_output", "x" * 33, "yy"], ["q"], []],
)
def test_joint_states_position_of_the_output_by_name(names: list[str]) -> None:
    """The position of 'deva_output' by its name; a message without it is not ours."""
    msg = JointState(name=names, position=[0.5 * (i + 1) for i in range(len(names))],
                     velocity=[1.0] * 3, effort=[2.0])  # fmt: skip
    data = serialize_message(msg)
    if c.JOINT_NAME in names:
        assert cdr.joint_states(data).value == 0.5 * (names.index(c.JOINT_NAME) + 1)
    else:
        with pytest.raises(cdr.ForeignJointError, match=f"among {len(names)} names"):
            cdr.joint_states(data)


def test_joint_states_a_named_output_without_its_position_is_not_ours_and_nan_is_read() -> None:
    """'deva_output' named with no position (positions shorter than names) is refused; a NaN
    position is read as NaN (a measurement fault, the controller's to report)."""
    short = JointState(name=["x", c.JOINT_NAME], position=[1.0])
    with pytest.raises(cdr.ForeignJointError, match="2 names and 1 positions"):
        cdr.joint_states(serialize_message(short))
    assert math.isnan(cdr.joint_states(serialize_message(c.joint_states(KIT, 1.0, math.nan)))[1])


@pytest.mark.parametrize("n", range(0, 17))
def test_float_arrays_of_any_length_and_layout(n: int) -> None:
    msg = Float64MultiArray(data=[float(i) - 0.5 for i in range(n)])
    if n % 3 == 0:
        msg.layout.dim = [MultiArrayDimension(label="d" * n, size=n, stride=1)] * (n % 4 + 1)
        msg.layout.data_offset = n
    values = cdr.float_array("voltage_command", serialize_message(msg))
    assert values == tuple(deserialize_message(serialize_message(msg), Float64MultiArray).data)


def test_trajectories_read_as_the_contract_reads_the_deserialised_message() -> None:
    one = c.reference(KIT, 1.5, 0.002, 0.01, -0.1)
    many = JointTrajectory(joint_names=["other", c.JOINT_NAME], points=[
        JointTrajectoryPoint(positions=[9.0, 0.001 * k], velocities=[0.0, 0.1 * k],
                             time_from_start=Duration(sec=k // 3, nanosec=(k % 3) * 7))
        for k in range(cdr.MAX_POINTS)])  # fmt: skip
    for msg in (one, many):
        data = serialize_message(msg)
        stamp, names, points = cdr.trajectory(data)
        back = deserialize_message(data, JointTrajectory)
        assert c.trajectory_samples(stamp, names, points, 7.0) == c.trajectory_points(back, 7.0)


@pytest.mark.parametrize(
    ("topic", "msg", "words"),
    [
        ("voltage_command", Float64MultiArray(data=[1.0] * 1_000_000), "8000020 bytes"),
        ("voltage_command", Float64MultiArray(data=[1.0] * 17), "17 entries, at most 16"),
        ("joint_states", JointState(name=["j"] * 100_000), "bytes, at most 65536"),
        ("joint_states", JointState(name=["j"] * 65), "65 entries, at most 64"),
        (
            "joint_states",
            JointState(header=c.joint_states(KIT, 0.0, 0.0).header, name=["x" * 300]),
            "name length: 301",
        ),
        (
            "reference",
            JointTrajectory(points=[JointTrajectoryPoint()] * (cdr.MAX_POINTS + 1)),
            "points: 1001 entries",
        ),
    ],
)
def test_messages_beyond_the_limits_are_refused_with_a_bounded_reason(
    topic: str, msg: object, words: str
) -> None:
    data = serialize_message(msg)
    read = {"voltage_command": lambda d: cdr.float_array(topic, d), "joint_states":
            cdr.joint_states, "reference": cdr.trajectory}[topic]  # fmt: skip
    with pytest.raises(cdr.ShapeError, match=words) as err:
        read(data)
    assert len(str(err.value)) < 120


def test_a_claimed_huge_sequence_is_refused_before_anything_is_read() -> None:
    """A 64-byte message claiming 2^31 - 1 names: refused at its count (no allocation)."""
    data = bytearray(serialize_message(c.joint_states(KIT, 1.0, 0.0)))
    names_at = 4 + 8 + 4 + 4  # header: stamp (8), frame_id "" (length 1 + NUL, aligned 4)
    struct.pack_into("<I", data, names_at, 2**31 - 1)
    message = bytes(data)
    tracemalloc.start()
    try:
        with pytest.raises(cdr.ShapeError, match="2147483647 entries"):
            cdr.joint_states(message)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100_000, f"{peak} bytes allocated to refuse it"  # (2^31 names: > 60 GB)


def _samples() -> list[bytes]:
    return [serialize_message(m) for m in (
        c.joint_states(KIT, 12.5, 0.003), c.load_cell(KIT, 1.0, -0.5),
        c.voltage_command(KIT, 6700.0, 1.0), c.reference(KIT, 2.0, 0.004, 0.0, 0.0),
    )]  # fmt: skip


READERS = [cdr.joint_states, lambda d: cdr.wrench_stamped("load_cell", d),
           lambda d: cdr.float_array("voltage_command", d), cdr.trajectory]  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(which=st.integers(0, 3), cut=st.integers(0, 400), flips=st.lists(
    st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=6))  # fmt: skip
def test_mangled_or_truncated_bytes_are_refused_or_read_never_raising_otherwise(
    which: int, cut: int, flips: list[tuple[int, int]]
) -> None:
    data = bytearray(_samples()[which])
    for pos, value in flips:
        if pos < len(data):
            data[pos] = value
    data = data[: max(len(data) - cut, 0)] if cut < len(data) else data[:cut]
    for read in READERS:
        with contextlib.suppress(cdr.ShapeError):
            read(bytes(data))
