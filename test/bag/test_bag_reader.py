"""The columnar reader against the reference decoding (rosbags' AnyReader, every message
deserialised one by one): identical columns, stamps, log times and /diagnostics on bags from
sim, bags like bringup's and the recorder's (rclpy's bytes, log times after the stamps, split
files, zstd chunks, sqlite3), and bags with foreign topics and changed layouts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_samples import (
    assert_readers_decode_every_message,
    changed_layouts,
    recording,
    wire_bytes,
    write_messages,
)
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag import reader
from deva_ros.bag.writer import TYPESTORE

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


def test_sim_bag(sim_bag: Path) -> None:
    data = assert_same_as_reference(sim_bag)
    assert len(data.topics["plant_state"]["t"]) == 3000
    assert_readers_decode_every_message(sim_bag)


def _unzeroed_padding(msg: Any, msgtype: str) -> bytes:
    """The same bytes with padding not zeroed (rclpy.serialization leaves it uninitialised):
    the layout check refuses them, every message is deserialised one by one."""
    from rclpy.serialization import deserialize_message, serialize_message

    from deva_ros.contract import message_class

    clean = wire_bytes(msg, msgtype)
    as_rclpy = deserialize_message(clean, message_class(msgtype))
    return serialize_message(as_rclpy)[: len(clean)]


@pytest.mark.parametrize(
    "options",
    [{}, {"compression": "zstd"}, {"split_bytes": 300_000}, {"storage": "sqlite3"}],
    ids=["mcap", "zstd_chunks", "split_files", "sqlite3"],
)
def test_bringup_like_recording(tmp_path: Path, options: dict[str, Any]) -> None:
    """Log times after the stamps, another namespace, a foreign topic, lost messages; MCAP
    (plain, zstd, several files: the bulk path) and sqlite3 (AnyReader)."""
    bag = tmp_path / "run_bag"
    write_messages(bag, recording(seed=1), **options)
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
    write_messages(bag, recording(seed=2, serialize=_unzeroed_padding, n=400))
    data = assert_same_as_reference(bag)
    assert len(data.topics["controller_state"]["t"]) == 400


def test_changed_layouts_and_a_contract_name_of_another_type(tmp_path: Path) -> None:
    bag = tmp_path / "changing"
    write_messages(bag, changed_layouts())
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
