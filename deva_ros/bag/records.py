"""MCAP message records in bulk: written byte for byte as rosbags' ``McapWriter`` writes them
one by one, and read back a chunk at a time as arrays.

rosbags writes each message as a record (opcode 0x05: channel id, sequence 0, log time twice,
the CDR payload) into a pending chunk and closes the chunk once it holds more than 1 MiB: the
chunk record, one message index per channel (in the order the channels first appear in the
chunk), and a chunk index kept for the summary. :func:`write_rows` does the same for many
messages at once with numpy: the records are built as one array, cut into chunks where rosbags
would cut them, and the chunks closed here; what is left stays in rosbags' pending chunk, so
its own ``flush``/``close`` finish the file. The library path is the reference: a test writes
both ways and compares the files byte by byte.

Reading takes a complete file's summary (channels, chunk indexes), then per chunk its records
(decompressed and checked by rosbags' ``decompress``) and its message indexes, and hands out a
channel's payloads as (n, length) byte arrays, without a Python object per message.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from io import BytesIO
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Connection
from rosbags.rosbag2.storage_mcap import (
    McapWriter,
    PendingChunk,
    decompress,
    write_record,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)

CHUNK_BYTES = 2**20  # McapWriter closes its chunk after a message takes it beyond this
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 0x05, 0x06, 0x07
HEADER = 31  # opcode, record length, channel id, sequence, log time, publish time [bytes]

Entry = tuple[Connection, NDArray[np.int64], NDArray[np.uint8]]  # conn, log ns (n,), (n, L)


class Records:
    """Message records of ``n`` rows, one message of each entry per row (entry order), as one
    byte stream; starts/ends [bytes], channel ids and log times of every message in it."""

    def __init__(self, entries: Sequence[Entry]) -> None:
        n = len(entries[0][1])
        sizes = [HEADER + data.shape[1] for _, _, data in entries]
        width = sum(sizes)
        table = np.empty((n, width), dtype=np.uint8)
        at = 0
        for (conn, logs, data), size in zip(entries, sizes, strict=True):
            head = OP_MESSAGE.to_bytes(1, "little") + (size - 9).to_bytes(8, "little")
            head += conn.id.to_bytes(2, "little") + bytes(4)  # sequence: 0, as rosbags
            table[:, at : at + 15] = np.frombuffer(head, dtype=np.uint8)
            stamp = np.ascontiguousarray(logs, dtype="<u8").view(np.uint8).reshape(n, 8)
            table[:, at + 15 : at + 23] = stamp  # log time
            table[:, at + 23 : at + 31] = stamp  # publish time = log time
            table[:, at + HEADER : at + size] = data
            at += size
        offsets = np.cumsum([0, *sizes[:-1]])
        self.stream = table.reshape(-1)
        self.starts = (np.arange(n, dtype=np.int64)[:, None] * width + offsets).reshape(-1)
        self.ends = self.starts + np.tile(sizes, n)
        self.cids = np.tile([conn.id for conn, _, _ in entries], n)
        self.logs = np.column_stack([logs for _, logs, _ in entries]).reshape(-1)


def write_rows(storage: McapWriter, records: Records) -> None:
    """Append ``records`` to ``storage`` as its ``write`` would, message after message."""
    pos, m = 0, len(records.starts)
    while pos < m:
        room = CHUNK_BYTES - storage.chunk.bio.tell()  # a message ending beyond closes it
        last = int(np.searchsorted(records.ends, records.starts[pos] + room, "right"))
        if last >= m:  # the rest fits: it stays pending, rosbags closes the chunk later
            _append(storage, records, pos, m)
            return
        _close(storage, records, pos, last + 1)
        pos = last + 1


def _count(storage: McapWriter, records: Records, a: int, b: int) -> None:
    """File-level statistics of messages a..b-1."""
    cids, counts = np.unique(records.cids[a:b], return_counts=True)
    for cid, count in zip(cids.tolist(), counts.tolist(), strict=True):
        storage.channel_stats[cid] += count
    logs = records.logs[a:b]
    storage.message_start_time = min(storage.message_start_time, int(logs.min()))
    storage.message_end_time = max(storage.message_end_time, int(logs.max()))


def _append(storage: McapWriter, records: Records, a: int, b: int) -> None:
    """Messages a..b-1 into the pending chunk (its bytes and its per-channel index lists)."""
    chunk = storage.chunk
    base = chunk.bio.tell() - int(records.starts[a])
    chunk.bio.write(records.stream[records.starts[a] : records.ends[b - 1]].data)
    logs, offsets = records.logs[a:b].tolist(), (records.starts[a:b] + base).tolist()
    for cid, ts, offset in zip(records.cids[a:b].tolist(), logs, offsets, strict=True):
        chunk.msgs[cid].append((ts, offset))
    chunk.message_start_time = min(chunk.message_start_time, min(logs))
    chunk.message_end_time = max(chunk.message_end_time, max(logs))
    _count(storage, records, a, b)


def _index(storage: McapWriter, records: Records, a: int, b: int) -> dict[int, NDArray[Any]]:
    """The pending chunk's message index with messages a..b-1 added: per channel, in order
    of first appearance, its (log time, offset in the chunk) rows."""
    chunk = storage.chunk
    base = chunk.bio.tell() - int(records.starts[a])
    cids = records.cids[a:b]
    pairs = np.column_stack((records.logs[a:b], records.starts[a:b] + base)).astype("<u8")
    _, first = np.unique(cids, return_index=True)
    order = [*chunk.msgs, *(c for c in cids[np.sort(first)].tolist() if c not in chunk.msgs)]
    index = {}
    for cid in order:
        pending = np.array(chunk.msgs.get(cid, []), dtype="<u8").reshape(-1, 2)
        index[cid] = np.concatenate((pending, pairs[cids == cid]))
    return index


def _close(storage: McapWriter, records: Records, a: int, b: int) -> None:
    """Close the pending chunk with messages a..b-1 added (McapWriter.close_chunk's bytes)."""
    chunk = storage.chunk
    index = _index(storage, records, a, b)
    start = min(chunk.message_start_time, int(records.logs[a:b].min()))
    end = max(chunk.message_end_time, int(records.logs[a:b].max()))
    data = chunk.bio.getvalue() + records.stream[records.starts[a] : records.ends[b - 1]].tobytes()
    compressed = storage.compressor(data)
    rec = BytesIO()
    for value in (start, end, len(data)):
        write_uint64(rec, value)
    write_uint32(rec, 0)  # no CRC, as rosbags
    write_string(rec, storage.compression)
    write_uint64(rec, len(compressed))
    rec.write(compressed)
    bio = storage.bio
    chunk_start = bio.tell()
    write_record(bio, OP_CHUNK, rec)
    chunk_end = bio.tell()
    offsets = []
    for cid, pairs in index.items():
        offsets.append((cid, bio.tell()))
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, pairs.size * 8)
        rec.write(pairs.tobytes())
        write_record(bio, OP_MESSAGE_INDEX, rec)
    rec = BytesIO()
    for value in (start, end, chunk_start, chunk_end - chunk_start):
        write_uint64(rec, value)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, bio.tell() - chunk_end)
    write_string(rec, storage.compression)
    write_uint64(rec, len(compressed))
    write_uint64(rec, len(data))
    storage.chunks.append(rec)
    _count(storage, records, a, b)
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


