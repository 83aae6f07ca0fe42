"""Read contract bags (from ``sim``, ``bringup`` or the recorder) into columns, fast.

Opening is checked first, so a missing path, a bag a crash left without ``metadata.yaml`` or
MCAP summary, and garbage give one clear :class:`BagError` each. Messages come from rosbags'
``AnyReader``; their CDR bytes are decoded in blocks with numpy (the float64 fields sit at
fixed byte offsets once a topic's layout is known, found by serialising a probe message), so a
1-hour 1 kHz bag costs little more than iterating it. A message whose bytes do not match its
topic's layout is deserialised one by one: the result is the same either way.
"""

from __future__ import annotations

import gc
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Rosbag1ReaderError
from rosbags.rosbag2.errors import ReaderError as Rosbag2ReaderError
from rosbags.serde import SerdeError

from deva_ros import contract as c
from deva_ros.bag.repair import MAGIC as MCAP_MAGIC
from deva_ros.bag.writer import EXTENSIONS, TYPESTORE
from deva_ros.contract import (
    DIAGNOSTICS_TOPIC,
    DIAGNOSTICS_TYPE,
    Layout,
    decode_block,
    find_layout,
    message_time,
    message_values,
)
from deva_ros.errors import BagError

Series = dict[str, NDArray[np.float64]]

BLOCK = 32768  # messages per topic decoded at once

# What rosbags raises on a damaged file (beyond its own error classes).
READ_ERRORS = (
    AnyReaderError, Rosbag1ReaderError, Rosbag2ReaderError, SerdeError, OSError, ValueError,
    AssertionError, struct.error, EOFError, LookupError, ArithmeticError, MemoryError,
)  # fmt: skip


class BagDamagedError(BagError):
    """The bag is corrupt or truncated (``repair BAG`` may make it readable)."""


class BagContentError(BagError):
    """The bag reads, but lacks the topics (or the namespace) that were asked for."""


NAMES = c.COLUMNS  # contract topic -> its value columns


# --- per-topic accumulation ------------------------------------------------------------------

MAX_LAYOUTS = 4  # layouts learnt per message length (beyond: one by one)


class ColumnStore:
    """A topic's decoded rows (t, log time, columns), appended block by block into arrays
    sized for the count the bag announces (grown if more arrive): no second copy."""

    def __init__(self, width: int, expected: int) -> None:
        self.n = 0
        self.t = np.empty(max(expected, 1))
        self.logs = np.empty(len(self.t), dtype=np.int64)
        self.columns = [np.empty(len(self.t)) for _ in range(width)]

    def _grow(self, size: int) -> None:
        def grown(a: NDArray[Any]) -> NDArray[Any]:
            out = np.empty(size, dtype=a.dtype)
            out[: self.n] = a[: self.n]
            return out

        self.t, self.logs = grown(self.t), grown(self.logs)
        self.columns = [grown(column) for column in self.columns]

    def append(self, t: NDArray[np.float64], values: NDArray[np.float64],
               logs: NDArray[np.int64]) -> None:  # fmt: skip
        """Rows t (n,), values (n, width), log times (n,)."""
        end = self.n + len(t)
        if end > len(self.t):
            self._grow(max(end, 2 * len(self.t)))
        self.t[self.n : end], self.logs[self.n : end] = t, logs
        for j, column in enumerate(self.columns):
            column[self.n : end] = values[:, j]
        self.n = end

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.int64], list[NDArray[np.float64]]]:
        """t, log times and columns of the rows stored (views)."""
        n = self.n
        return self.t[:n], self.logs[:n], [column[:n] for column in self.columns]


def deserialize(reader: AnyReader, raw: bytes, msgtype: str, topic: str) -> Any:
    """One message of ``topic``; a message rosbags cannot decode is a damaged bag."""
    try:
        return reader.deserialize(raw, msgtype)
    except READ_ERRORS as err:
        raise BagDamagedError(f"a {topic} message cannot be decoded ({err})") from err


