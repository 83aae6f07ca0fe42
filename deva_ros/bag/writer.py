"""Write rosbag2 bags with rosbags: MCAP (default) or sqlite3, definitions and offered QoS
included, durable against a crash and optionally split into several files.

:class:`BagWriter` is rosbags' ``Writer`` plus what a recorder needs:

- ``flush()`` makes everything written so far survive a ``kill -9``: MCAP closes its pending
  chunk and flushes the file (rosbags alone keeps up to 1 MiB in memory), sqlite3 commits
  (rosbags alone commits only on close). What a crash leaves is then a bag whose last file has
  no MCAP summary and whose ``metadata.yaml`` may be missing or stale: ``repair`` rebuilds both
  (deva_ros/bag/repair.py).
- ``split_bytes`` / ``split_seconds`` start a new file (``NAME_1.mcap``, ...) when the current
  one reaches a size or a span of log time, like ``ros2 bag record --max-bag-size/-duration``;
  ``metadata.yaml`` is rewritten at every split, so finished files are listed at once.

Files are named ``NAME_K.EXT`` in the bag folder ``NAME``, as rosbag2 names them.
"""

from __future__ import annotations

import functools
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.writer import WriterError
from rosbags.typesys import Stores, get_typestore

from deva_ros import contract as c
from deva_ros.bag import records
from deva_ros.contract import TOPICS, QosSpec, RosbagsKit, full_name
from deva_ros.errors import BagError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
KIT = RosbagsKit(TYPESTORE)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
EXTENSIONS = {"mcap": ".mcap", "sqlite3": ".db3"}
COMPRESSIONS = ("none", "zstd")
_ZERO = QosTime(0, 0)


def rosbags_qos(spec: QosSpec) -> Qos:
    """The offered QoS profile of a publisher with this spec, as rosbag2 records it."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if spec.transient_local
        else QosDurability.VOLATILE,
        deadline=_ZERO,
        lifespan=_ZERO,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_ZERO,
        avoid_ros_namespace_conventions=False,
    )  # fmt: skip


def prepare_path(path: Path, overwrite: bool) -> None:
    """Refuse an existing ``path`` unless ``overwrite``; then remove it only if it is a bag
    (a folder with metadata.yaml or bag files), never anything else."""
    if not path.exists():
        return
    if not overwrite:
        raise BagError(f"{path}: already exists; refusing to overwrite (choose another name)")
    is_bag = path.is_dir() and any(
        p.name == "metadata.yaml" or p.suffix in EXTENSIONS.values() for p in path.iterdir()
    )
    if not is_bag:
        raise BagError(f"{path}: exists and is not a bag; not removing it")
    shutil.rmtree(path)


class _FileSlot:
    """What rosbags' storage writers take for a bag folder (they write ``path / f"{path.name}
    .EXT"``), naming the file ``FOLDER/STEM.EXT`` instead: several files in one bag."""

    def __init__(self, folder: Path, stem: str) -> None:
        self._folder = folder
        self.name = stem

    def __truediv__(self, other: str) -> Path:
        return self._folder / other


@dataclass
class FileStats:
    """Messages, log-time span [ns] of one file of the bag."""

    path: Path
    count: int = 0
    start: int = 2**63 - 1
    end: int = 0

    def add(self, ns: int) -> None:
        self.count += 1
        self.start = min(self.start, ns)
        self.end = max(self.end, ns)


