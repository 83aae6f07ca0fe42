"""Read contract bags (from ``sim``, ``bringup`` or the recorder) into columns, fast and in
bounded memory.

Opening is checked first, so a missing path, a bag a crash left without ``metadata.yaml`` or
MCAP summary, and garbage give one clear :class:`BagError` each. A bag is read batch by batch
(:func:`open_bag`): from MCAP files a chunk at a time, each channel's payloads taken as arrays
from the chunk's message index (``bag/records.py``); from anything else (sqlite3, compressed
messages) through rosbags' ``AnyReader``, in blocks. Either way the payloads of a contract
topic are decoded with numpy once its layout is known (``contract.decode``: the float64 fields
and the stamp sit at fixed byte offsets, found by serialising a probe message); a message
whose bytes do not match a layout is deserialised by rosbags one by one, with the same result.
:func:`read_bag` gathers the batches into whole columns; ``analysis`` streams them.

Long because: the two read paths (MCAP chunks, AnyReader) feed one decoder and one batch
type.
"""

from __future__ import annotations

import gc
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag2.errors import ReaderError as Rosbag2ReaderError
from rosbags.serde import SerdeError

from deva_ros import contract as c
from deva_ros.bag import records
from deva_ros.bag.repair import MAGIC as MCAP_MAGIC
from deva_ros.bag.rows import Batch, DiagnosticRow, Rows
from deva_ros.bag.writer import EXTENSIONS, TYPESTORE, load_yaml
from deva_ros.contract import (
    DIAGNOSTICS_TOPIC,
    DIAGNOSTICS_TYPE,
    Layout,
    decode,
    find_layout,
    message_time,
    message_values,
)
from deva_ros.errors import BagError

if TYPE_CHECKING:  # (rosbags.highlevel, ~0.07 s to import, only for bags that are not MCAP)
    from rosbags.highlevel import AnyReader

Series = dict[str, NDArray[np.float64]]

BLOCK = 32768  # messages per batch when reading through AnyReader
MAX_LAYOUTS = 4  # layouts learnt per message length (beyond: one by one)
MAX_PROBES = 16  # attempts to learn a layout per message length (then: one by one)

# What rosbags raises on a damaged file (beyond its own error classes).
_DAMAGE = (
    Rosbag2ReaderError, SerdeError, OSError, ValueError, AssertionError, struct.error,
    EOFError, LookupError, ArithmeticError, MemoryError,
)  # fmt: skip


def read_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged bag can raise, AnyReader's errors among them (imported here:
    an ``except read_errors()`` clause is evaluated only when something was raised)."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Rosbag1ReaderError

    return (AnyReaderError, Rosbag1ReaderError, *_DAMAGE)


class BagDamagedError(BagError):
    """The bag is corrupt or truncated (``repair BAG`` may make it readable)."""


class BagContentError(BagError):
    """The bag reads, but lacks the topics (or the namespace) that were asked for."""


NAMES = c.COLUMNS  # contract topic -> its value columns


# --- decoding one topic's payloads ----------------------------------------------------------


@dataclass(frozen=True)
class Codec:
    """rosbags' CDR (de)serialisation of a bag's types: AnyReader's (types from the bag), or
    the Jazzy typestore's (MCAP files read chunk by chunk: the contract's types)."""

    deserialize: Callable[[bytes, str], Any]
    serialize: Callable[[Any, str], Any]

    @classmethod
    def of(cls, reader: AnyReader | None) -> Codec:
        if reader is None:
            return cls(TYPESTORE.deserialize_cdr, TYPESTORE.serialize_cdr)
        return cls(reader.deserialize, reader.typestore.serialize_cdr)


def deserialize(codec: Codec, raw: bytes, msgtype: str, topic: str) -> Any:
    """One message of ``topic``; a message rosbags cannot decode is a damaged bag."""
    try:
        return codec.deserialize(raw, msgtype)
    except read_errors() as err:
        raise BagDamagedError(f"a {topic} message cannot be decoded ({err})") from err