class TopicDecoder:
    """Collects one contract topic's raw messages and decodes them block by block."""

    def __init__(self, topic: str, reader: AnyReader, expected: int = 0) -> None:
        self.topic = topic
        self.msgtype = c.TOPICS[topic].msgtype
        self.reader = reader
        self.raws: list[bytes] = []
        self.logs: list[int] = []
        self._layouts: dict[int, list[Layout]] = {}
        self._failed: set[bytes] = set()
        self._store = ColumnStore(len(NAMES[topic]), expected)

    def _deserialize(self, raw: bytes) -> Any:
        return deserialize(self.reader, raw, self.msgtype, self.topic)

    def _learn(self, raw: bytes) -> Layout | None:
        """A new layout from ``raw``, if one can be found (and room is left)."""
        known = self._layouts.setdefault(len(raw), [])
        if len(known) >= MAX_LAYOUTS or raw in self._failed:
            return None
        layout = find_layout(
            self.topic, raw, self._deserialize(raw), self.reader.typestore.serialize_cdr
        )
        if layout is None:
            self._failed.add(raw)
            return None
        known.append(layout)
        return layout

    def flush(self) -> None:
        """Decode the collected messages into a block of columns."""
        raws, n = self.raws, len(self.raws)
        if not n:
            return
        logs = np.array(self.logs, dtype=np.int64)
        t, values = logs * 1e-9, np.empty((n, len(NAMES[self.topic])))
        todo = np.ones(n, dtype=bool)
        lengths = np.fromiter(map(len, raws), dtype=np.int64, count=n)
        for length in np.unique(lengths):
            self._decode_length(int(length), lengths, raws, todo, t, values)
        for i in np.flatnonzero(todo):
            msg = self._deserialize(raws[i])
            t[i], values[i] = message_time(msg, int(logs[i])), message_values(self.topic, msg)
        self._store.append(t, values, logs)
        self.raws.clear()
        self.logs.clear()

    def _decode_length(
        self, length: int, lengths: NDArray[np.int64], raws: list[bytes],
        todo: NDArray[np.bool_], t: NDArray[np.float64], values: NDArray[np.float64],
    ) -> None:  # fmt: skip
        """Vectorised decoding of the messages of one length, layout after layout."""
        layouts = iter(self._layouts.get(length, []))
        while True:
            idx = np.flatnonzero((lengths == length) & todo)
            if not len(idx):
                return
            layout = next(layouts, None) or self._learn(raws[idx[0]])
            if layout is None:
                return
            ok, stamps, vals = decode_block(layout, [raws[i] for i in idx])
            good = idx[ok]
            values[good] = vals[ok]
            if stamps is not None:
                t[good] = stamps[ok]
            todo[good] = False

    @property
    def has_data(self) -> bool:
        """Whether any message was collected."""
        return bool(self.raws or self._store.n)

    def result(self) -> tuple[Series, NDArray[np.int64]]:
        """The topic's series ('t' [s] and its columns, sorted by t) and its log times [ns]."""
        self.flush()
        t, logs, columns = self._store.arrays()
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, columns = t[order], [column[order] for column in columns]
        return {"t": t} | dict(zip(NAMES[self.topic], columns, strict=True)), logs


@dataclass(frozen=True)
class DiagnosticRow:
    """One DiagnosticStatus of a /diagnostics message."""

    t: float  # s, the array's stamp
    level: int  # 0 OK, 1 WARN, 2 ERROR, 3 STALE
    name: str
    message: str
    hardware_id: str


class DiagnosticsDecoder:
    """Collects /diagnostics messages (few: 1 Hz and on change) and deserialises them."""

    def __init__(self, reader: AnyReader) -> None:
        self.reader = reader
        self.raws: list[bytes] = []
        self.logs: list[int] = []
        self.rows: list[DiagnosticRow] = []

    def flush(self) -> None:
        for raw, log_ns in zip(self.raws, self.logs, strict=True):
            msg = deserialize(self.reader, raw, DIAGNOSTICS_TYPE, DIAGNOSTICS_TOPIC)
            t = message_time(msg, log_ns)
            for s in msg.status:
                level = s.level if isinstance(s.level, int) else ord(s.level)
                self.rows.append(DiagnosticRow(t, level, s.name, s.message, s.hardware_id))
        self.raws.clear()
        self.logs.clear()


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
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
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


