"""Named findings: where a run's loop was not tracking, with their time spans.

Computed from a run's columns (``sim``'s, or a bag's aligned ones; names of
``contract.COLUMNS``), one sample per control period:

- ``divergence``: |delta| reaches STROKE_FRACTION of d (the films' stroke), or the error's
  envelope keeps growing (by GROWTH over GROWTH_WINDOWS windows in a row, to over MIN_GROWN);
- ``limit cycle``: a sustained oscillation of a voltage command: it reverses on more than
  half the periods with steps over CYCLE_STEP of V_max, for CYCLE_WINDOWS windows or more
  (e.g. the 1 V <-> 10 kV bang-bang of a loop beyond its sampled-data bound);
- ``saturation``: in a segment of constant reference, impedance and force, after it settled
  (``analysis.metrics.settle_time``), the inputs are saturated (the law had no admissible
  input: an input clipped at its cap, or at u_min where no raise helps; without the
  controller's report, a command at V_max) on more than SATURATED_FRACTION of the periods.
  One input at u_min under an admissibility raise is no saturation: Eq 28 still holds there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.metrics import (
    CAP_TOLERANCE,
    SATURATED_FRACTION,
    SEGMENT_SIGNALS,
    constant_segments,
    saturated_periods,
    settle_time,
)

Array = NDArray[np.float64]

WINDOW = 0.1  # s, analysis window
STROKE_FRACTION = 0.9
GROWTH, GROWTH_WINDOWS, MIN_GROWN = 3.0, 4, 1e-3  # -, windows, m
CYCLE_STEP, CYCLE_WINDOWS = 0.02, 3  # fraction of V_max, windows


@dataclass(frozen=True)
class Finding:
    """One finding: its kind, time span [s] (from the run's first sample) and what was seen."""

    kind: str  # "divergence", "limit cycle" or "saturation"
    t_start: float
    t_end: float
    detail: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_start", float(self.t_start))
        object.__setattr__(self, "t_end", float(self.t_end))

    @property
    def text(self) -> str:
        return f"{self.kind} from {self.t_start:.3f} s to {self.t_end:.3f} s: {self.detail}"


def spans(flags: NDArray[np.bool_], min_length: int = 1) -> list[tuple[int, int]]:
    """[start, end) index ranges of the runs of True at least ``min_length`` long."""
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b - a >= min_length]


def merge_close(ranges: list[tuple[int, int]], gap: int) -> list[tuple[int, int]]:
    """Ranges closer than ``gap`` samples merged into one."""
    out: list[tuple[int, int]] = []
    for a, b in ranges:
        if out and a - out[-1][1] < gap:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


def _windows(n: int, size: int) -> list[slice]:
    return [slice(a, min(a + size, n)) for a in range(0, n - size + 1, size)]


def divergence(t: Array, delta: Array, e: Array, d: float, size: int) -> list[Finding]:
    """|delta| near the stroke limit; a growing error envelope."""
    out = []
    for a, b in merge_close(spans(np.abs(delta) >= STROKE_FRACTION * d), size):
        peak = float(np.max(np.abs(delta[a:b])))
        out.append(Finding("divergence", t[a], t[b - 1],
                           f"|delta| up to {peak * 1e3:.2f} mm, the stroke limit d = "
                           f"{d * 1e3:g} mm"))  # fmt: skip
    windows = _windows(len(t), size)
    env = np.array([np.ptp(e[w]) for w in windows])
    grows = np.zeros(len(env), dtype=bool)
    grows[1:] = env[1:] > env[:-1] * GROWTH ** (1.0 / GROWTH_WINDOWS)
    for a, b in spans(grows, GROWTH_WINDOWS):
        if env[b - 1] > MIN_GROWN and env[b - 1] > GROWTH * env[a - 1]:
            out.append(Finding("divergence", t[windows[a - 1].start], t[windows[b - 1].stop - 1],
                               f"error envelope grew from {env[a - 1] * 1e3:.3g} mm to "
                               f"{env[b - 1] * 1e3:.3g} mm"))  # fmt: skip
    return out


