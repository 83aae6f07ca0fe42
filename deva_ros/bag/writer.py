"""Write rosbag2 bags (MCAP by default) of the contract's topics, with QoS and definitions."""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from deva_ros.contract import TOPICS, QosSpec, RosbagsKit, full_name
from deva_ros.errors import BagError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
KIT = RosbagsKit(TYPESTORE)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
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


class ContractBagWriter:
    """A bag for the contract's topics of one namespace; use as a context manager."""

    def __init__(self, path: Path, *, storage: str = "mcap", namespace: str = "/deva") -> None:
        if storage not in STORAGES:
            raise BagError(f"storage: must be one of {', '.join(STORAGES)}, got {storage!r}")
        if path.exists():
            raise BagError(f"{path}: already exists; refusing to overwrite a bag")
        self.path = path
        self.namespace = namespace
        self._writer = Writer(
            path, version=Writer.VERSION_LATEST, storage_plugin=STORAGES[storage]
        )
        self._connections: dict[str, Any] = {}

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

    def write_raw(self, topic: str, log_ns: int, data: bytes) -> None:
        """Write an already serialised (CDR) message of contract topic ``topic``."""
        self._writer.write(self._connections[topic], log_ns, data)
