"""Faults, /diagnostics events, and the rate and gaps of each recorded topic."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros.bag.reader import DiagnosticRow

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
GAP_FACTOR = 1.5  # an interval longer than this many median periods is a gap
MAX_LISTED = 20  # events listed in full (all are counted)
KINDS = ("lifecycle", "watchdog", "breakdown", "stale", "reject", "refused", "infeasible",
         "disabled")  # fmt: skip


def plant_faults(t: NDArray[np.float64], fault: NDArray[np.float64]) -> dict[str, Any] | None:
    """Supply trips from plant_state's fault flag: onsets, time faulted, first onset [s]."""
    if not np.isfinite(fault).any():
        return None
    on = fault > 0.5
    onsets = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    if len(on) and on[0]:
        onsets = np.concatenate(([0], onsets))
    return {
        "onsets": len(onsets),
        "faulted_fraction": float(np.mean(on)),
        "first_onset": float(t[onsets[0]] - t[0]) if len(onsets) else None,
    }


def _kind(message: str, name: str) -> str:
    text = f"{name} {message}".lower()
    return next((k for k in KINDS if k in text), "other")


def diagnostic_events(rows: Sequence[DiagnosticRow], t0: float) -> dict[str, Any]:
    """Each status turning non-OK or changing its message while non-OK (per status name),
    and every change of a managed node's 'NODE: lifecycle' status (its transitions, OK ones
    too), with its kind (lifecycle, watchdog, breakdown, stale, ...), counted by kind and
    level."""
    last: dict[str, tuple[int, str]] = {}
    events = []
    for row in rows:
        before = last.get(row.name, (0, ""))
        last[row.name] = (row.level, row.message)
        changed = (row.level, row.message) != before
        if changed and (row.level or row.name.endswith(": lifecycle")):
            events.append({
                "t": row.t - t0, "name": row.name, "level": LEVELS.get(row.level, str(row.level)),
                "message": row.message, "kind": _kind(row.message, row.name),
            })  # fmt: skip
    counts: dict[str, int] = {}
    for event in events:
        counts[event["kind"]] = counts.get(event["kind"], 0) + 1
    return {
        "statuses": len(rows),
        "events": len(events),
        "by_kind": counts,
        "by_level": {
            level: sum(e["level"] == level for e in events) for level in ("WARN", "ERROR", "STALE")
        },
        "listed": events[:MAX_LISTED],
    }


def topic_rates(log_ns: Mapping[str, NDArray[np.int64]]) -> dict[str, dict[str, Any]]:
    """Per topic, from the log (record) times: messages, mean rate [Hz], median period [s],
    the longest interval [s] and when, gaps (intervals > 1.5 median periods) and the
    messages they are worth (interval / median period - 1, rounded)."""
    out = {}
    start = min((int(v[0]) for v in log_ns.values() if len(v)), default=0)
    for topic, times in log_ns.items():
        times = np.sort(times)
        n = len(times)
        entry: dict[str, Any] = {"messages": n}
        if n > 1:
            dt = np.diff(times) * 1e-9
            median = float(np.median(dt))
            gap = dt > GAP_FACTOR * median if median > 0 else np.zeros(len(dt), dtype=bool)
            k = int(np.argmax(dt))
            entry |= {
                "rate_hz": (n - 1) / (float(times[-1] - times[0]) * 1e-9)
                if times[-1] > times[0] else None,
                "median_period": median,
                "max_interval": float(dt[k]),
                "max_interval_at": float(times[k] - start) * 1e-9,
                "gaps": int(gap.sum()),
                "missing_estimate": int(np.sum(np.rint(dt[gap] / median) - 1)) if median else 0,
            }  # fmt: skip
        out[topic] = entry
    return out
