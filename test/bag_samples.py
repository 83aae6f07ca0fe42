"""Bags for the reader and analysis tests: what bringup's recorder writes (the nodes' bytes,
logged after their stamps), a recording whose layouts change on the way, and the check that
rosbags and the mcap library both decode every message of a bag."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import KIT, TYPESTORE, BagWriter, rosbags_qos

DIAG = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"]


def assert_readers_decode_every_message(path: Path) -> int:
    """rosbags and the mcap library both read and decode every message; their count."""
    with AnyReader([path], default_typestore=TYPESTORE) as bag:
        count = 0
        for conn, _, raw in bag.messages():
            bag.deserialize(raw, conn.msgtype)
            count += 1
    assert mcap_decoded_count(path) == count
    return count


def mcap_decoded_count(path: Path) -> int:
    """How many messages the mcap library (mcap-ros2-support, by the schemas in the files)
    decodes from a bag's .mcap files (or one .mcap file), each to a message.

    The library reads every message record and its schema from each file; decoding is a pure
    function of (schema, encoding, bytes), so a triple already decoded in this process (the
    same recording in another storage) is not decoded again: the count is the same."""
    decoded = 0
    for file in sorted(path.glob("*.mcap")) if path.is_dir() else [path]:
        with file.open("rb") as stream:
            reader = make_reader(stream)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                assert schema is not None
                key = (schema.name, schema.encoding, schema.data, channel.message_encoding)
                if (key, message.data) not in _MCAP_DECODED:
                    decoder = _MCAP_DECODERS.get(key)
                    if decoder is None:
                        decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
                        assert decoder is not None, f"{file}: no decoder for {schema.name}"
                        _MCAP_DECODERS[key] = decoder
                    assert decoder(message.data) is not None
                    _MCAP_DECODED.add((key, message.data))
                decoded += 1
    return decoded


_MCAP_DECODERS: dict[tuple[str, str, bytes, str], Any] = {}  # mcap-ros2's, per schema
_MCAP_DECODED: set[tuple[tuple[str, str, bytes, str], bytes]] = set()  # (schema, bytes) decoded


def wire_bytes(msg: Any, msgtype: str) -> bytes:
    """The CDR bytes a node publishes (what the recorder receives raw): rosbags' bytes, the
    same as rclpy's on the wire (a bringup bag's messages re-serialise to their own bytes)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def recording(seed: int, serialize: Any = wire_bytes, n: int = 3000) -> list[Any]:
    """What bringup's recorder writes: the nodes' messages, logged by the recorder's clock a
    random delay after their stamps (so out of stamp order across topics), a 1 Hz
    /diagnostics, joint_states missing a few periods; plus a topic of another namespace and
    a foreign one."""
    rng = np.random.default_rng(seed)
    kit = KIT
    out = []
    last: dict[str, int] = {}  # a topic's messages arrive in order (one publisher each)
    for k in range(n):
        t = 1.7e9 + 0.001 * k
        ns = round(t * 1e9)

        def add(topic: str, msgtype: str, msg: Any, late: float = 2e-3) -> None:
            log = ns + int(rng.uniform(5e4, late * 1e9))  # noqa: B023 (called at once)
            log = last[topic] = max(log, last.get(topic, 0) + 1)
            out.append((topic, msgtype, log, serialize(msg, msgtype)))

        if not 1000 <= k < 1010:
            add(
                "/deva/joint_states",
                "sensor_msgs/msg/JointState",
                c.joint_states(kit, t, 1e-5 * k),
            )
        add("/deva/load_cell", "geometry_msgs/msg/WrenchStamped", c.load_cell(kit, t, 0.05))
        add(
            "/deva/voltage_command",
            "std_msgs/msg/Float64MultiArray",
            c.voltage_command(kit, 4000.0 + k, 3000.0 - k),
        )
        values = [float(k + i) for i in range(12)]
        add(
            "/deva/plant_state",
            "sensor_msgs/msg/JointState",
            c.named_vector(kit, t, c.PLANT_STATE_NAMES, values),
        )
        add(
            "/deva/controller_state",
            "sensor_msgs/msg/JointState",
            c.named_vector(kit, t, c.CONTROLLER_STATE_NAMES, [float(-k)] * 15),
        )
        add("/deva2/joint_states", "sensor_msgs/msg/JointState", c.joint_states(kit, t, 9.0))
        if k % 100 == 0:
            add(
                "/deva/reference",
                "trajectory_msgs/msg/JointTrajectory",
                c.reference(kit, t, 1e-3 * (k // 1000), 0.0, 0.0),
            )
            add("/deva/impedance", "std_msgs/msg/Float64MultiArray", c.impedance(kit, 50.0, 10.0))
            text = kit("std_msgs/msg/String")(data="x" * (k % 7))
            add("/chatter", "std_msgs/msg/String", text)
        if k % 1000 == 0:
            status = DIAG(level=1, name="/deva/plant: supply1", message=f"watchdog {k}",
                          hardware_id="/deva", values=[])  # fmt: skip
            header = c.named_vector(kit, t, (), ()).header
            diag = kit("diagnostic_msgs/msg/DiagnosticArray")(header=header, status=[status])
            add("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", diag)
    out.sort(key=lambda m: m[2])
    return out  # fmt: skip


def write_messages(
    path: Path, messages: list[tuple[str, str, int, bytes]], **options: Any
) -> None:
    """A bag of (topic, msgtype, log time [ns], CDR bytes) messages (BagWriter ``options``)."""
    with BagWriter(path, **options) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, log_ns, raw in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE,
                    offered_qos_profiles=[rosbags_qos(c.STATE_QOS)],
                )  # fmt: skip
            writer.write(conns[topic], log_ns, raw)


def changed_layouts(n: int = 4000) -> list[tuple[str, str, int, bytes]]:
    """A recording of ``n`` periods whose messages change shape on the way (at eighths of
    it: 1000, 1500, ... of 4000): frame ids, another name order, missing and extra entries,
    a second reference point, a longer impedance; and a contract topic recorded with
    another type."""
    out = []
    serialize = TYPESTORE.serialize_cdr
    q = n // 8  # the changes' unit [periods]
    for k in range(n):
        t = 0.001 * k
        ns = round(t * 1e9)
        js = c.joint_states(KIT, t, 1e-5 * k)
        if k >= 3 * q:
            js.header.frame_id = "encoder"
        if 5 * q <= k < 5 * q + q // 5:
            js.name, js.position = ["other", c.JOINT_NAME], np.array([7.0, 2e-5 * k])
        names, values = list(c.PLANT_STATE_NAMES), [float(k + i) for i in range(12)]
        if k >= 4 * q:
            names, values = names[::-1], values[::-1]
        if 6 * q <= k < 6 * q + q // 10:
            names, values = names[:-2], values[:-2]
        ref = c.reference(KIT, t, 1e-3, 0.0, 0.0)
        if k >= 7 * q:
            ref.points = [*ref.points, *ref.points]
        imp = c.float_array(KIT, [50.0, 10.0, 1.0] if k >= 2 * q else [50.0, 10.0])
        wrong = c.float_array(KIT, [float(k)])
        for topic, msgtype, msg in (
            ("/deva/joint_states", "sensor_msgs/msg/JointState", js),
            ("/deva/plant_state", "sensor_msgs/msg/JointState",
             c.named_vector(KIT, t, names, values)),
            ("/deva/reference", "trajectory_msgs/msg/JointTrajectory", ref),
            ("/deva/impedance", "std_msgs/msg/Float64MultiArray", imp),
            ("/deva/load_cell", "std_msgs/msg/Float64MultiArray", wrong),
        ):  # fmt: skip
            out.append((topic, msgtype, ns, bytes(serialize(msg, msgtype))))
    return out
