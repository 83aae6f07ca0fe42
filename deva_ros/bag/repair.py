"""Repair a bag left by a crashed recorder (kill -9, power loss): rebuild what only a clean
close writes, so rosbags and ``ros2 bag`` open it again.

- MCAP: a file without its summary and footer is scanned record by record; every complete
  record before the damage is kept (chunks are checked: size and, when set, CRC) and the file
  is rewritten by rosbags' MCAP writer with a full summary (an incomplete trailing record, which
  holds no readable message, is what is dropped).
- sqlite3: the database is consistent up to its last commit (sqlite's journal); only
  ``metadata.yaml`` is missing.
- ``metadata.yaml`` is then rebuilt from the files themselves (topics, types, offered QoS,
  message counts and times).
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO
from zlib import crc32

import yaml
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter

from deva_ros.bag.writer import TYPESTORE, _FileSlot, dump_yaml, load_yaml, write_atomic
from deva_ros.errors import BagError

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 2, 3, 4, 5, 6, 0x0F


@dataclass
class TopicInfo:
    """One topic of a bag file as found by the scan."""

    name: str
    msgtype: str
    encoding: str
    qos_text: str
    msgdef: str = ""
    msgdef_format: str = "ros2msg"
    count: int = 0
    start: int = 2**63 - 1
    end: int = 0

    def add(self, ns: int) -> None:
        self.count += 1
        self.start = min(self.start, ns)
        self.end = max(self.end, ns)


@dataclass
class FileReport:
    """What repair found and did for one file."""

    path: Path
    complete: bool  # had a valid summary and footer
    messages: int = 0
    dropped_bytes: int = 0  # trailing bytes that held no complete record
    topics: dict[int, TopicInfo] = field(default_factory=dict)


# --- MCAP scanning ---------------------------------------------------------------------------


class _Records:
    """Read MCAP records (op, body) from a stream until the data ends or is damaged."""

    def __init__(self, stream: BinaryIO) -> None:
        self.stream = stream
        self.good_end = stream.tell()  # end of the last complete record

    def __iter__(self) -> Iterator[tuple[int, bytes]]:
        while True:
            head = self.stream.read(9)
            if len(head) < 9:
                return
            op, length = head[0], struct.unpack_from("<Q", head, 1)[0]
            body = self.stream.read(length)
            if len(body) < length:
                return
            self.good_end = self.stream.tell()
            yield op, body


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode(), pos + 4 + n


def _chunk_records(body: bytes) -> Iterator[tuple[int, bytes]]:
    """The records inside a chunk; raises BagError if the chunk is damaged."""
    view = memoryview(body)
    _start, _end, size, crc = struct.unpack_from("<QQQI", view, 0)
    compression, pos = _string(view, 28)
    (compressed_size,) = struct.unpack_from("<Q", view, pos)
    data = bytes(view[pos + 8 : pos + 8 + compressed_size])
    if compression == "zstd":
        from backports import zstd

        data = zstd.decompress(data)
    elif compression:
        raise BagError(f"unsupported chunk compression {compression!r}")
    if len(data) != size or (crc and crc32(data) != crc):
        raise BagError("damaged chunk (size or CRC)")
    yield from _Records(BytesIO(data))


def _channel_qos(metadata: memoryview) -> str:
    pos = 0
    while pos < len(metadata):
        key, pos = _string(metadata, pos)
        value, pos = _string(metadata, pos)
        if key == "offered_qos_profiles":
            return value
    return ""


class McapScan:
    """Schemas, channels and messages of one MCAP file, read as far as it is intact."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, tuple[str, str, str]] = {}  # id: name, encoding, data
        self.topics: dict[int, TopicInfo] = {}
        self.complete = False
        self.good_end = 0

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time [ns], CDR data) of every intact message, in file order."""
        with self.path.open("rb") as stream:
            if stream.read(8) != MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (bad magic)")
            records = _Records(stream)
            for op, body in records:
                if op == OP_CHUNK:
                    try:
                        inner = list(_chunk_records(body))
                    except (BagError, struct.error, ValueError) as err:
                        records.good_end -= 9 + len(body)
                        self.good_end = records.good_end
                        raise _DamagedChunkError(str(err)) from err
                    for inner_op, inner_body in inner:
                        yield from self._record(inner_op, inner_body)
                elif op in (OP_DATA_END, OP_FOOTER):
                    self.complete = op == OP_DATA_END or self.complete
                    break
                else:
                    yield from self._record(op, body)
                self.good_end = records.good_end
            self.good_end = records.good_end

    def _record(self, op: int, body: bytes) -> Iterator[tuple[int, int, bytes]]:
        view = memoryview(body)
        if op == OP_MESSAGE:
            channel, _seq, log_time = struct.unpack_from("<HIQ", view, 0)
            if channel in self.topics:
                self.topics[channel].add(log_time)
                yield channel, log_time, bytes(view[22:])
        elif op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", view, 0)
            name, pos = _string(view, 2)
            encoding, pos = _string(view, pos)
            data, _ = _string(view, pos)
            self.schemas[sid] = (name, encoding, data)
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", view, 0)
            topic, pos = _string(view, 4)
            encoding, pos = _string(view, pos)
            (meta_len,) = struct.unpack_from("<I", view, pos)
            name, fmt, msgdef = self.schemas.get(sid, ("", "", ""))
            self.topics[cid] = TopicInfo(
                topic, name, encoding, _channel_qos(view[pos + 4 : pos + 4 + meta_len]),
                msgdef, fmt or "ros2msg",
            )  # fmt: skip


class _DamagedChunkError(Exception):
    """A chunk that cannot be read: the scan stops before it."""


def mcap_is_complete(path: Path) -> bool:
    """Whether an MCAP file ends with a footer and the closing magic."""
    size = path.stat().st_size
    if size < 8 + 37:
        return False
    with path.open("rb") as stream:
        stream.seek(-37, 2)
        tail = stream.read()
    return tail[-8:] == MAGIC and tail[0] == OP_FOOTER


# --- rebuilding ------------------------------------------------------------------------------


def _connection(cid: int, info: TopicInfo) -> Connection:
    msg = info.msgdef_format == "ros2msg"
    fmt = MessageDefinitionFormat.MSG if msg else MessageDefinitionFormat.IDL
    return Connection(
        id=cid, topic=info.name, msgtype=info.msgtype,
        msgdef=MessageDefinition(fmt, info.msgdef), digest=_type_hash(info.msgtype),
        msgcount=0, ext=ConnectionExtRosbag2(info.encoding, []), owner=None,
    )  # fmt: skip


def _type_hash(msgtype: str) -> str:
    try:
        return TYPESTORE.hash_rihs01(msgtype)
    except Exception:
        return ""


def rewrite_mcap(path: Path) -> FileReport:
    """Rewrite a damaged MCAP file with every intact message and a full summary."""
    scan = McapScan(path)
    stem = path.name.removesuffix(".mcap") + ".repairing"
    slot: Any = _FileSlot(path.parent, stem)
    tmp_path = path.parent / f"{stem}.mcap"
    tmp_path.unlink(missing_ok=True)
    out = McapWriter(slot, CompressionMode.NONE)
    conns: dict[int, Connection] = {}
    count = 0
    try:
        for cid, ns, data in _until_damage(scan):
            conn = conns.get(cid) or _add(out, conns, cid, scan.topics[cid])
            out.write(conn, ns, data)
            count += 1
        for cid, info in scan.topics.items():  # topics without messages keep their channel
            if cid not in conns:
                _add(out, conns, cid, info)
        out.close(9, "")
    except BaseException:
        out.abort()
        tmp_path.unlink(missing_ok=True)
        raise
    dropped = path.stat().st_size - scan.good_end
    tmp_path.replace(path)
    return FileReport(path, complete=False, messages=count, dropped_bytes=dropped,
                      topics=scan.topics)  # fmt: skip


def _add(out: McapWriter, conns: dict[int, Connection], cid: int, info: TopicInfo) -> Connection:
    """Add a connection (and its schema, once per type) to the rewritten file."""
    conn = _connection(cid, info)
    if all(c.msgtype != conn.msgtype for c in conns.values()):
        out.add_msgtype(conn)
    out.add_connection(conn, info.qos_text)
    conns[cid] = conn
    return conn


def _until_damage(scan: McapScan) -> Iterator[tuple[int, int, bytes]]:
    try:
        yield from scan.messages()
    except _DamagedChunkError:
        return


def scan_complete_mcap(path: Path) -> FileReport:
    """Topics and counts of an intact MCAP file."""
    scan = McapScan(path)
    count = sum(1 for _ in scan.messages())
    return FileReport(path, complete=True, messages=count, topics=scan.topics)


def scan_sqlite(path: Path) -> FileReport:
    """Topics and counts of a rosbags/rosbag2 sqlite3 file (consistent to its last commit)."""
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        rows = db.execute(
            "SELECT t.id, t.name, t.type, t.serialization_format, t.offered_qos_profiles, "
            "COUNT(m.id), MIN(m.timestamp), MAX(m.timestamp) FROM topics t "
            "LEFT JOIN messages m ON m.topic_id = t.id GROUP BY t.id"
        ).fetchall()
        db.close()
    except sqlite3.DatabaseError as err:
        raise BagError(f"{path}: not a readable sqlite3 bag ({err})") from err
    topics = {
        tid: TopicInfo(name, msgtype, fmt, qos, count=n, start=lo or 0, end=hi or 0)
        for tid, name, msgtype, fmt, qos, n, lo, hi in rows
    }
    return FileReport(path, complete=True, messages=sum(t.count for t in topics.values()),
                      topics=topics)  # fmt: skip


def _file_order(path: Path) -> tuple[int, str]:
    index = path.stem.rsplit("_", 1)[-1]
    return (int(index) if index.isdigit() else 0, path.name)


def repair(bag: Path) -> list[FileReport]:
    """Repair the bag folder ``bag`` in place; return what was found per file."""
    if not bag.is_dir():
        raise BagError(f"{bag}: no such bag folder")
    mcaps = sorted(bag.glob("*.mcap"), key=_file_order)
    dbs = sorted(bag.glob("*.db3"), key=_file_order)
    if not mcaps and not dbs:
        raise BagError(f"{bag}: no .mcap or .db3 file to repair")
    if mcaps and dbs:
        raise BagError(f"{bag}: holds both .mcap and .db3 files; repair one storage at a time")
    for stale in bag.glob("*.repairing.mcap"):
        stale.unlink()
    reports = [
        scan_complete_mcap(p) if mcap_is_complete(p) else rewrite_mcap(p) for p in mcaps
    ] + [scan_sqlite(p) for p in dbs]
    info = metadata(reports, "mcap" if mcaps else "sqlite3")
    info.update(_kept_from(bag / "metadata.yaml"))
    write_atomic(bag / "metadata.yaml", dump_yaml({"rosbag2_bagfile_information": info}))
    return reports


def _kept_from(old: Path) -> dict[str, Any]:
    """What a stale metadata.yaml (the recorder writes one at start and at each split) knows
    that the files do not say: the message compression of sqlite3 bags, custom data."""
    try:
        info = load_yaml(old.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, TypeError, KeyError):
        return {}
    kept = {k: info[k] for k in ("compression_format", "compression_mode") if info.get(k)}
    custom = info.get("custom_data") or {}
    return {**kept, "custom_data": {**custom, "repaired_by": "deva_ros repair"}}


def metadata(reports: list[FileReport], storage: str) -> dict[str, Any]:
    """rosbag2 metadata (version 9) of the files in ``reports``."""
    topics: dict[tuple[str, str], TopicInfo] = {}
    for report in reports:
        for info in report.topics.values():
            merged = topics.setdefault((info.name, info.msgtype), TopicInfo(
                info.name, info.msgtype, info.encoding, info.qos_text))  # fmt: skip
            merged.count += info.count
            if info.count:
                merged.start, merged.end = min(merged.start, info.start), max(merged.end, info.end)
    spans = [(t.start, t.end) for t in topics.values() if t.count]
    start = min((s for s, _ in spans), default=0)
    end = max((e for _, e in spans), default=start)
    return {
        "version": 9,
        "storage_identifier": storage,
        "relative_file_paths": [r.path.name for r in reports],
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(t.count for t in topics.values()),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.encoding or "cdr",
                    "offered_qos_profiles": load_yaml(t.qos_text) or [],
                    "type_description_hash": _type_hash(t.msgtype),
                },
                "message_count": t.count,
            }
            for t in topics.values()
        ],
        "compression_format": "",
        "compression_mode": "",
        "files": [_file_entry(r) for r in reports],
        "custom_data": {"repaired_by": "deva_ros repair"},
        "ros_distro": "jazzy",
    }


def _file_entry(report: FileReport) -> dict[str, Any]:
    live = [t for t in report.topics.values() if t.count]
    start = min((t.start for t in live), default=0)
    end = max((t.end for t in live), default=start)
    return {
        "path": report.path.name,
        "starting_time": {"nanoseconds_since_epoch": start},
        "duration": {"nanoseconds": end - start},
        "message_count": report.messages,
    }