# --- reading: chunks and their message indexes, payloads as arrays ---------------------------

OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX = 0x02, 0x03, 0x04, 0x08
OP_STATISTICS, OP_SUMMARY_OFFSET = 0x0B, 0x0E
MAGIC = b"\x89MCAP0\r\n"
FOOTER = 37  # footer record (29 bytes) and the closing magic


@dataclass(frozen=True)
class ChunkIndex:
    """Where one chunk and its message indexes are in the file (its chunk index record)."""

    start: int  # ns, first log time in it
    end: int  # ns, last log time in it
    offset: int  # of the chunk record in the file [bytes]
    length: int  # of the chunk record [bytes]
    indexes: dict[int, int]  # channel id -> offset of its message index record
    index_length: int  # bytes of the message index records after the chunk


@dataclass(frozen=True)
class Summary:
    """What the summary of a complete MCAP file says: channels (topic, schema name), their
    message counts, and the chunks in file order."""

    channels: dict[int, tuple[str, str]]
    chunks: list[ChunkIndex]
    counts: dict[int, int]


class _Body:
    """A record's body read field by field (little endian)."""

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data, self.pos = memoryview(data), pos

    def uint(self, size: int) -> int:
        value = int.from_bytes(self.data[self.pos : self.pos + size], "little")
        self.pos += size
        if self.pos > len(self.data):
            raise ValueError("record ends early")
        return value

    def blob(self, size_bytes: int = 4) -> memoryview:
        size = self.uint(size_bytes)
        value = self.data[self.pos : self.pos + size]
        self.pos += size
        if self.pos > len(self.data):
            raise ValueError("record ends early")
        return value

    def text(self) -> str:
        return bytes(self.blob()).decode()