class TopicDecoder:
    """Decodes one contract topic's payloads in bulk, learning their layouts as they come."""

    def __init__(self, topic: str, codec: Codec) -> None:
        self.topic = topic
        self.msgtype = c.TOPICS[topic].msgtype
        self.width = len(NAMES[topic])
        self.codec = codec
        self._layouts: dict[int, list[Layout]] = {}
        self._probes: dict[int, int] = {}  # message length -> layouts tried

    def _deserialize(self, raw: bytes) -> Any:
        return deserialize(self.codec, raw, self.msgtype, self.topic)

    def _learn(self, raw: bytes) -> Layout | None:
        """A new layout from ``raw``, if one can be found (and tries are left: messages whose
        bytes vary beyond their values, e.g. padding not zeroed, are decoded one by one)."""
        known = self._layouts.setdefault(len(raw), [])
        tried = self._probes.get(len(raw), 0)
        if len(known) >= MAX_LAYOUTS or tried >= MAX_PROBES:
            return None
        self._probes[len(raw)] = tried + 1
        layout = find_layout(self.topic, raw, self._deserialize(raw), self.codec.serialize)
        if layout is not None:
            known.append(layout)
        return layout

    def decode(self, payloads: NDArray[np.uint8], log_ns: NDArray[np.int64]) -> Rows:
        """Messages of one length, payloads (n, length): by layout where one fits (known
        ones first, then one learnt from the first message left), else one by one."""
        n, length = payloads.shape
        t = cast(NDArray[np.float64], log_ns * 1e-9)  # (numpy types int64 * float as floating)
        values = np.empty((n, self.width))
        todo = np.ones(n, dtype=bool)
        layouts = iter(self._layouts.get(length, []))
        left = np.arange(n)
        while len(left):
            layout = next(layouts, None) or self._learn(payloads[left[0]].tobytes())
            if layout is None:
                break
            ok, stamps, vals = decode(layout, payloads if len(left) == n else payloads[left])
            good = left[ok]
            values[good] = vals[ok]
            if stamps is not None:
                t[good] = stamps[ok]
            todo[good] = False
            left = left[~ok]
        for i in left.tolist():
            msg = self._deserialize(payloads[i].tobytes())
            t[i], values[i] = message_time(msg, int(log_ns[i])), message_values(self.topic, msg)
        return Rows(t, log_ns, values)

    def decode_raws(self, raws: Sequence[bytes], log_ns: Sequence[int]) -> Rows:
        """Separate messages (any lengths), in their order."""
        logs = np.array(log_ns, dtype=np.int64)
        lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
        parts, where = [], []
        for length in np.unique(lengths).tolist():
            idx = np.flatnonzero(lengths == length)
            buf = b"".join([raws[i] for i in idx.tolist()])
            payloads = np.frombuffer(buf, dtype=np.uint8).reshape(len(idx), length)
            parts.append(self.decode(payloads, logs[idx]))
            where.append(idx)
        return in_order(parts, where)


def in_order(parts: Sequence[Rows], where: Sequence[NDArray[np.int64]]) -> Rows:
    """Rows decoded in groups put back in the order of their positions ``where``."""
    rows = Rows.join(parts)
    if len(parts) == 1:
        return rows
    return rows.take(np.argsort(np.concatenate(where), kind="stable"))


def diagnostic_rows(codec: Codec, raws: Iterable[bytes], log_ns: Iterable[int]) -> list[
    DiagnosticRow
]:  # fmt: skip
    """The statuses of /diagnostics messages (few: 1 Hz and on change), deserialised."""
    out = []
    for raw, ns in zip(raws, log_ns, strict=True):
        msg = deserialize(codec, raw, DIAGNOSTICS_TYPE, DIAGNOSTICS_TOPIC)
        t = message_time(msg, ns)
        for s in msg.status:
            level = s.level if isinstance(s.level, int) else ord(s.level)
            values = tuple((kv.key, kv.value) for kv in s.values)
            out.append(DiagnosticRow(t, level, s.name, s.message, s.hardware_id, values))
    return out


