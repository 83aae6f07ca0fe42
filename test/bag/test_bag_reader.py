"""The columnar reader against the reference decoding (rosbags' AnyReader, every message
deserialised one by one): identical columns, stamps, log times and /diagnostics on bags from
sim, bags like bringup's and the recorder's (rclpy's bytes, log times after the stamps, split
files, zstd chunks, sqlite3), and bags with foreign topics and changed layouts."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_samples import (
    changed_layouts,
    mcap_decoded_count,
    recording,
    wire_bytes,
    write_messages,
)
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag import reader
from deva_ros.bag.writer import TYPESTORE

DIAG = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"]


Stored = tuple[dict[tuple[str, str], str], dict[tuple[str, str], list[tuple[int, bytes]]]]


@dataclass
class Reference:
    """The reference decoding of a bag: per namespace, per contract topic 't' and columns
    (sorted by t, stable) and log times in reading order, and the /diagnostics statuses;
    ``count``: every message of the bag, each deserialised by rosbags."""

    topics: dict[str, dict[str, dict[str, NDArray[np.float64]]]]
    logs: dict[str, dict[str, list[int]]]
    diagnostics: dict[str, list[tuple[float, int, str, str, str]]]
    count: int


def reference_read(path: Path, namespaces: Sequence[str] = ("/deva",)) -> Reference:
    """The bag read with rosbags' AnyReader (by the message definitions it holds) in one pass,
    every message deserialised one by one: the reference of ``namespaces``."""
    rows: dict[str, dict[str, list[tuple[float, ...]]]] = {ns: {} for ns in namespaces}
    logs: dict[str, dict[str, list[int]]] = {ns: {} for ns in namespaces}
    statuses = []
    count = 0
    with AnyReader([path], default_typestore=TYPESTORE) as bag:
        for conn, log_ns, raw in bag.messages():
            msg = bag.deserialize(raw, conn.msgtype)
            count += 1
            space, _, name = conn.topic.rpartition("/")
            if conn.topic == c.DIAGNOSTICS_TOPIC and conn.msgtype == c.DIAGNOSTICS_TYPE:
                t = c.message_time(msg, log_ns)
                statuses += [(t, s.level, s.name, s.message, s.hardware_id) for s in msg.status]
            elif space in rows and name in c.TOPICS and c.TOPICS[name].msgtype == conn.msgtype:
                rows[space].setdefault(name, []).append(
                    (c.message_time(msg, log_ns), *c.message_values(name, msg))
                )
                logs[space].setdefault(name, []).append(log_ns)
        several = len(reader.contract_namespaces(conn.topic for conn in bag.connections)) > 1
    topics: dict[str, dict[str, dict[str, NDArray[np.float64]]]] = {ns: {} for ns in namespaces}
    for ns, tables in rows.items():
        for name, table in tables.items():
            array = np.array(table).reshape(len(table), -1)
            array = array[np.argsort(array[:, 0], kind="stable")]
            topics[ns][name] = {"t": array[:, 0]} | {
                col: array[:, 1 + j] for j, col in enumerate(c.COLUMNS[name])
            }
    diagnostics = {  # several namespaces: a status belongs to the namespace of its node
        ns: [s for s in statuses if s[4] == ns or s[2].startswith(ns + "/")] if several
        else statuses
        for ns in namespaces
    }  # fmt: skip
    return Reference(topics, logs, diagnostics, count)


def stored(path: Path) -> Stored:
    """What AnyReader reads from a bag, not deserialised: per (topic, type) connection its
    message definition, and its messages' (log time, bytes) in reading order."""
    with AnyReader([path], default_typestore=TYPESTORE) as bag:
        definitions = {(conn.topic, conn.msgtype): conn.msgdef.data for conn in bag.connections}
        messages: dict[tuple[str, str], list[tuple[int, bytes]]] = {}
        for conn, log_ns, raw in bag.messages():
            messages.setdefault((conn.topic, conn.msgtype), []).append((log_ns, bytes(raw)))
    return definitions, messages


def assert_same_as_reference(
    path: Path, ref: Reference, namespace: str = "/deva"
) -> reader.BagData:
    """read_bag (bulk) equals the reference bit for bit; returns what read_bag gave."""
    data = reader.read_bag(path, namespace)
    topics, logs = ref.topics[namespace], ref.logs[namespace]
    assert set(data.topics) == set(topics)
    for name, series in topics.items():
        assert list(data.topics[name]) == list(series)
        for col, values in series.items():
            np.testing.assert_array_equal(data.topics[name][col], values, err_msg=f"{name} {col}")
        np.testing.assert_array_equal(data.log_ns[name], logs[name], err_msg=name)
    diagnostics = [(r.t, r.level, r.name, r.message, r.hardware_id) for r in data.diagnostics]
    assert diagnostics == ref.diagnostics[namespace]
    return data


@pytest.fixture(scope="module")
def sim_stored(sim_bag: Path) -> tuple[Stored, Reference]:
    """The sim bag's messages as AnyReader reads them, and its reference decoding."""
    return stored(sim_bag), reference_read(sim_bag)