def _records(data: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """(opcode, body) of the records laid end to end in ``data``."""
    view, pos = memoryview(data), 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise ValueError("a record is cut short")
        op, size = view[pos], int.from_bytes(view[pos + 1 : pos + 9], "little")
        if pos + 9 + size > len(view):
            raise ValueError(f"record 0x{op:02x} at {pos} runs past its section")
        yield op, view[pos + 9 : pos + 9 + size]
        pos += 9 + size


def read_summary(stream: BinaryIO) -> Summary:
    """The channels and chunk indexes of a complete MCAP file (its footer and summary)."""
    size = stream.seek(0, 2)
    stream.seek(size - FOOTER)
    tail = stream.read(FOOTER)
    if len(tail) != FOOTER or tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
        raise ValueError("no MCAP footer")
    start = int.from_bytes(tail[9:17], "little")
    if not 8 <= start <= size - FOOTER:
        raise ValueError("no MCAP summary")
    stream.seek(start)
    channels: dict[int, tuple[str, str]] = {}
    schemas: dict[int, str] = {}
    chunks = []
    counts: dict[int, int] | None = None
    for op, body in _records(stream.read(size - FOOTER - start)):
        if op == OP_SUMMARY_OFFSET:
            break
        fields = _Body(body)
        if op == OP_SCHEMA:
            sid = fields.uint(2)
            schemas[sid] = fields.text()
        elif op == OP_STATISTICS:
            fields.pos = 42  # message, schema, channel, attachment, metadata, chunk counts, times
            pairs = fields.blob()
            counts = {int.from_bytes(pairs[i : i + 2], "little"):
                      int.from_bytes(pairs[i + 2 : i + 10], "little")
                      for i in range(0, len(pairs), 10)}  # fmt: skip
        elif op == OP_CHANNEL:
            cid, schema = fields.uint(2), fields.uint(2)
            channels[cid] = (fields.text(), schemas.get(schema, ""))
        elif op == OP_CHUNK_INDEX:
            start, end, offset, length = (fields.uint(8) for _ in range(4))
            pairs = fields.blob()
            indexes = {
                int.from_bytes(pairs[i : i + 2], "little"): int.from_bytes(
                    pairs[i + 2 : i + 10], "little"
                )
                for i in range(0, len(pairs), 10)
            }
            chunks.append(ChunkIndex(start, end, offset, length, indexes, fields.uint(8)))
    chunks.sort(key=lambda chunk: chunk.offset)
    return Summary(channels, chunks, counts if counts is not None else _indexed_counts(chunks))


def _indexed_counts(chunks: Sequence[ChunkIndex]) -> dict[int, int]:
    """Messages per channel from the sizes of the message index records (no statistics)."""
    counts: dict[int, int] = {}
    for chunk in chunks:
        starts = sorted((offset, cid) for cid, offset in chunk.indexes.items())
        ends = [offset for offset, _ in starts[1:]]
        ends.append(chunk.offset + chunk.length + chunk.index_length)
        for (offset, cid), end in zip(starts, ends, strict=True):
            counts[cid] = counts.get(cid, 0) + (end - offset - 15) // 16
    return counts


@dataclass
class Chunk:
    """One chunk's records (uncompressed) and, per channel, its messages' log times [ns] and
    record offsets [bytes] in file order."""

    data: NDArray[np.uint8]
    messages: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]]


def read_chunk(stream: BinaryIO, index: ChunkIndex) -> Chunk:
    """Read, decompress and check one chunk; its messages from the message indexes (or, if
    the file has none, from a scan of the records)."""
    stream.seek(index.offset)
    record = stream.read(index.length + index.index_length)
    if len(record) != index.length + index.index_length or record[0] != OP_CHUNK:
        raise ValueError(f"no chunk at offset {index.offset}")
    fields = _Body(record, 9)
    _start, _end, size, crc = fields.uint(8), fields.uint(8), fields.uint(8), fields.uint(4)
    compression = fields.text()
    compressed = fields.blob(8)
    data = np.frombuffer(decompress(bytes(compressed), compression, size, crc), np.uint8)
    if index.indexes and index.index_length:
        messages = _indexed(memoryview(record)[index.length :], index, len(data))
    else:
        messages = _scanned(data)
    return Chunk(data, messages)


