"""What a bag read yields, decoded: a topic's rows, /diagnostics statuses and the batches they
come in (numpy only: the analysis imports these without the readers)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class Rows:
    """Decoded messages of one topic: stamps t [s] (header stamp, else log time), log times
    [ns] and the topic's columns, values shape (n, columns)."""

    t: NDArray[np.float64]
    log_ns: NDArray[np.int64]
    values: NDArray[np.float64]

    @classmethod
    def join(cls, parts: Sequence[Rows]) -> Rows:
        """The rows of ``parts`` one after the other."""
        if len(parts) == 1:
            return parts[0]
        return cls(
            np.concatenate([p.t for p in parts]),
            np.concatenate([p.log_ns for p in parts]),
            np.concatenate([p.values for p in parts]),
        )

    def take(self, order: NDArray[np.int64]) -> Rows:
        """The rows in ``order``."""
        return Rows(self.t[order], self.log_ns[order], self.values[order])

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class DiagnosticRow:
    """One DiagnosticStatus of a /diagnostics message."""

    t: float  # s, the array's stamp
    level: int  # 0 OK, 1 WARN, 2 ERROR, 3 STALE
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()  # its key-value pairs (e.g. kind, counts)

    def value(self, key: str, default: str = "") -> str:
        return next((v for k, v in self.values if k == key), default)


@dataclass
class Batch:
    """The messages read together (a chunk, or a block of AnyReader's stream): per contract
    topic its rows, the /diagnostics statuses, and the watermark: every message logged before
    it [ns] has been read (the stream is complete up to there)."""

    rows: dict[str, Rows]
    diagnostics: list[DiagnosticRow]
    watermark: int
    file: int = 0  # index of the bag file the messages come from