def test_sim_bag(sim_bag: Path, sim_stored: tuple[Stored, Reference]) -> None:
    _, ref = sim_stored
    data = assert_same_as_reference(sim_bag, ref)
    assert len(data.topics["plant_state"]["t"]) == 3000
    assert mcap_decoded_count(sim_bag) == ref.count  # rosbags and mcap decode every message


def _unzeroed_padding(msg: Any, msgtype: str) -> bytes:
    """The same bytes with padding not zeroed (rclpy.serialization leaves it uninitialised):
    the layout check refuses them, every message is deserialised one by one."""
    from rclpy.serialization import deserialize_message, serialize_message

    from deva_ros.contract import message_class

    clean = wire_bytes(msg, msgtype)
    as_rclpy = deserialize_message(clean, message_class(msgtype))
    return serialize_message(as_rclpy)[: len(clean)]


PERIODS = 1500  # bringup-like: 2 chunks per MCAP file, 6 files split at 300 kB, 2 watchdogs


@pytest.fixture(scope="module")
def bringup(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[list[Any], Path, Stored, Reference]:
    """A bringup-like recording (seed 1, ``PERIODS``) written as a plain MCAP bag, what
    AnyReader reads of it, and that bag's reference decoding of /deva and /deva2: made once,
    read only."""
    messages = recording(seed=1, n=PERIODS)
    bag = tmp_path_factory.mktemp("bringup") / "run_bag"
    write_messages(bag, messages)
    return messages, bag, stored(bag), reference_read(bag, ("/deva", "/deva2"))


@pytest.mark.parametrize(
    "options",
    [{}, {"compression": "zstd"}, {"split_bytes": 300_000}, {"storage": "sqlite3"}],
    ids=["mcap", "zstd_chunks", "split_files", "sqlite3"],
)
def test_bringup_like_recording(
    tmp_path: Path, options: dict[str, Any], bringup: tuple[list[Any], Path, Stored, Reference]
) -> None:
    """Log times after the stamps, another namespace, a foreign topic, lost messages; MCAP
    (plain, zstd, several files: the bulk path) and sqlite3 (AnyReader). Every storage holds
    the same messages (the same definitions, log times and bytes, read by AnyReader), so the
    reference decoding (every message deserialised by rosbags) is the plain bag's (the
    fixture's bag: the "mcap" case reads it)."""
    messages, bag, plain, ref = bringup
    if options:
        bag = tmp_path / "run_bag"
        write_messages(bag, messages, **options)
        assert stored(bag) == plain
    if "split_bytes" in options:
        assert len(list(bag.glob("*.mcap"))) > 2
    data = assert_same_as_reference(bag, ref)
    assert len(data.topics["joint_states"]["t"]) == PERIODS - 10  # 10 periods lost
    assert data.other_topics == {"/deva2/joint_states": PERIODS, "/chatter": PERIODS // 100}
    watchdogs = [f"watchdog {k}" for k in range(0, PERIODS, 1000)]
    assert [r.message for r in data.diagnostics] == watchdogs
    assert_same_as_reference(bag, ref, "/deva2")
    if options.get("storage") != "sqlite3":  # rosbags and mcap decode every message
        assert mcap_decoded_count(bag) == ref.count == len(messages)


def test_padding_not_zeroed_is_decoded_one_by_one(tmp_path: Path) -> None:
    """Messages whose padding bytes vary: the same columns, through the per-message path."""
    pytest.importorskip("rclpy")
    bag = tmp_path / "padding_bag"
    write_messages(bag, recording(seed=2, serialize=_unzeroed_padding, n=400))
    data = assert_same_as_reference(bag, reference_read(bag))
    assert len(data.topics["controller_state"]["t"]) == 400


def test_changed_layouts_and_a_contract_name_of_another_type(tmp_path: Path) -> None:
    """2000 periods (the changes at eighths of it, q = 250: two chunks, changes inside and
    across them); every column against the reference decoding."""
    n = 2000
    q = n // 8
    bag = tmp_path / "changing"
    write_messages(bag, changed_layouts(n))
    ref = reference_read(bag)
    data = assert_same_as_reference(bag, ref)
    assert "load_cell" not in data.topics
    assert data.notes == [
        "/deva/load_cell: type std_msgs/msg/Float64MultiArray skipped (not the contract's)"
    ]
    plant = data.topics["plant_state"]
    reversed_k, lacking_k = 4 * q + 100, 6 * q + 10  # 2100, 3010 of 4000 periods
    assert plant["plant_delta"][reversed_k] == reversed_k  # plant_delta: k + 0
    assert plant["plant_fault"][lacking_k] == lacking_k + 11.0  # plant_fault: k + 11
    assert np.isnan(plant["plant_delta"][lacking_k])  # the names it lacked
    assert mcap_decoded_count(bag) == ref.count  # rosbags and mcap decode every message


def test_a_bare_mcap_file_reads_like_its_bag(
    sim_bag: Path, sim_stored: tuple[Stored, Reference]
) -> None:
    """The file holds what its bag holds (as AnyReader reads them): the bag's reference."""
    (file,) = sim_bag.glob("*.mcap")
    bag, ref = sim_stored
    assert stored(file) == bag
    assert_same_as_reference(file, ref)
