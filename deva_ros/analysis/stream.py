"""A bag's topics aligned to one base topic, window by window, in bounded memory.

The batches of ``bag.reader.BagStream`` arrive in log-time order. Each base row (a message of
the base topic, by its stamp t) gets every other topic's latest value at or before t (NaN
before that topic's first message), as ``bag.reader.Aligned`` does for whole columns. A base
row is released once the stream is complete for it: every message logged up to LAG after its
stamp has been read (the watermark), so a message stamped before t but logged up to LAG later
still counts. Only what later rows need stays buffered. Windows carry CONTEXT rows of their
neighbours on each side, so that derivatives and running medians near a window's edges equal
those of the whole series.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.bag.rows import Batch, Rows

Array = NDArray[np.float64]
LAG = 1.0  # s a message may be logged after its stamp and still be aligned in its place
CONTEXT = 3  # neighbour rows on each side of a window (np.gradient + a 5-sample median)
WINDOW = 16384  # base rows released at once (at least; the last window may be shorter)
ALIGN_TOLERANCE = 1e-12  # s: a stamp this much after the base time still counts as "at"


@dataclass
class Window:
    """Aligned rows: ``left`` context rows, the core rows, ``right`` context rows. Columns by
    name ('t' and every contract column); ``held`` the voltage command in effect just before
    each row (V1_command, V2_command: what drove the plant up to t)."""

    columns: dict[str, Array]
    held: dict[str, Array]
    left: int
    right: int
    first: int  # index of the first core row in the whole run

    def core(self, name: str) -> Array:
        """Column ``name`` over the core rows."""
        values = self.columns[name]
        return values[self.left : len(values) - self.right]

    @property
    def size(self) -> int:
        """Number of core rows."""
        return len(self.columns["t"]) - self.left - self.right


class _Buffer:
    """One topic's rows not yet passed by the released base rows, sorted by stamp, plus the
    latest row at or before the last release (what the next rows start from)."""

    def __init__(self, width: int) -> None:
        self.t = np.zeros(0)
        self.values = np.zeros((0, width))
        self.late = 0  # rows that arrived stamped before rows already released

    def add(self, rows: Rows, released: float) -> None:
        self.late += int(np.count_nonzero(rows.t < released))
        t = np.concatenate((self.t, rows.t))
        values = np.concatenate((self.values, rows.values))
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, values = t[order], values[order]
        self.t, self.values = t, values

    def at(self, times: Array, strict: bool = False) -> tuple[NDArray[np.int64], Array]:
        """Row index in effect at each time (-1: none yet) and the values (NaN where none):
        the latest row stamped at or before the time (``strict``: before it)."""
        if strict:
            idx = np.searchsorted(self.t, times, side="left") - 1
        else:
            idx = np.searchsorted(self.t, times + ALIGN_TOLERANCE, side="right") - 1
        values = self.values[np.clip(idx, 0, None)] if len(self.t) else np.empty((len(idx), 0))
        if len(self.t):
            values[idx < 0] = np.nan
        return idx, values

    def drop_before(self, t: float) -> None:
        """Forget rows no longer needed by base rows from time t on (keep the latest row
        before t: it is still in effect at t)."""
        keep = max(int(np.searchsorted(self.t, t, side="left")) - 1, 0)
        if keep:
            self.t, self.values = self.t[keep:], self.values[keep:]


@dataclass
class Aligner:
    """Aligns the batches of a bag to ``base`` (a contract topic), window by window."""

    base: str
    window: int = WINDOW
    _buffers: dict[str, _Buffer] = field(default_factory=dict)
    _pending: Rows | None = None  # base rows not yet released, sorted by t
    _tail: dict[str, Array] | None = None  # the last CONTEXT rows released (left context)
    _held_tail: dict[str, Array] | None = None
    _released: float = -np.inf  # stamp of the last base row released
    _count: int = 0  # base rows released so far (core)
    late_base: int = 0  # base rows that arrived stamped before rows already released

    def __post_init__(self) -> None:
        self._buffers = {name: _Buffer(len(c.COLUMNS[name])) for name in c.COLUMNS}

    @property
    def late(self) -> dict[str, int]:
        """Per topic: rows that arrived after rows stamped later had been aligned."""
        out = {name: b.late for name, b in self._buffers.items() if b.late and name != self.base}
        return out | ({self.base: self.late_base} if self.late_base else {})

    def feed(self, batch: Batch) -> Iterator[Window]:
        """Take a batch in; the windows it completes."""
        for name, rows in batch.rows.items():
            if name == self.base:
                self.late_base += int(np.count_nonzero(rows.t < self._released))
                self._pending = _merge(self._pending, rows)
            else:
                self._buffers[name].add(rows, self._released)
        ready_before = batch.watermark * 1e-9 - LAG
        yield from self._release(ready_before, final=False)

    def finish(self) -> Iterator[Window]:
        """The windows left at the end of the bag."""
        yield from self._release(np.inf, final=True)

    def _release(self, before: float, *, final: bool) -> Iterator[Window]:
        pending = self._pending
        while pending is not None and len(pending):
            ready = len(pending) if final else int(np.searchsorted(pending.t, before, "left"))
            hold = 0 if final else CONTEXT  # kept as right context, released next time
            if ready - hold < (1 if final else self.window):
                break
            rows = pending.take(np.arange(min(ready, hold + self.window * 2)))
            core = len(rows) - hold
            yield self._window(rows, core, len(rows) - core)
            pending = pending.take(np.arange(core, len(pending)))
        self._pending = pending

    def _window(self, rows: Rows, core: int, right: int) -> Window:
        """The window of the first ``core`` of ``rows`` (the rest: right context)."""
        names = c.COLUMNS[self.base]
        columns: dict[str, Array] = {"t": rows.t}
        columns |= {name: rows.values[:, j] for j, name in enumerate(names)}
        for topic, buffer in self._buffers.items():
            if topic != self.base:
                _, values = buffer.at(rows.t)
                for j, name in enumerate(c.COLUMNS[topic]):
                    columns[name] = values[:, j] if values.shape[1] else np.full(len(rows), np.nan)
        _, held = self._buffers["voltage_command"].at(rows.t, strict=True)
        held_columns = {
            name: held[:, j] if held.shape[1] else np.full(len(rows), np.nan)
            for j, name in enumerate(c.COLUMNS["voltage_command"])
        }
        left = 0
        if self._tail is not None:
            left = len(self._tail["t"])
            columns = {k: np.concatenate((self._tail[k], v)) for k, v in columns.items()}
            held_columns = {
                k: np.concatenate((self._held_tail[k], v))  # type: ignore[index]  # _held_tail is set with _tail
                for k, v in held_columns.items()
            }
        window = Window(columns, held_columns, left, right, self._count)
        end = left + core
        self._tail = {k: v[max(left, end - CONTEXT) : end] for k, v in columns.items()}
        self._held_tail = {k: v[max(left, end - CONTEXT) : end] for k, v in held_columns.items()}
        self._count += core
        self._released = float(rows.t[core - 1])
        for buffer in self._buffers.values():
            buffer.drop_before(float(self._tail["t"][0]))
        return window


def _merge(pending: Rows | None, rows: Rows) -> Rows:
    """Base rows pending and new ones, sorted by stamp (stable)."""
    merged = rows if pending is None else Rows.join([pending, rows])
    if np.any(np.diff(merged.t) < 0):
        merged = merged.take(np.argsort(merged.t, kind="stable"))
    return merged