# --- opening ---------------------------------------------------------------------------------

STORAGE_SUFFIXES = tuple(EXTENSIONS.values())


def _repair_hint(path: Path) -> str:
    return f"run `repair {path}` to rebuild it"


def _check_mcap(file: Path, bag: Path) -> None:
    """An MCAP file starts and ends with the magic; a crash leaves no end (no summary)."""
    size = file.stat().st_size
    with file.open("rb") as stream:
        head = stream.read(8)
        stream.seek(max(0, size - 8))
        tail = stream.read(8)
    if head != MCAP_MAGIC:
        raise BagDamagedError(f"{bag}: {file.name} is not an MCAP file (corrupt)")
    if size < 16 or tail != MCAP_MAGIC:
        raise BagDamagedError(
            f"{bag}: {file.name} is truncated (no MCAP summary: the recorder was killed?); "
            + _repair_hint(bag)
        )


def _listed_files(path: Path) -> list[Path] | None:
    """The storage files metadata.yaml lists (None if it cannot say: AnyReader will)."""
    try:
        meta = load_yaml((path / "metadata.yaml").read_text(encoding="utf-8"))
        names = meta["rosbag2_bagfile_information"]["relative_file_paths"]
        return [path / str(name) for name in names]
    except (OSError, UnicodeError, yaml.YAMLError, KeyError, TypeError):
        return None


def check_bag_path(path: Path) -> None:
    """Refuse, with one clear line, what AnyReader would fail on obscurely."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_file():
        if path.suffix == ".mcap":
            _check_mcap(path, path)
        return
    if not (path / "metadata.yaml").is_file():
        if any(p.suffix in STORAGE_SUFFIXES for p in path.iterdir()):
            raise BagDamagedError(
                f"{path}: no metadata.yaml (the recording did not finish: killed?); "
                + _repair_hint(path)
            )
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml, no .mcap or .db3 file)")
    for file in _listed_files(path) or []:
        if not file.is_file():
            raise BagDamagedError(f"{path}: {file.name}, listed in metadata.yaml, is missing")
        if file.suffix == ".mcap":
            _check_mcap(file, path)


def contract_namespaces(topics: Iterable[str]) -> list[str]:
    """Namespaces under which the bag holds contract topics (``/deva`` for /deva/joint_states)."""
    found = set()
    for topic in topics:
        namespace, _, name = topic.rpartition("/")
        if name in c.TOPICS:
            found.add(namespace or "/")
    return sorted(found)


def choose_namespace(found: Sequence[str], wanted: str | None, path: Path) -> str:
    """``wanted`` if the bag has it; by default the only namespace, else /deva."""
    listed = ", ".join(found)
    if not found:
        raise BagContentError(f"{path}: no deva_ros topics (none of {', '.join(c.TOPICS)})")
    if wanted is not None:
        namespace = "/" + wanted.strip("/") if wanted.strip("/") else "/"
        if namespace not in found:
            raise BagContentError(f"{path}: no topics under {namespace} (the bag has {listed})")
        return namespace
    if len(found) == 1:
        return found[0]
    if c.NAMESPACE in found:
        return c.NAMESPACE
    raise BagContentError(f"{path}: several namespaces ({listed}): choose one with --namespace")


# --- reading, batch by batch ----------------------------------------------------------------


def _mine(row: DiagnosticRow, namespace: str) -> bool:
    """A status of this namespace's nodes (hardware_id is the node's namespace)."""
    return row.hardware_id == namespace or row.name.startswith(namespace.rstrip("/") + "/")


@contextmanager
def _no_gc() -> Iterator[None]:
    """The cyclic garbage collector paused: reading allocates many short-lived objects, and
    collections triggered by them cost as much as the decoding."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@dataclass