class BagWriter(Writer):
    """rosbags' Writer with ``flush()``, splitting and a multi-file ``metadata.yaml``.

    Use as a context manager or ``open()`` / ``close()``; ``add_connection`` and ``write`` as in
    rosbags. ``storage`` is ``"mcap"`` or ``"sqlite3"``, ``compression`` ``"none"`` or
    ``"zstd"`` (MCAP: compressed chunks; sqlite3: compressed messages).
    """

    def __init__(
        self,
        path: Path,
        *,
        storage: str = "mcap",
        compression: str = "none",
        split_bytes: int = 0,
        split_seconds: float = 0.0,
        overwrite: bool = False,
    ) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage: must be one of {', '.join(STORAGES)}, got {storage!r}")
        if compression not in COMPRESSIONS:
            raise BagError(f"compression: must be one of {', '.join(COMPRESSIONS)}")
        prepare_path(path, overwrite)
        super().__init__(path, version=9, storage_plugin=STORAGES[storage])
        if compression == "zstd":
            mode = CompressionMode.STORAGE if storage == "mcap" else CompressionMode.MESSAGE
            self.set_compression(mode, CompressionFormat.ZSTD)
        self.storage_name = storage
        self.split_bytes = split_bytes
        self.split_ns = round(split_seconds * 1e9)
        self.files: list[FileStats] = []
        self._qos_text: dict[int, str] = {}

    # --- files ---------------------------------------------------------------------------

    def open(self) -> None:
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise BagError(f"{self.path}: already exists; refusing to overwrite") from None
        self._open_file()
        self._write_metadata()  # what repair needs to know if this process is killed

    def _open_file(self) -> None:
        stem = f"{self.path.name}_{len(self.files)}"
        slot: Any = _FileSlot(self.path, stem)
        self.storage = self.STORAGE_PLUGINS[self.storage_plugin](slot, self.compression_mode)
        self.files.append(FileStats(self.storage.path))
        types: set[str] = set()
        for conn in self.connections:  # every file carries all definitions and QoS
            if conn.msgtype not in types:
                self.storage.add_msgtype(conn)
                types.add(conn.msgtype)
            self.storage.add_connection(conn, self._qos_text[conn.id])

    def _close_file(self) -> None:
        assert self.storage is not None
        self.storage.close(self.version, self._metadata_text(inner=True))
        self.storage = None

    def split(self) -> None:
        """Finish the current file (complete, with its summary) and start the next one."""
        self._close_file()
        self._open_file()
        self._write_metadata()

    def add_connection(self, topic: str, msgtype: str, **kwargs: Any) -> Connection:
        try:
            conn = super().add_connection(topic, msgtype, **kwargs)
        except WriterError as err:
            raise BagError(f"{self.path}: {err}") from err
        self._qos_text[conn.id] = _qos_text(conn)
        return conn

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        current = self.files[-1]
        if current.count and self._split_due(current, timestamp):
            self.split()
            current = self.files[-1]
        super().write(connection, timestamp, data)
        current.add(timestamp)

    def write_rows(self, entries: Sequence[records.Entry]) -> None:
        """Rows of messages: row k writes message k of each (connection, log times [ns] (n,),
        payloads (n, L) bytes) entry, in entry order: the bag ``write`` would make message by
        message, built in bulk (MCAP without splitting; else message by message)."""
        if not entries or not len(entries[0][1]):
            return
        for conn, _, _ in entries:
            if conn not in self.connections:
                raise BagError(f"{self.path}: {conn.topic}: not a connection of this bag")
        if self.storage_name != "mcap" or self.split_bytes or self.split_ns:
            for k in range(len(entries[0][1])):
                for conn, logs, data in entries:
                    self.write(conn, int(logs[k]), data[k].data)
            return
        rows = records.Records(entries)
        records.write_rows(self.storage, rows)  # type: ignore[arg-type]  # storage is rosbags' MCAP writer here (checked above)
        for conn, _, _ in entries:
            self.counts[conn.id] += len(rows.logs) // len(entries)
        first, last = int(rows.logs.min()), int(rows.logs.max())
        self.min_timestamp = min(first, self.min_timestamp)
        self.max_timestamp = max(last, self.max_timestamp)
        current = self.files[-1]
        current.count += len(rows.logs)
        current.start, current.end = min(current.start, first), max(current.end, last)

    def _split_due(self, current: FileStats, timestamp: int) -> bool:
        if self.split_ns and timestamp - current.start >= self.split_ns:
            return True
        return bool(self.split_bytes) and self._file_bytes() >= self.split_bytes

    def _file_bytes(self) -> int:
        storage: Any = self.storage
        size: int  # (the storage plugins' internals are not typed)
        if self.storage_name == "mcap":
            size = storage.bio.tell() + storage.chunk.bio.tell()
        else:
            size = storage.path.stat().st_size
        return size

    def flush(self) -> None:
        """Make everything written so far survive a crash of this process (kill -9)."""
        storage: Any = self.storage
        if storage is None:
            return
        if self.storage_name == "mcap":
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        else:
            storage.conn.commit()

    def close(self) -> None:
        """Finish the last file and write metadata.yaml."""
        if self.storage is None:
            return
        self._close_file()
        self._write_metadata()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> Literal[False]:
        self.close()  # also on an exception: what was written stays readable
        return False

    # --- metadata ------------------------------------------------------------------------

    def _metadata(self) -> dict[str, Any]:
        files = [f for f in self.files if f.count or f is self.files[-1]]
        start = min((f.start for f in files if f.count), default=0)
        end = max((f.end for f in files if f.count), default=start)
        compressed = self.compression_mode == CompressionMode.MESSAGE
        return {
            "version": self.version,
            "storage_identifier": self.storage_name,
            "relative_file_paths": [f.path.name for f in files],
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(f.count for f in files),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": conn.topic,
                        "type": conn.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": dump_qos_v9(
                            conn.ext.offered_qos_profiles  # type: ignore[union-attr]  # a rosbag2 connection: this writer adds no other
                        ),
                        "type_description_hash": conn.digest,
                    },
                    "message_count": self.counts[conn.id],
                }
                for conn in self.connections
            ],
            "compression_format": "zstd" if compressed else "",
            "compression_mode": "message" if compressed else "",
            "files": [
                {
                    "path": f.path.name,
                    "starting_time": {"nanoseconds_since_epoch": f.start if f.count else 0},
                    "duration": {"nanoseconds": f.end - f.start if f.count else 0},
                    "message_count": f.count,
                }
                for f in files
            ],
            "custom_data": self.custom_data or None,
            "ros_distro": "jazzy",
        }

    def _metadata_text(self, *, inner: bool) -> str:
        info = self._metadata()
        return dump_yaml(info if inner else {"rosbag2_bagfile_information": info})

    def _write_metadata(self) -> None:
        write_atomic(self.metapath, self._metadata_text(inner=False))


