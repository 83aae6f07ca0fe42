"""Bulk bag writing (bag/records.py, ContractBagWriter.write_periods) against rosbags' own
per-message path: the same calls made both ways must give byte-identical files, which rosbags'
AnyReader and the ``mcap`` library then read message by message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import KIT, TYPESTORE, BagWriter, ContractBagWriter, contract_layout

SIM_ORDER = ("joint_states", "load_cell", "reference", "impedance", "voltage_command",
             "controller_state", "plant_state", "external_force")  # fmt: skip


def _columns(n: int, seed: int = 0) -> dict[str, NDArray[np.float64]]:
    """Random values for every contract column (NaN and -0.0 among them)."""
    rng = np.random.default_rng(seed)
    out = {name: rng.standard_normal(n) for names in c.COLUMNS.values() for name in names}
    out["plant_delta"][:3] = (np.nan, -0.0, np.inf)[:n]
    return out


def _files(bag: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(bag.iterdir())}


def _per_message(path: Path, t: NDArray[np.float64], columns: dict[str, NDArray[np.float64]],
                 topics: tuple[str, ...]) -> None:  # fmt: skip
    """The library path: each message built by the contract and serialised by rosbags."""
    with ContractBagWriter(path) as bag:
        for k in range(len(t)):
            tk = float(t[k])
            for name in topics:
                values = [float(v[k]) for v in c.columns_of(columns, name)]
                bag.write(name, tk, c.message(KIT, name, tk, values))


@pytest.mark.parametrize("n", [1, 5, 3500])
def test_write_periods_equals_writing_message_by_message(tmp_path: Path, n: int) -> None:
    """A run's eight topics, one message per period (3500 periods: four 1 MiB chunks, one
    closed every ~854 periods: the first block of 3000 closes three, the second starts inside
    the fourth and closes it, the last one is left pending for close()): the .mcap and
    metadata.yaml are byte-identical."""
    t = np.arange(n) * 1e-3 + 0.0005  # stamps on ns ties: rounded alike
    columns = _columns(n)
    _per_message(tmp_path / "slow" / "bag", t, columns, SIM_ORDER)
    with ContractBagWriter(tmp_path / "fast" / "bag") as bag:
        bag.write_periods(t, columns, SIM_ORDER, block=3000)  # blocks straddle the chunks
    fast = _files(tmp_path / "fast" / "bag")
    assert list(fast) == ["bag_0.mcap", "metadata.yaml"]
    assert fast == _files(tmp_path / "slow" / "bag")


def _entries(writer: BagWriter, n: int, first: int) -> list:
    """Two topics of other lengths at their own log times, as a recorder-like block."""
    conns = {name: writer.connections[i] for i, name in enumerate(("voltage_command", "plant"))}
    rng = np.random.default_rng(first)
    volts = c.encode(contract_layout("voltage_command"), None, [rng.random(n), rng.random(n)])
    plant = c.encode(contract_layout("plant_state"), (first + np.arange(n)) * 1e-3,
                     list(rng.random((12, n))))  # fmt: skip
    logs = (first + np.arange(n, dtype=np.int64)) * 1_000_000
    return [(conns["voltage_command"], logs + 7, volts), (conns["plant"], logs, plant)]


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_write_rows_between_single_writes(tmp_path: Path, compression: str) -> None:
    """Single writes, then blocks of rows (other lengths, log times out of row order), then
    single writes again, compressed or not: the same bytes as writing each message."""
    bags = {}
    for how in ("slow", "fast"):
        path = tmp_path / how / "bag"
        with BagWriter(path, compression=compression) as writer:
            for name, topic in (("voltage_command", "/a/cmd"), ("plant", "/b/state")):
                spec = c.TOPICS["plant_state" if name == "plant" else name]
                writer.add_connection(topic, spec.msgtype, typestore=TYPESTORE)
            single = writer.connections[0]
            data = c.encode(contract_layout("voltage_command"), None, [np.ones(1), np.ones(1)])
            for k in range(3):
                writer.write(single, k, data[0].data)
            for first, n in ((10, 2500), (2510, 4000)):
                entries = _entries(writer, n, first)
                if how == "fast":
                    writer.write_rows(entries)
                    continue
                for k in range(n):
                    for conn, logs, payloads in entries:
                        writer.write(conn, int(logs[k]), payloads[k].data)
            writer.write(single, 10**10, data[0].data)
        bags[how] = _files(path)
    assert bags["fast"] == bags["slow"]


def test_bulk_bag_is_read_by_anyreader_and_mcap(tmp_path: Path) -> None:
    """Every message of a bulk-written bag (1000 periods: a chunk closed by write_rows, the
    pending one by close()) decodes with rosbags and with mcap-ros2-support to the values and
    stamps written."""
    n = 1000
    t = np.arange(n) * 1e-3
    columns = _columns(n, seed=3)
    with ContractBagWriter(tmp_path / "bag") as bag:
        bag.write_periods(t, columns, SIM_ORDER)
    seen: dict[str, list[tuple[float, ...]]] = {}
    logs: dict[str, list[int]] = {}
    stamps: dict[str, list[float]] = {}
    with AnyReader([tmp_path / "bag"], default_typestore=TYPESTORE) as reader:
        assert reader.message_count == 8 * n
        for conn, log_ns, raw in reader.messages():
            name = conn.topic.rsplit("/", 1)[1]
            msg = reader.deserialize(raw, conn.msgtype)
            logs.setdefault(name, []).append(log_ns)
            stamps.setdefault(name, []).append(c.message_time(msg, log_ns))
            seen.setdefault(name, []).append(c.message_values(name, msg))
    for name, rows in seen.items():  # message k of each topic: period k
        np.testing.assert_array_equal(logs[name], np.round(t * 1e9).astype(np.int64))
        np.testing.assert_allclose(stamps[name], t, rtol=0.0, atol=1e-12, err_msg=name)
        expected = np.column_stack(c.columns_of(columns, name))
        np.testing.assert_array_equal(np.array(rows), expected, err_msg=name)
    (path,) = (tmp_path / "bag").glob("*.mcap")
    with path.open("rb") as stream:
        decoded = list(make_reader(stream, decoder_factories=[DecoderFactory()])
                       .iter_decoded_messages())  # fmt: skip
    assert len(decoded) == 8 * n
    plant = [m.decoded_message for m in decoded if m.channel.topic == "/deva/plant_state"]
    np.testing.assert_array_equal([m.position[1] for m in plant], columns["plant_delta_dot"])