def limit_cycles(t: Array, volts: Array, v_max: float, size: int) -> list[Finding]:
    """Sustained oscillations of the commands ``volts`` (n, 2) [V]."""
    out = []
    dv = np.diff(volts, axis=0)
    big = np.abs(dv) > CYCLE_STEP * v_max
    reverse = np.zeros_like(big)
    reverse[1:] = (dv[1:] * dv[:-1] < 0.0) & big[1:] & big[:-1]
    windows = _windows(len(dv), size)
    cycling = np.array([reverse[w].any(axis=1).mean() > 0.5 for w in windows], dtype=bool)
    for a, b in spans(cycling, CYCLE_WINDOWS):
        rows = slice(windows[a].start, windows[b - 1].stop + 1)
        low, high = float(np.min(volts[rows])), float(np.max(volts[rows]))
        at_caps = " (between u_min and the cap)" if high >= v_max * (1 - CAP_TOLERANCE) else ""
        out.append(Finding("limit cycle", t[rows.start], t[rows.stop - 1],
                           f"voltage commands swinging between {low:.0f} V and {high:.0f} V "
                           f"period by period{at_caps}"))  # fmt: skip
    return out


def saturation(columns: Mapping[str, Array], mass: float, v_max: float) -> list[Finding]:
    """Settled segments saturated on more than SATURATED_FRACTION of their periods (adjacent
    ones merged)."""
    t = columns["t"]
    if not all(n in columns for n in SEGMENT_SIGNALS):
        return []
    force = columns.get("plant_F_int", columns.get("force_measured"))
    signals = [columns[n] for n in SEGMENT_SIGNALS] + ([force] if force is not None else [])
    sat = saturated_periods(columns, v_max)
    hits: list[tuple[int, int]] = []
    for a, b in constant_segments(signals, 20):
        b_a, S_a = float(columns["b_command"][a]), float(columns["S_d_command"][a])
        settle = settle_time(mass, b_a, S_a)
        j = int(np.searchsorted(t[a:b], t[a] + settle)) + a if math.isfinite(settle) else b
        if b - j >= 10 and sat[j:b].mean() > SATURATED_FRACTION:
            hits.append((j, b))
    merged: list[list[int]] = []
    for a, b in hits:
        if merged and sat[merged[-1][1] : a].all():  # nothing but saturation between
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [Finding("saturation", t[a], t[b - 1],
                    f"inputs saturated on {100 * sat[a:b].mean():.0f} % of the settled periods "
                    f"(no admissible input within the caps): the error is not Eq 28's")
            for a, b in merged]  # fmt: skip


def findings(
    columns: Mapping[str, Array], *, d: float, v_max: float, mass: float
) -> list[Finding]:
    """Every finding of a run, by start time; d [m], V_max [V] and m [kg] of the controller's
    model. Times from the run's first sample."""
    t = np.asarray(columns["t"], dtype=float)
    if len(t) < 3:
        return []
    t = t - t[0]
    shifted = {**columns, "t": t}
    size = max(3, round(WINDOW / float(np.median(np.diff(t)))))
    delta = columns.get("plant_delta")
    if delta is None or not np.isfinite(delta).any():
        delta = columns["delta_measured"]
    e = delta - columns["delta_d"]
    volts = np.column_stack([columns["V1_command"], columns["V2_command"]])
    out = (divergence(t, np.nan_to_num(delta), np.nan_to_num(e), d, size)
           + limit_cycles(t, np.nan_to_num(volts), v_max, size)
           + saturation(shifted, mass, v_max))  # fmt: skip
    return sorted(out, key=lambda f: (f.t_start, f.kind))


def findings_text(found: list[Finding]) -> str:
    """The findings, one per line ('findings: none' when there are none)."""
    if not found:
        return "findings: none (the loop tracked)"
    return "\n".join(["findings (the loop was not tracking):", *(f"  {f.text}" for f in found)])