class BagStream:
    """An open bag: what it holds, and its contract topics of one namespace batch by batch."""

    path: Path
    reader: AnyReader | None  # None: MCAP files read chunk by chunk (``summaries``)
    namespace: str
    namespaces: list[str]  # every namespace with contract topics
    counts: dict[str, int]  # contract topic -> messages the bag's index announces
    other_topics: dict[str, int] = field(default_factory=dict)  # topic -> message count
    notes: list[str] = field(default_factory=list)  # what was skipped, and why
    wanted: frozenset[str] | None = None  # contract topics (and 'diagnostics') read; None: all
    summaries: list[tuple[Path, records.Summary]] = field(default_factory=list)
    _decoders: dict[str, TopicDecoder] = field(default_factory=dict)

    @property
    def codec(self) -> Codec:
        return Codec.of(self.reader)

    @property
    def bulk(self) -> bool:
        """Read from MCAP chunks (else through AnyReader)."""
        return self.reader is None

    def _decoder(self, name: str) -> TopicDecoder:
        if name not in self._decoders:
            self._decoders[name] = TopicDecoder(name, self.codec)
        return self._decoders[name]

    def _kind(self, topic: str, msgtype: str) -> str | None:
        """The contract topic name a connection feeds, 'diagnostics', or None."""
        namespace, _, name = topic.rpartition("/")
        if (namespace or "/") == self.namespace and name in c.TOPICS:
            return name if msgtype == c.TOPICS[name].msgtype else None
        if topic == DIAGNOSTICS_TOPIC and msgtype == DIAGNOSTICS_TYPE:
            return "diagnostics"
        return None

    def _read(self, topic: str, msgtype: str) -> str | None:
        """What a connection feeds among the topics to read (None: skip it)."""
        kind = self._kind(topic, msgtype)
        return kind if self.wanted is None or kind in self.wanted else None

    def batches(self) -> Iterator[Batch]:
        """The batches in reading order; per topic, each batch in log-time order. A file
        that cannot be read gives a BagDamagedError."""
        source = self._chunks() if self.reader is None else self._blocks()
        single = len(self.namespaces) == 1
        with _no_gc():
            while True:
                try:
                    batch = next(source, None)
                except BagError as err:
                    raise type(err)(f"{self.path}: {err}") from err
                except read_errors() as err:
                    raise BagDamagedError(
                        f"{self.path}: cannot read the bag ({_first_line(err)})"
                    ) from err
                if batch is None:
                    return
                if not single:
                    batch.diagnostics = [r for r in batch.diagnostics if _mine(r, self.namespace)]
                yield batch

    def _blocks(self) -> Iterator[Batch]:
        """Through AnyReader (any storage), BLOCK messages at a time."""
        assert self.reader is not None
        kinds = {conn.id: self._read(conn.topic, conn.msgtype) for conn in self.reader.connections}
        chosen = [conn for conn in self.reader.connections if kinds[conn.id]]
        pending: dict[str, tuple[list[bytes], list[int]]] = {}
        count, last = 0, 0
        for conn, log_ns, raw in self.reader.messages(connections=chosen):
            raws, logs = pending.setdefault(kinds[conn.id], ([], []))  # type: ignore[arg-type]  # a chosen connection has a kind (str, not None)
            raws.append(raw)
            logs.append(log_ns)
            count, last = count + 1, log_ns
            if count >= BLOCK:
                yield self._batch(pending, last)
                pending, count = {}, 0
        yield self._batch(pending, 2**63 - 1)

    def _batch(self, pending: dict[str, tuple[list[bytes], list[int]]], watermark: int) -> Batch:
        rows, diagnostics = {}, []
        for kind, (raws, logs) in pending.items():
            if kind == "diagnostics":
                diagnostics = diagnostic_rows(self.codec, raws, logs)
            else:
                rows[kind] = self._decoder(kind).decode_raws(raws, logs)
        return Batch(rows, diagnostics, watermark)

    def _chunks(self) -> Iterator[Batch]:
        """From the MCAP files, in file order, CHUNKS_PER_BATCH chunks at a time."""
        plan = []
        for k, (file, summary) in enumerate(self.summaries):
            kinds = {cid: self._read(*spec) for cid, spec in summary.channels.items()}
            for chunk in summary.chunks:
                if not chunk.indexes or any(kinds.get(cid) for cid in chunk.indexes):
                    plan.append((k, file, chunk, kinds))
        starts = [chunk.start for _, _, chunk, _ in plan] + [2**63 - 1]
        watermarks = np.minimum.accumulate(starts[::-1])[::-1][1:].tolist()
        gathered = _Gathered()
        for i, (k, file, index, kinds) in enumerate(plan):
            with file.open("rb") as stream:  # (a file open per chunk: ~10 us, the chunk ~1 ms)
                gathered.add(records.read_chunk(stream, index), kinds)
            last = i + 1 == len(plan) or plan[i + 1][0] != k
            if last or len(gathered.chunks) >= CHUNKS_PER_BATCH:
                yield gathered.batch(self, kinds, watermarks[i], k)
                gathered = _Gathered()
        if not plan:
            yield Batch({}, [], 2**63 - 1)


