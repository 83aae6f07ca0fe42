"""The columnar reader against the reference decoding (rosbags' AnyReader, every message
deserialised one by one): identical columns, stamps, log times and /diagnostics on bags from
sim, bags like bringup's and the recorder's (rclpy's bytes, log times after the stamps, split
files, zstd chunks, sqlite3), and bags with foreign topics and changed layouts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag import reader
from deva_ros.bag.writer import KIT, TYPESTORE, BagWriter, rosbags_qos

DIAG = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"]


def reference_read(path: Path, namespace: str = "/deva") -> dict[str, Any]:
    """Per contract topic: 't' and columns (sorted by t, stable), log times in reading order;
    and the /diagnostics statuses: decoded message by message with rosbags."""
    rows: dict[str, list[tuple[float, ...]]] = {}
    logs: dict[str, list[int]] = {}
    statuses = []
    with AnyReader([path], default_typestore=TYPESTORE) as bag:
        for conn, log_ns, raw in bag.messages():
            space, _, name = conn.topic.rpartition("/")
            if conn.topic == c.DIAGNOSTICS_TOPIC and conn.msgtype == c.DIAGNOSTICS_TYPE:
                msg = bag.deserialize(raw, conn.msgtype)
                t = c.message_time(msg, log_ns)
                statuses += [(t, s.level, s.name, s.message, s.hardware_id) for s in msg.status]
            elif (
                space == namespace and name in c.TOPICS and c.TOPICS[name].msgtype == conn.msgtype
            ):
                msg = bag.deserialize(raw, conn.msgtype)
                rows.setdefault(name, []).append(
                    (c.message_time(msg, log_ns), *c.message_values(name, msg))
                )
                logs.setdefault(name, []).append(log_ns)
        several = len(reader.contract_namespaces(conn.topic for conn in bag.connections)) > 1
    if several:  # a status belongs to the namespace of its node
        statuses = [s for s in statuses if s[4] == namespace or s[2].startswith(namespace + "/")]
    topics = {}
    for name, table in rows.items():
        array = np.array(table).reshape(len(table), -1)
        array = array[np.argsort(array[:, 0], kind="stable")]
        topics[name] = {"t": array[:, 0]} | {
            col: array[:, 1 + j] for j, col in enumerate(c.COLUMNS[name])
        }
    return {"topics": topics, "logs": logs, "diagnostics": statuses}


def assert_same_as_reference(path: Path, namespace: str = "/deva") -> reader.BagData:
    """read_bag (bulk) equals the reference bit for bit; returns what read_bag gave."""
    data = reader.read_bag(path, namespace)
    ref = reference_read(path, namespace)
    assert set(data.topics) == set(ref["topics"])
    for name, series in ref["topics"].items():
        assert list(data.topics[name]) == list(series)
        for col, values in series.items():
            np.testing.assert_array_equal(data.topics[name][col], values, err_msg=f"{name} {col}")
        np.testing.assert_array_equal(data.log_ns[name], ref["logs"][name], err_msg=name)
    diagnostics = [(r.t, r.level, r.name, r.message, r.hardware_id) for r in data.diagnostics]
    assert diagnostics == ref["diagnostics"]
    return data


def assert_readers_decode_every_message(path: Path) -> int:
    """rosbags and the mcap library both read and decode every message; their count."""
    with AnyReader([path], default_typestore=TYPESTORE) as bag:
        count = 0
        for conn, _, raw in bag.messages():
            bag.deserialize(raw, conn.msgtype)
            count += 1
    decoded = 0
    for file in sorted(path.glob("*.mcap")) if path.is_dir() else [path]:
        with file.open("rb") as stream:
            for item in make_reader(stream, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages():  # fmt: skip
                assert item.decoded_message is not None
                decoded += 1
    assert decoded == count
    return count


def test_sim_bag(sim_bag: Path) -> None:
    data = assert_same_as_reference(sim_bag)
    assert len(data.topics["plant_state"]["t"]) == 3000
    assert_readers_decode_every_message(sim_bag)


def _wire_bytes(msg: Any, msgtype: str) -> bytes:
    """The CDR bytes a node publishes (what the recorder receives raw): rosbags' bytes, the
    same as rclpy's on the wire (a bringup bag's messages re-serialise to their own bytes)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def _unzeroed_padding(msg: Any, msgtype: str) -> bytes:
    """The same bytes with padding not zeroed (rclpy.serialization leaves it uninitialised):
    the layout check refuses them, every message is deserialised one by one."""
    from rclpy.serialization import deserialize_message, serialize_message

    from deva_ros.contract import message_class

    clean = _wire_bytes(msg, msgtype)
    as_rclpy = deserialize_message(clean, message_class(msgtype))
    return serialize_message(as_rclpy)[: len(clean)]