# --- reading ---------------------------------------------------------------------------------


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


def _mine(row: DiagnosticRow, namespace: str) -> bool:
    """A status of this namespace's nodes (hardware_id is the node's namespace)."""
    return row.hardware_id == namespace or row.name.startswith(namespace.rstrip("/") + "/")


def _share_times(topics: dict[str, Series]) -> None:
    """Let the newest topic use an equal earlier topic's 't' array (one copy in memory)."""
    *earlier, newest = topics.values()
    for other in earlier:
        if len(other["t"]) == len(newest["t"]) and np.array_equal(other["t"], newest["t"]):
            newest["t"] = other["t"]
            return


@contextmanager
def _no_gc() -> Iterator[None]:
    """The cyclic garbage collector paused: the loop allocates millions of short-lived tuples,
    and collections triggered by them cost as much as the rest of the decoding."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _collect(reader: AnyReader, namespace: str, data: BagData) -> None:
    """Iterate the bag once, handing every message's bytes to its topic's decoder."""
    wanted = {c.full_name(name, namespace): name for name in c.TOPICS}
    decoders: dict[int, TopicDecoder | DiagnosticsDecoder] = {}
    by_topic: dict[str, TopicDecoder] = {}
    diagnostics = DiagnosticsDecoder(reader)
    expected: dict[str, int] = {}  # messages per topic, as the bag's index announces
    for conn in reader.connections:
        expected[conn.topic] = expected.get(conn.topic, 0) + conn.msgcount
    for conn in reader.connections:
        name = wanted.get(conn.topic)
        if name is not None and conn.msgtype == c.TOPICS[name].msgtype:
            if name not in by_topic:
                by_topic[name] = TopicDecoder(name, reader, expected[conn.topic])
            decoders[conn.id] = by_topic[name]
        elif conn.topic == DIAGNOSTICS_TOPIC and conn.msgtype == DIAGNOSTICS_TYPE:
            decoders[conn.id] = diagnostics
        else:
            if name is not None:
                data.notes.append(
                    f"{conn.topic}: type {conn.msgtype} skipped (not the contract's)"
                )
            data.other_topics[conn.topic] = data.other_topics.get(conn.topic, 0) + conn.msgcount
    chosen = [conn for conn in reader.connections if conn.id in decoders]
    with _no_gc():
        for conn, log_ns, raw in reader.messages(connections=chosen):
            decoder = decoders[conn.id]
            decoder.raws.append(raw)
            decoder.logs.append(log_ns)
            if len(decoder.raws) >= BLOCK:
                decoder.flush()
    for name, decoder in by_topic.items():
        if decoder.has_data:
            data.topics[name], data.log_ns[name] = decoder.result()
            _share_times(data.topics)
    diagnostics.flush()
    single = len(data.namespaces) == 1
    data.diagnostics = [r for r in diagnostics.rows if single or _mine(r, namespace)]


def read_bag(path: Path, namespace: str | None = None) -> BagData:
    """Read the contract topics of one namespace (see :func:`choose_namespace`) and the
    /diagnostics of a bag (a rosbag2 folder, or an .mcap file)."""
    check_bag_path(path)
    try:
        with AnyReader([path], default_typestore=TYPESTORE) as reader:
            found = contract_namespaces(conn.topic for conn in reader.connections)
            chosen = choose_namespace(found, namespace, path)
            data = BagData(path, chosen, found, {}, {})
            _collect(reader, chosen, data)
    except BagError as err:
        if str(err).startswith(str(path)):
            raise
        raise type(err)(f"{path}: {err}") from err
    except READ_ERRORS as err:
        raise BagDamagedError(f"{path}: cannot read the bag ({_first_line(err)})") from err
    if not data.topics:
        raise BagContentError(f"{path}: no messages on the {chosen} topics")
    return data


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def read_topics(path: Path, namespace: str = c.NAMESPACE) -> dict[str, Series]:
    """Per contract topic found in the bag: 't' [s] and its values by column name."""
    return read_bag(path, namespace).topics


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