CHUNKS_PER_BATCH = 16  # MCAP chunks (1 MiB each from rosbags) decoded together


class _Gathered:
    """A few chunks read, to be decoded together: per (topic, length) one decoding each."""

    def __init__(self) -> None:
        self.chunks: list[records.Chunk] = []

    def add(self, chunk: records.Chunk, kinds: dict[int, str | None]) -> None:
        wanted = {cid: v for cid, v in chunk.messages.items() if kinds.get(cid) is not None}
        self.chunks.append(records.Chunk(chunk.data, wanted))

    def batch(self, stream: BagStream, kinds: dict[int, str | None], watermark: int,
              file: int) -> Batch:  # fmt: skip
        """The gathered messages decoded: per topic in reading order (chunk by chunk, each by
        log time, ties in file order: as rosbags reads a chunk)."""
        joined, numbers = records.join(self.chunks)
        groups: dict[tuple[str, int], list[tuple[Any, ...]]] = {}
        for cid, (logs, offsets) in joined.messages.items():
            kind = kinds[cid]
            for where, payloads in records.payloads(joined, cid):
                group = groups.setdefault((kind, payloads.shape[1]), [])  # type: ignore[arg-type]  # read channels have a kind (str, not None)
                group.append((numbers[cid][where], logs[where], offsets[where], payloads))
        parts: dict[str, list[tuple[Rows, Any]]] = {}
        statuses: list[tuple[Any, list[bytes]]] = []
        for (kind, _), group in groups.items():
            rank = [np.concatenate([g[j] for g in group]) for j in range(3)]
            payloads = group[0][3] if len(group) == 1 else np.concatenate([g[3] for g in group])
            order = _reading_order(*rank)
            if order is not None:
                rank, payloads = [r[order] for r in rank], payloads[order]
            if kind == "diagnostics":
                statuses.append((rank, [row.tobytes() for row in payloads]))
                continue
            parts.setdefault(kind, []).append((stream._decoder(kind).decode(payloads, rank[1]),
                                               rank))  # fmt: skip
        out = {}
        for kind, found in parts.items():
            rows = Rows.join([rows for rows, _ in found])
            if len(found) > 1:  # several channels or lengths: merged in reading order
                rank = [np.concatenate([r[j] for _, r in found]) for j in range(3)]
                rows = rows.take(np.lexsort((rank[2], rank[1], rank[0])))
            out[kind] = rows
        diagnostics = []
        if statuses:
            rank = [np.concatenate([r[j] for r, _ in statuses]) for j in range(3)]
            raws = [raw for _, group in statuses for raw in group]
            order = np.lexsort((rank[2], rank[1], rank[0])).tolist()
            diagnostics = diagnostic_rows(
                stream.codec, [raws[i] for i in order], rank[1][order].tolist()
            )
        return Batch(out, diagnostics, watermark, file)


