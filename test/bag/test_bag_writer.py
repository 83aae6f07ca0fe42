"""The bag writer (flush, split, storages, compression) and ``repair`` after a kill -9."""

from __future__ import annotations

import multiprocessing
import shutil
import signal
import time
from multiprocessing.connection import Connection, wait
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos

from deva_ros import contract as c
from deva_ros.bag.repair import repair
from deva_ros.bag.writer import KIT, TYPESTORE, BagWriter, rosbags_qos
from deva_ros.errors import BagError

CMD = c.TOPICS["voltage_command"]


def _write(writer: BagWriter, n: int, period_ns: int = 1_000_000) -> None:
    """n voltage commands [k, 2k] V at log times k * period_ns."""
    conn = writer.add_connection(
        "/deva/voltage_command", CMD.msgtype, typestore=TYPESTORE,
        offered_qos_profiles=[rosbags_qos(CMD.qos)],
    )  # fmt: skip
    for k in range(n):
        msg = c.voltage_command(KIT, float(k), float(2 * k))
        writer.write(conn, k * period_ns, TYPESTORE.serialize_cdr(msg, CMD.msgtype))


def _read(bag: Path) -> list[tuple[int, float]]:
    """(log time, V1) of every message, in log-time order, read back with rosbags."""
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return [
            (ns, float(reader.deserialize(raw, conn.msgtype).data[0]))
            for conn, ns, raw in reader.messages()
        ]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_storages_and_compression_read_back(
    tmp_path: Path, storage: str, compression: str
) -> None:
    bag = tmp_path / "bag"
    with BagWriter(bag, storage=storage, compression=compression) as writer:
        _write(writer, 500)
    rows = _read(bag)
    assert [v for _, v in rows] == [float(k) for k in range(500)]
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        (conn,) = reader.connections
        qos: Qos = conn.ext.offered_qos_profiles[0]
        assert (qos.depth, qos.reliability.name) == (CMD.qos.depth, "RELIABLE")


def test_split_by_duration_and_size(tmp_path: Path) -> None:
    bag = tmp_path / "by_time"
    with BagWriter(bag, split_seconds=1.0) as writer:
        _write(writer, 3500)  # 3.5 s of log time
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert [f["path"] for f in info["files"]] == [f"by_time_{k}.mcap" for k in range(4)]
    assert [f["message_count"] for f in info["files"]] == [1000, 1000, 1000, 500]
    assert [v for _, v in _read(bag)] == [float(k) for k in range(3500)]
    small = tmp_path / "by_size"
    with BagWriter(small, split_bytes=50_000) as writer:
        _write(writer, 3000)
    files = sorted(small.glob("*.mcap"))
    assert len(files) >= 3
    assert all(p.stat().st_size < 50_000 + 20_000 for p in files)  # one chunk of slack
    assert len(_read(small)) == 3000


def test_independent_mcap_reader(tmp_path: Path) -> None:
    """The mcap + mcap-ros2-support readers (not rosbags) decode a split, zstd bag."""
    bag = tmp_path / "bag"
    with BagWriter(bag, compression="zstd", split_seconds=0.5) as writer:
        _write(writer, 1200)
    values = []
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            values += [msg.data[0] for _, _, _, msg in reader.iter_decoded_messages()]
    assert values == [float(k) for k in range(1200)]


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        _write(writer, 3)
    with pytest.raises(BagError, match="refusing to overwrite"):
        BagWriter(bag)
    with BagWriter(bag, overwrite=True) as writer:
        _write(writer, 5)
    assert len(_read(bag)) == 5
    other = tmp_path / "not_a_bag"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(BagError, match="not a bag"):
        BagWriter(other, overwrite=True)
    assert (other / "notes.txt").exists()


# A writer process that writes one message per ms (log time = k ms), flushes every
# FLUSH_PERIOD s and reports k every 20 ms: killed with SIGKILL once it reached KILL_AT. It
# is forked from this process (the writer's modules already imported: no interpreter start).
FLUSH_PERIOD = 0.25
KILL_AT = 1500  # messages (1.5 s): losing more than 1 s is possible (a broken flush loses all)


