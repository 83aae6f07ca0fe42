"""/diagnostics events: statuses turning non-OK, by kind and level."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from deva_ros.bag.reader import DiagnosticRow

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
MAX_LISTED = 20  # events listed in full (all are counted)
KINDS = ("watchdog", "breakdown", "stale", "reject", "refused", "infeasible", "disabled")


def _kind(message: str, name: str) -> str:
    text = f"{name} {message}".lower()
    return next((k for k in KINDS if k in text), "other")


def diagnostic_events(rows: Sequence[DiagnosticRow], t0: float) -> dict[str, Any]:
    """Each status turning non-OK or changing its message while non-OK (per status name),
    with its kind (watchdog, breakdown, stale, ...), counted by kind and level."""
    last: dict[str, tuple[int, str]] = {}
    events = []
    for row in rows:
        before = last.get(row.name, (0, ""))
        last[row.name] = (row.level, row.message)
        if row.level and (row.level, row.message) != before:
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