def _reading_order(numbers: NDArray[np.int64], logs: NDArray[np.int64],
                   offsets: NDArray[np.int64]) -> NDArray[np.int64] | None:  # fmt: skip
    """The order by (chunk, log time, offset), or None when the messages are in it."""
    dn, dl, do = np.diff(numbers), np.diff(logs), np.diff(offsets)
    if np.all((dn > 0) | ((dn == 0) & ((dl > 0) | ((dl == 0) & (do > 0))))):
        return None
    return np.lexsort((offsets, logs, numbers))


def _mcap_files(path: Path) -> list[Path] | None:
    """The bag's MCAP files in order when all of it can be read chunk by chunk (MCAP storage,
    no per-message compression), else None."""
    if path.is_file():
        return [path] if path.suffix == ".mcap" else None
    try:
        meta = load_yaml((path / "metadata.yaml").read_text(encoding="utf-8"))
        info = meta["rosbag2_bagfile_information"]
        files = [path / str(name) for name in info["relative_file_paths"]]
        per_message = info.get("compression_mode") == "message"
    except (OSError, UnicodeError, yaml.YAMLError, KeyError, TypeError):
        return None
    if per_message or not files or any(f.suffix != ".mcap" for f in files):
        return None
    return files


@contextmanager
def open_bag(
    path: Path, namespace: str | None = None, topics: Iterable[str] | None = None
) -> Iterator[BagStream]:
    """Open a bag (a rosbag2 folder, or an .mcap file) for the contract topics of one
    namespace (see :func:`choose_namespace`), all or only ``topics`` (contract names, and
    'diagnostics'); errors of reading it become BagErrors. MCAP files are opened from their
    summaries (channels, counts, chunks), anything else with rosbags' AnyReader."""
    check_bag_path(path)
    with _opening(path):
        files = _mcap_files(path)
        if files is None:
            from rosbags.highlevel import AnyReader

            reader = AnyReader([path], default_typestore=TYPESTORE)
            reader.open()
            connections = [
                (conn.topic, conn.msgtype, conn.msgcount) for conn in reader.connections
            ]
            summaries: list[tuple[Path, records.Summary]] = []
        else:
            reader, summaries = None, []
            for file in files:
                with file.open("rb") as stream:
                    summaries.append((file, records.read_summary(stream)))
            connections = _connections(summaries)
    try:
        with _opening(path):
            opened = _stream(path, reader, connections, namespace, topics, summaries)
        yield opened
    finally:
        if reader is not None:
            reader.close()


@contextmanager
def _opening(path: Path) -> Iterator[None]:
    """Errors of opening a bag as BagErrors naming it."""
    try:
        yield
    except BagError as err:
        if str(err).startswith(str(path)):
            raise
        raise type(err)(f"{path}: {err}") from err
    except read_errors() as err:
        raise BagDamagedError(f"{path}: cannot read the bag ({_first_line(err)})") from err


def _connections(summaries: Sequence[tuple[Path, records.Summary]]) -> list[tuple[str, str, int]]:
    """(topic, type, messages) of the files' channels, one per topic and type."""
    counts: dict[tuple[str, str], int] = {}
    for _, summary in summaries:
        for cid, key in summary.channels.items():
            counts[key] = counts.get(key, 0) + summary.counts.get(cid, 0)
    return [(topic, msgtype, n) for (topic, msgtype), n in counts.items()]


def _stream(path: Path, reader: AnyReader | None, connections: list[tuple[str, str, int]],
            namespace: str | None, topics: Iterable[str] | None,
            summaries: list[tuple[Path, records.Summary]]) -> BagStream:  # fmt: skip
    """The stream of a bag with these connections (topic, type, messages)."""
    found = contract_namespaces(topic for topic, _, _ in connections)
    chosen = choose_namespace(found, namespace, path)
    wanted = None if topics is None else frozenset(topics)
    stream = BagStream(path, reader, chosen, found, {}, wanted=wanted, summaries=summaries)
    for topic, msgtype, count in connections:
        kind = stream._kind(topic, msgtype)
        if kind is not None and kind != "diagnostics":
            stream.counts[kind] = stream.counts.get(kind, 0) + count
        elif kind is None:
            space, _, name = topic.rpartition("/")
            if (space or "/") == chosen and name in c.TOPICS:
                stream.notes.append(f"{topic}: type {msgtype} skipped (not the contract's)")
            stream.other_topics[topic] = stream.other_topics.get(topic, 0) + count
    return stream


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