def _qos_text(conn: Connection) -> str:
    """The offered QoS of a connection as rosbag2 stores it in the storage file."""
    return dump_yaml(dump_qos_v9(conn.ext.offered_qos_profiles)).strip()  # type: ignore[union-attr]  # rosbag2 connection


# libyaml's parser and emitter where PyYAML has them (same YAML, ~5x faster than Python's)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def dump_yaml(data: Any) -> str:
    """YAML as rosbag2's metadata is written (block style)."""
    text: str = yaml.dump(data, Dumper=_DUMPER, default_flow_style=False, sort_keys=False)
    return text


def load_yaml(text: str) -> Any:
    """A metadata.yaml's content (safe: plain data only)."""
    return yaml.load(text, Loader=_LOADER)


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` atomically (a reader never sees half a file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


PERIOD_BLOCK = 20_000  # periods encoded at once (a long run is never all in memory)


@functools.cache
def contract_layout(topic: str) -> c.Layout:
    """The byte layout of the builders' messages of a contract topic (rosbags' CDR)."""
    return c.layout_of(topic, KIT, TYPESTORE.serialize_cdr)


class ContractBagWriter:
    """A bag for the contract's topics of one namespace; use as a context manager."""

    def __init__(
        self, path: Path, *, storage: str = "mcap", namespace: str = "/deva",
        compression: str = "none",
    ) -> None:  # fmt: skip
        self.path = path
        self.namespace = namespace
        self._writer = BagWriter(path, storage=storage, compression=compression)
        self._connections: dict[str, Connection] = {}

    def __enter__(self) -> ContractBagWriter:
        self._writer.open()
        for topic in TOPICS.values():
            self._connections[topic.name] = self._writer.add_connection(
                full_name(topic.name, self.namespace),
                topic.msgtype,
                typestore=TYPESTORE,
                offered_qos_profiles=[rosbags_qos(topic.qos)],
            )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._writer.close()

    def write(self, topic: str, t: float, msg: Any) -> None:
        """Serialise and write a message of contract topic ``topic`` with log time t [s]."""
        conn = self._connections[topic]
        self._writer.write(conn, round(t * 1e9), TYPESTORE.serialize_cdr(msg, conn.msgtype))

    def connection(self, topic: str) -> Connection:
        """The bag connection of contract topic ``topic``."""
        return self._connections[topic]

    def write_rows(self, entries: Sequence[records.Entry]) -> None:
        """:meth:`BagWriter.write_rows` (payloads already encoded, e.g. by contract.encode)."""
        self._writer.write_rows(entries)

    def write_periods(
        self,
        t: NDArray[np.float64],
        columns: Mapping[str, NDArray[np.float64]],
        topics: Sequence[str],
        *,
        block: int = PERIOD_BLOCK,
    ) -> None:
        """One message per period k on each of ``topics`` (in this order within a period),
        stamped and logged at t[k] [s], carrying the ``columns`` named in contract.COLUMNS:
        the bag :meth:`write` makes from the builders' messages, encoded in bulk."""
        for a in range(0, len(t), block):
            tk = np.asarray(t[a : a + block], dtype=np.float64)
            logs = c.stamps_ns(tk)
            entries = []
            for name in topics:
                values = [np.asarray(v[a : a + block]) for v in c.columns_of(columns, name)]
                data = c.encode(contract_layout(name), tk, values)
                entries.append((self._connections[name], logs, data))
            self._writer.write_rows(entries)

    def write_raw(self, topic: str, log_ns: int, data: bytes) -> None:
        """Write an already serialised (CDR) message of contract topic ``topic``."""
        self._writer.write(self._connections[topic], log_ns, data)

    def flush(self) -> None:
        """Make what was written so far survive a crash."""
        self._writer.flush()
