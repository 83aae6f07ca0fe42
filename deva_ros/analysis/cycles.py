"""Force-position (FP) hysteresis loops of periodic motion (paper Fig 5, MODEL.md §7).

The force is F_int, what the load cell applies to move the output (with m = 0 it equals
F_ve + F_em, Eq 21); a cycle runs from one upward crossing of the position's mid-range to the
next, and its loop area, the closed integral of F d(delta) [J], is the energy the films
dissipate per cycle (positive = dissipative). Open-loop runs are split where the (piecewise
constant) voltage command changes, one curve per voltage set as in Fig 5.
"""

from __future__ import annotations

from collections.abc import Mapping
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.results import FPLoop
from deva_ros.sim.force_position import FPCurve, loop_area

Array = NDArray[np.float64]

MIN_AMPLITUDE = 1e-5  # m: smaller motion is not a cycle
BAND = 0.1  # crossing hysteresis, as a fraction of the amplitude (noise immunity)
MAX_PERIOD_SPREAD = 0.1  # cycles count as periodic when their periods agree to 10 %
MAX_VOLTAGE_SETS = 64  # more constant-voltage runs than this: closed loop, one segment
MIN_SEGMENT = 20  # samples


def closed_area(delta: Array, force: Array) -> float:
    """Loop area [J] of a cycle, closed from its last sample back to its first."""
    closing = 0.5 * (force[0] + force[-1]) * (delta[0] - delta[-1])
    return loop_area(delta, force) + float(closing)


def upward_crossings(x: Array) -> NDArray[np.int64]:
    """Indices where x rises through its mid-range: the first sample >= mid of each rise
    from below mid - band to above mid + band (a Schmitt trigger)."""
    lo, hi = np.nanmin(x), np.nanmax(x)
    mid, band = 0.5 * (lo + hi), BAND * 0.5 * (hi - lo)
    state = np.where(x < mid - band, -1, np.where(x > mid + band, 1, 0))
    decided = np.flatnonzero(state)
    if not len(decided):
        return np.zeros(0, dtype=np.int64)
    levels = state[decided]
    rises = decided[1:][(levels[1:] == 1) & (levels[:-1] == -1)]
    below = np.flatnonzero(x < mid)
    ups = below[np.searchsorted(below, rises) - 1] + 1
    # a run that starts (ends) inside the band on its way up starts (ends) a cycle
    first = [0] if levels[0] == 1 and state[0] == 0 and x[0] >= mid - band else []
    last = [len(x) - 1] if levels[-1] == -1 and x[-1] >= mid - band else []
    return np.concatenate((first, ups, last)).astype(np.int64)


def _segments(cols: Mapping[str, Array]) -> list[tuple[int, int, float, float]]:
    """(start, end, V1, V2) of each run of constant voltage command, or the whole run."""
    n = len(cols["t"])
    v1, v2 = cols.get("V1_command"), cols.get("V2_command")
    if v1 is None or v2 is None or not np.isfinite(v1).any():
        return [(0, n, float("nan"), float("nan"))]
    changes = np.flatnonzero((np.diff(v1) != 0) | (np.diff(v2) != 0)) + 1
    if len(changes) >= MAX_VOLTAGE_SETS:
        return [(0, n, float("nan"), float("nan"))]
    edges = [0, *changes.tolist(), n]
    return [(a, b, float(v1[a]), float(v2[a])) for a, b in pairwise(edges)]


def _curve(t: Array, delta: Array, force: Array, v1: float, v2: float,
           t_start: float) -> tuple[FPLoop, FPCurve] | None:  # fmt: skip
    """The cycles of one segment (starting ``t_start`` [s] into the run) and its curve; None
    when the motion is not periodic."""
    finite = np.isfinite(delta) & np.isfinite(force)
    if finite.sum() < MIN_SEGMENT:
        return None
    t, delta, force = t[finite], delta[finite], force[finite]
    if 0.5 * np.ptp(delta) < MIN_AMPLITUDE:
        return None
    ups = upward_crossings(delta)
    periods = np.diff(t[ups])
    if len(periods) < 2 or np.ptp(periods) > MAX_PERIOD_SPREAD * np.mean(periods):
        return None
    areas = [closed_area(delta[a : b + 1], force[a : b + 1]) for a, b in pairwise(ups)]
    a, b = int(ups[-2]), int(ups[-1])
    frequency = 1.0 / float(np.mean(periods))
    amplitude = float(0.5 * np.ptp(delta[a : b + 1]))
    loop = FPLoop(v1, v2, frequency, len(areas), amplitude, areas[-1], areas, t_start)
    curve = FPCurve(float(f"{frequency:.3g}"), v1, v2, amplitude, b - a, t[: b + 1] - t[0],
                    delta[: b + 1], force[: b + 1])  # fmt: skip
    return loop, curve


def fp_loops(
    cols: Mapping[str, Array], delta: Array, force: Array
) -> list[tuple[FPLoop, FPCurve]]:
    """One entry per segment with periodic motion: its FPLoop (V1, V2 [V], frequency [Hz],
    cycles, amplitude [m], the last cycle's loop area and every cycle's [J]) and an FPCurve
    of the segment up to its last full cycle (for plotting.plot_fp_curves)."""
    t = cols["t"]
    out = []
    for a, b, v1, v2 in _segments(cols):
        if b - a >= MIN_SEGMENT:
            found = _curve(t[a:b], delta[a:b], force[a:b], v1, v2, float(t[a] - t[0]))
            if found is not None:
                out.append(found)
    return out