# --- whole columns ---------------------------------------------------------------------------


class ColumnStore:
    """A topic's decoded rows (t, log time, columns), appended block by block into arrays
    sized for the count the bag announces (grown if more arrive): no second copy."""

    def __init__(self, width: int, expected: int) -> None:
        self.n = 0
        self.t = np.empty(max(expected, 1))
        self.logs = np.empty(len(self.t), dtype=np.int64)
        self.columns = [np.empty(len(self.t)) for _ in range(width)]
        self.files: list[tuple[int, int]] = []  # (file, first row) where a file's rows start

    def _grow(self, size: int) -> None:
        def grown(a: NDArray[Any]) -> NDArray[Any]:
            out = np.empty(size, dtype=a.dtype)
            out[: self.n] = a[: self.n]
            return out

        self.t, self.logs = grown(self.t), grown(self.logs)
        self.columns = [grown(column) for column in self.columns]

    def append(self, t: NDArray[np.float64], values: NDArray[np.float64],
               logs: NDArray[np.int64], file: int = 0) -> None:  # fmt: skip
        """Rows t (n,), values (n, width), log times (n,) from bag file ``file``."""
        end = self.n + len(t)
        if end > len(self.t):
            self._grow(max(end, 2 * len(self.t)))
        if not self.files or self.files[-1][0] != file:
            self.files.append((file, self.n))
        self.t[self.n : end], self.logs[self.n : end] = t, logs
        for j, column in enumerate(self.columns):
            column[self.n : end] = values[:, j]
        self.n = end

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.int64], list[NDArray[np.float64]]]:
        """t, log times and columns of the rows stored (views)."""
        n = self.n
        return self.t[:n], self.logs[:n], [column[:n] for column in self.columns]

    def log_order(self) -> NDArray[np.int64] | None:
        """The order that sorts each file's rows by log time (stable: as AnyReader reads
        them), or None when they are in that order already."""
        _, logs, _ = self.arrays()
        if not np.any(np.diff(logs) < 0):
            return None
        files = np.zeros(self.n, dtype=np.int64)
        for file, first in self.files:
            files[first:] = file
        return np.lexsort((logs, files))


@dataclass
class BagData:
    """A bag's contract topics of one namespace, as columns."""

    path: Path
    namespace: str
    namespaces: list[str]  # every namespace with contract topics
    topics: dict[str, Series]  # contract topic -> 't' [s] (stamp, else log time) and NAMES
    log_ns: dict[str, NDArray[np.int64]]  # contract topic -> log (record) times [ns]
    diagnostics: list[DiagnosticRow] = field(default_factory=list)  # of this namespace
    other_topics: dict[str, int] = field(default_factory=dict)  # topic -> message count
    notes: list[str] = field(default_factory=list)  # what was skipped, and why


def _share_times(topics: dict[str, Series]) -> None:
    """Let the newest topic use an equal earlier topic's 't' array (one copy in memory)."""
    *earlier, newest = topics.values()
    for other in earlier:
        if len(other["t"]) == len(newest["t"]) and np.array_equal(other["t"], newest["t"]):
            newest["t"] = other["t"]
            return


def _series(name: str, store: ColumnStore, bulk: bool) -> tuple[Series, NDArray[np.int64]]:
    """A topic's series ('t' and its columns, sorted by t) and log times (read order)."""
    t, logs, columns = store.arrays()
    order = store.log_order() if bulk else None
    if order is not None:
        t, logs, columns = t[order], logs[order], [column[order] for column in columns]
    if np.any(np.diff(t) < 0):
        by_t = np.argsort(t, kind="stable")
        t, columns = t[by_t], [column[by_t] for column in columns]
    return {"t": t} | dict(zip(NAMES[name], columns, strict=True)), logs


