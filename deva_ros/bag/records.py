"""MCAP message records in bulk, byte for byte as rosbags' ``McapWriter`` writes them one by one.

rosbags writes each message as a record (opcode 0x05: channel id, sequence 0, log time twice,
the CDR payload) into a pending chunk and closes the chunk once it holds more than 1 MiB: the
chunk record, one message index per channel (in the order the channels first appear in the
chunk), and a chunk index kept for the summary. :func:`write_rows` does the same for many
messages at once with numpy: the records are built as one array, cut into chunks where rosbags
would cut them, and the chunks closed here; what is left stays in rosbags' pending chunk, so
its own ``flush``/``close`` finish the file. The library path is the reference: a test writes
both ways and compares the files byte by byte.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from io import BytesIO
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Connection
from rosbags.rosbag2.storage_mcap import (
    McapWriter,
    PendingChunk,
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
