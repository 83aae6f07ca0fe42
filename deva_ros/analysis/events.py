"""/diagnostics events: statuses turning non-OK, by kind and level."""

from __future__ import annotations

from collections.abc import Sequence

from deva_ros.analysis.results import DiagnosticEvent, DiagnosticsResult
from deva_ros.bag.rows import DiagnosticRow

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
MAX_LISTED = 20  # events listed in full (all are counted)
# the kind of an event: the status's own `kind` value (deva_ros nodes set it: supply, refused,
# control, recorder, traffic, lifecycle), refined for the states a user looks for; statuses of
# other nodes (no kind) by their text
KINDS = ("lifecycle", "watchdog", "breakdown", "stale", "reject", "refused", "infeasible",
         "disabled")  # fmt: skip
REFINED = {  # kind -> (word in the message, finer kind)
    "supply": (("watchdog", "watchdog"), ("breakdown", "breakdown")),
    "control": (("stale", "stale"), ("disabled", "disabled"), ("admissible", "infeasible")),
}


def _kind(row: DiagnosticRow) -> str:
    kind = row.value("kind")
    text = row.message.lower()
    if kind:
        return next((fine for word, fine in REFINED.get(kind, ()) if word in text), kind)
    return next((k for k in KINDS if k in f"{row.name} {text}".lower()), "other")


def diagnostic_events(rows: Sequence[DiagnosticRow], t0: float) -> DiagnosticsResult:
    """Each status turning non-OK or changing its message while non-OK (per status name),
    and every change of a managed node's 'NODE: lifecycle' status (its transitions, OK ones
    too), with its kind (lifecycle, watchdog, breakdown, stale, ...), counted by kind and
    level."""
    last: dict[str, tuple[int, str]] = {}
    events: list[DiagnosticEvent] = []
    for row in rows:
        before = last.get(row.name, (0, ""))
        last[row.name] = (row.level, row.message)
        changed = (row.level, row.message) != before
        if changed and (row.level or row.name.endswith(": lifecycle")):
            level = LEVELS.get(row.level, str(row.level))
            events.append(DiagnosticEvent(row.t - t0, row.name, level, row.message, _kind(row)))
    counts: dict[str, int] = {}
    for event in events:
        counts[event.kind] = counts.get(event.kind, 0) + 1
    return DiagnosticsResult(
        statuses=len(rows),
        events=len(events),
        by_kind=counts,
        by_level={
            level: sum(e.level == level for e in events) for level in ("WARN", "ERROR", "STALE")
        },
        listed=events[:MAX_LISTED],
    )