def _write_until_killed(bag: Path, storage: str, split: float, progress: Connection) -> None:
    """The forked writer process's body: never returns."""
    writer = BagWriter(bag, storage=storage, split_seconds=split)
    writer.open()
    conn = writer.add_connection("/deva/voltage_command", CMD.msgtype, typestore=TYPESTORE,
                                 offered_qos_profiles=[rosbags_qos(CMD.qos)])  # fmt: skip
    t0 = last_flush = last_report = time.monotonic()
    k = 0
    while True:
        data = TYPESTORE.serialize_cdr(c.voltage_command(KIT, float(k), 0.0), CMD.msgtype)
        writer.write(conn, k * 1_000_000, data)
        now = time.monotonic()
        if now - last_flush >= FLUSH_PERIOD:
            writer.flush()
            last_flush = now
        if now - last_report >= 0.02:
            progress.send(k)
            last_report = now
        k += 1
        time.sleep(max(0.0, t0 + k * 0.001 - time.monotonic()))


def _last_report(progress: Connection, last: int) -> int:
    """The last message a killed writer process reported (what was still in its pipe)."""
    try:
        while progress.poll(10.0):
            last = progress.recv()
    except EOFError:  # its end closed: it is gone
        pass
    return last


CASES = [("mcap", 0.0), ("mcap", 1.0), ("sqlite3", 0.0)]  # (storage, split_seconds)


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float], tuple[Path, int]]:
    """The writer processes of CASES, run at the same time, each SIGKILLed once it reported
    KILL_AT (checked: killed by the signal): per case its damaged bag (read only: copy it)
    and the last message it reported. Bounded: 60 s."""
    fork = multiprocessing.get_context("fork")
    running = {}
    for storage, split in CASES:
        bag = tmp_path_factory.mktemp("crashed") / "crashed"
        progress, child_end = fork.Pipe(duplex=False)
        proc = fork.Process(target=_write_until_killed, args=(bag, storage, split, child_end),
                            daemon=True)  # fmt: skip
        proc.start()
        child_end.close()
        running[storage, split] = (bag, proc, progress)
    written = dict.fromkeys(running, -1)
    deadline = time.monotonic() + 60
    try:
        waiting = dict(running)
        while waiting and time.monotonic() < deadline:
            pipes = [progress for _, _, progress in waiting.values()]
            ready = wait(pipes, timeout=max(0.0, deadline - time.monotonic()))
            for case, (_, proc, progress) in list(waiting.items()):
                if progress not in ready:
                    continue
                try:
                    written[case] = progress.recv()
                except EOFError:  # the writer process died: written tells how far it came
                    del waiting[case]
                    continue
                if written[case] >= KILL_AT:
                    proc.kill()  # SIGKILL
                    written[case] = _last_report(progress, written[case])
                    del waiting[case]
    finally:
        for _, proc, _ in running.values():
            proc.kill()
            proc.join(timeout=10)
    for case, (_, proc, _) in running.items():
        assert proc.exitcode == -signal.SIGKILL, (case, proc.exitcode)
    return {case: (bag, written[case]) for case, (bag, _, _) in running.items()}


@pytest.mark.parametrize(("storage", "split"), CASES)
def test_kill_9_loses_at_most_one_second_after_repair(
    tmp_path: Path, storage: str, split: float, killed: dict[tuple[str, float], tuple[Path, int]]
) -> None:
    crashed, written = killed[storage, split]
    bag = tmp_path / "crashed"
    shutil.copytree(crashed, bag)
    assert written >= KILL_AT, f"the writer process only reached message {written}"
    if storage == "mcap":  # the last file has no summary: unreadable until repaired
        with pytest.raises(Exception, match="magic"):
            _read(bag)
    reports = repair(bag)
    values = [v for _, v in _read(bag)]
    assert values == [float(k) for k in range(len(values))], "messages lost or reordered"
    lost_s = (written + 1 - len(values)) * 1e-3
    assert lost_s <= 1.0, f"{lost_s:.3f} s lost (flush every {FLUSH_PERIOD} s)"
    assert sum(r.messages for r in reports) == len(values)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(values)
    if split:
        assert len(reports) >= 2 and all(r.complete for r in reports[:-1])
    print(f"{storage} split={split}: wrote >= {written + 1}, recovered {len(values)}, "
          f"lost {lost_s:.3f} s")  # fmt: skip


def test_repair_of_garbage_is_a_clear_error(tmp_path: Path) -> None:
    bag = tmp_path / "junk"
    bag.mkdir()
    (bag / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not an MCAP file"):
        repair(bag)
    with pytest.raises(BagError, match="no such bag"):
        repair(tmp_path / "missing")