def read_bag(
    path: Path, namespace: str | None = None, topics: Iterable[str] | None = None
) -> BagData:
    """Read the contract topics of one namespace (see :func:`choose_namespace`) and the
    /diagnostics of a bag (a rosbag2 folder, or an .mcap file) into whole columns; with
    ``topics``, only those (contract names, and 'diagnostics')."""
    with open_bag(path, namespace, topics) as stream:
        stores: dict[str, ColumnStore] = {}
        diagnostics: list[DiagnosticRow] = []
        for batch in stream.batches():
            for name, rows in batch.rows.items():
                if name not in stores:
                    stores[name] = ColumnStore(len(NAMES[name]), stream.counts.get(name, 0))
                stores[name].append(rows.t, rows.values, rows.log_ns, batch.file)
            diagnostics += batch.diagnostics
        data = BagData(path, stream.namespace, stream.namespaces, {}, {}, diagnostics,
                       stream.other_topics, stream.notes)  # fmt: skip
        for name in NAMES:
            if name in stores and stores[name].n:
                data.topics[name], data.log_ns[name] = _series(name, stores[name], stream.bulk)
                _share_times(data.topics)
    if not data.topics:
        raise BagContentError(f"{path}: no messages on the {data.namespace} topics")
    return data


def read_topics(
    path: Path, namespace: str = c.NAMESPACE, topics: Iterable[str] | None = None
) -> dict[str, Series]:
    """Per contract topic found in the bag (all, or ``topics``): 't' [s] and its values by
    column name."""
    return read_bag(path, namespace, topics).topics


class Aligned(Mapping[str, NDArray[np.float64]]):
    """Every column sampled at the times of one base topic: the latest value at or before
    each base time (NaN before a topic's first message, and for topics the bag lacks).
    Columns are gathered when asked for, so a long bag is not copied column by column."""

    def __init__(self, topics: Mapping[str, Series], base: str = "plant_state") -> None:
        if base not in topics:
            raise BagContentError(f"the bag has no {base} topic")
        self.topics, self.base = topics, base
        self.t = topics[base]["t"]
        self._owner = {name: topic for topic, names in NAMES.items() for name in names}
        self._index: dict[str, NDArray[np.int64] | None] = {}
        self._gathered: dict[str, NDArray[np.float64]] = {}  # read-only, reused

    def index(self, topic: str) -> NDArray[np.int64] | None:
        """Row of ``topic`` in effect at each base time (-1: none yet); None: same times."""
        if topic not in self._index:
            t = self.topics[topic]["t"]
            same = t is self.t or (len(t) == len(self.t) and np.array_equal(t, self.t))
            self._index[topic] = (
                None if same else np.searchsorted(t, self.t + 1e-12, side="right") - 1
            )
        return self._index[topic]

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        if name == "t":
            return self.t
        topic = self._owner[name]
        if topic in self.topics and self.index(topic) is None:
            return self.topics[topic][name]
        if name not in self._gathered:
            self._gathered[name] = self._gather(topic, name)
            self._gathered[name].flags.writeable = False
        return self._gathered[name]

    def _gather(self, topic: str, name: str) -> NDArray[np.float64]:
        if topic not in self.topics:
            return np.full(len(self.t), np.nan)
        idx = self.index(topic)
        assert idx is not None
        picked = self.topics[topic][name][np.clip(idx, 0, None)]
        picked[idx < 0] = np.nan
        return picked

    def __iter__(self) -> Iterator[str]:
        yield "t"
        for names in NAMES.values():
            yield from names

    def __len__(self) -> int:
        return 1 + len(self._owner)


def aligned_columns(topics: dict[str, Series], base: str = "plant_state") -> Series:
    """One row per message of ``base``; every other topic contributes its latest value at or
    before that time (NaN before its first message, or for a topic the bag lacks)."""
    return {name: np.array(values) for name, values in Aligned(topics, base).items()}