def _indexed(section: memoryview, index: ChunkIndex, size: int) -> dict[int, Any]:
    """Per channel: log times and record offsets from the chunk's message index records."""
    out = {}
    for op, body in _records(section):
        if op != OP_MESSAGE_INDEX:
            continue
        fields = _Body(body)
        cid, pairs = fields.uint(2), fields.blob()
        table = np.frombuffer(pairs, dtype="<i8").reshape(-1, 2)
        logs, offsets = table[:, 0], table[:, 1]
        if np.any(np.diff(offsets) <= 0):  # (rosbags writes them in file order)
            order = np.argsort(offsets, kind="stable")
            logs, offsets = logs[order], offsets[order]
        if len(offsets) and (offsets[0] < 0 or offsets[-1] + HEADER > size):
            raise ValueError(f"a message index of channel {cid} points outside its chunk")
        out[cid] = (logs, offsets)
    return out


def _scanned(data: NDArray[np.uint8]) -> dict[int, Any]:
    """Per channel: log times and record offsets found by walking the chunk's records."""
    found: dict[int, list[tuple[int, int]]] = {}
    raw, pos = data.tobytes(), 0
    for op, body in _records(raw):
        if op == OP_MESSAGE:
            cid = int.from_bytes(body[0:2], "little")
            found.setdefault(cid, []).append((int.from_bytes(body[6:14], "little"), pos))
        pos += 9 + len(body)
    return {
        cid: (np.array([ts for ts, _ in rows], np.int64), np.array([o for _, o in rows], np.int64))
        for cid, rows in found.items()
    }


def join(chunks: Sequence[Chunk]) -> tuple[Chunk, dict[int, NDArray[np.int64]]]:
    """The chunks' records end to end as one chunk (offsets moved with them), and per channel
    the position in ``chunks`` of the chunk each of its messages comes from."""
    messages: dict[int, list[tuple[Any, ...]]] = {}
    base = 0
    for number, chunk in enumerate(chunks):
        for cid, (logs, offsets) in chunk.messages.items():
            numbers = np.full(len(logs), number, dtype=np.int64)
            messages.setdefault(cid, []).append((logs, offsets + base, numbers))
        base += len(chunk.data)
    data = np.concatenate([chunk.data for chunk in chunks]) if chunks else np.zeros(0, np.uint8)
    joined = {cid: tuple(np.concatenate(part) for part in zip(*parts, strict=True))
              for cid, parts in messages.items()}  # fmt: skip
    return (Chunk(data, {cid: (v[0], v[1]) for cid, v in joined.items()}),
            {cid: v[2] for cid, v in joined.items()})  # fmt: skip


def _window(data: NDArray[np.uint8], width: int) -> NDArray[np.uint8]:
    """Every ``width`` bytes of ``data`` starting at each position (a view, no copy)."""
    return np.ndarray((len(data) - width + 1, width), np.uint8, data, 0, (1, 1))


def payloads(chunk: Chunk, cid: int) -> Iterator[tuple[NDArray[np.int64], NDArray[np.uint8]]]:
    """The messages of channel ``cid`` in the chunk, by payload length: (their positions among
    the channel's messages, payloads (n, length) bytes)."""
    offsets = chunk.messages[cid][1]
    data = chunk.data
    if not len(offsets):
        return
    head = _window(data, HEADER)[offsets]
    sizes = head[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
    channel = head[:, 9:11].copy().view("<u2")[:, 0]
    if (head[:, 0] != OP_MESSAGE).any() or (channel != cid).any():
        raise ValueError(f"a message index of channel {cid} does not point at its messages")
    lengths = sizes - (HEADER - 9)
    if lengths.min() < 0 or (offsets + 9 + sizes).max() > len(data):
        raise ValueError(f"a message of channel {cid} runs past its chunk")
    if lengths[0] == lengths[-1] and (lengths == lengths[0]).all():
        groups = [(int(lengths[0]), np.arange(len(lengths)))]
    else:
        groups = [(k, np.flatnonzero(lengths == k)) for k in np.unique(lengths).tolist()]
    for length, where in groups:
        if length:
            yield where, _window(data, length)[offsets[where] + HEADER]
        else:
            yield where, np.zeros((len(where), 0), dtype=np.uint8)