def _recording(seed: int, serialize: Any = _wire_bytes, n: int = 3000) -> list[Any]:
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


def _write(path: Path, messages: list[tuple[str, str, int, bytes]], **options: Any) -> None:
    with BagWriter(path, **options) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, log_ns, raw in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE,
                    offered_qos_profiles=[rosbags_qos(c.STATE_QOS)],
                )  # fmt: skip
            writer.write(conns[topic], log_ns, raw)


@pytest.mark.parametrize(
    "options",
    [{}, {"compression": "zstd"}, {"split_bytes": 300_000}, {"storage": "sqlite3"}],
    ids=["mcap", "zstd_chunks", "split_files", "sqlite3"],
)
def test_bringup_like_recording(tmp_path: Path, options: dict[str, Any]) -> None:
    """Log times after the stamps, another namespace, a foreign topic, lost messages; MCAP
    (plain, zstd, several files: the bulk path) and sqlite3 (AnyReader)."""
    bag = tmp_path / "run_bag"
    _write(bag, _recording(seed=1), **options)
    if "split_bytes" in options:
        assert len(list(bag.glob("*.mcap"))) > 2
    data = assert_same_as_reference(bag)
    assert len(data.topics["joint_states"]["t"]) == 2990
    assert data.other_topics == {"/deva2/joint_states": 3000, "/chatter": 30}
    assert [r.message for r in data.diagnostics] == [f"watchdog {k}" for k in (0, 1000, 2000)]
    assert_same_as_reference(bag, "/deva2")
    if options.get("storage") != "sqlite3":
        assert_readers_decode_every_message(bag)


def test_padding_not_zeroed_is_decoded_one_by_one(tmp_path: Path) -> None:
    """Messages whose padding bytes vary: the same columns, through the per-message path."""
    pytest.importorskip("rclpy")
    bag = tmp_path / "padding_bag"
    _write(bag, _recording(seed=2, serialize=_unzeroed_padding, n=400))
    data = assert_same_as_reference(bag)
    assert len(data.topics["controller_state"]["t"]) == 400


def _changed_layouts() -> list[tuple[str, str, int, bytes]]:
    """A recording whose messages change shape on the way: frame ids, another name order,
    missing and extra entries, a second reference point, a longer impedance; and a contract
    topic recorded with another type."""
    out = []
    serialize = TYPESTORE.serialize_cdr
    for k in range(4000):
        t = 0.001 * k
        ns = round(t * 1e9)
        js = c.joint_states(KIT, t, 1e-5 * k)
        if k >= 1500:
            js.header.frame_id = "encoder"
        if 2500 <= k < 2600:
            js.name, js.position = ["other", c.JOINT_NAME], np.array([7.0, 2e-5 * k])
        names, values = list(c.PLANT_STATE_NAMES), [float(k + i) for i in range(12)]
        if k >= 2000:
            names, values = names[::-1], values[::-1]
        if 3000 <= k < 3050:
            names, values = names[:-2], values[:-2]
        ref = c.reference(KIT, t, 1e-3, 0.0, 0.0)
        if k >= 3500:
            ref.points = [*ref.points, *ref.points]
        imp = c.float_array(KIT, [50.0, 10.0, 1.0] if k >= 1000 else [50.0, 10.0])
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


def test_changed_layouts_and_a_contract_name_of_another_type(tmp_path: Path) -> None:
    bag = tmp_path / "changing"
    _write(bag, _changed_layouts())
    data = assert_same_as_reference(bag)
    assert "load_cell" not in data.topics
    assert data.notes == [
        "/deva/load_cell: type std_msgs/msg/Float64MultiArray skipped (not the contract's)"
    ]
    plant = data.topics["plant_state"]
    assert plant["plant_delta"][2100] == 2100.0 and plant["plant_fault"][3010] == 3021.0
    assert np.isnan(plant["plant_delta"][3010])  # the names it lacked
    assert_readers_decode_every_message(bag)


def test_a_bare_mcap_file_reads_like_its_bag(sim_bag: Path) -> None:
    (file,) = sim_bag.glob("*.mcap")
    assert_same_as_reference(file)
