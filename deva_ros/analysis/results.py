"""What ``analyze`` reports, as types: one frozen dataclass per section of its metrics (SI
units, names as in MODEL.md), :class:`Metrics` holding them all, and :func:`json_ready`, the
one place that turns them into the JSON of NAME_metrics.json and ``--json``.

JSON of a dataclass: its fields in declaration order (the keys, in that order), nested
results as objects, NaN and infinities as null; a field marked :data:`FLAT` merges its fields
into the parent's object (none when it is None), one marked :data:`OPTIONAL` is left out when
None; an object with a ``to_json()`` method gives its own (``losses.LossReport``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from deva_ros.analysis.findings import Finding
    from deva_ros.analysis.losses import LossReport

FLAT = {"json": "flat"}  # field metadata: merged into the parent's JSON object
OPTIONAL = {"json": "optional"}  # field metadata: left out of the JSON when None


def json_ready(value: Any) -> Any:
    """``value`` as JSON types (see the module docs)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if hasattr(value, "to_json"):
            return json_ready(value.to_json())
        out: dict[str, Any] = {}
        for f in dataclasses.fields(value):
            x, kind = getattr(value, f.name), f.metadata.get("json")
            if kind == "flat":
                out |= json_ready(x) if x is not None else {}
            elif x is not None or kind != "optional":
                out[f.name] = json_ready(x)
        return out
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# --- statistics ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorStats:
    """RMS and largest magnitude of a quantity's finite samples (its unit; None without a
    finite sample)."""

    rms: float | None
    max_abs: float | None
    samples: int  # finite samples


@dataclass(frozen=True)
class Spread:
    """Extremes, mean and percentiles of a quantity's finite samples (its unit)."""

    min: float | None
    mean: float | None
    p50: float | None
    p95: float | None
    max: float | None


# --- sections of analysis.metrics ------------------------------------------------------------


@dataclass(frozen=True)
class TrackingResult:
    """e = delta - delta_d [m]."""

    source: str  # the column delta was read from (plant_delta or delta_measured)
    stats: ErrorStats = field(metadata=FLAT)


@dataclass(frozen=True)
class SegmentResult:
    """One segment of constant reference, impedance and force, after settling (Eq 28 at rest:
    S_d e_ss = F_int). Times [s] from the run's first sample."""

    t_start: float | None  # s
    t_end: float | None  # s
    settled_from: float | None  # s, first sample counted as settled
    delta_d: float | None  # m, the reference
    S_d: float  # N/m
    b: float  # N s/m
    F_int: float  # N, mean after settling
    e_ss: float  # m, mean e = delta - delta_d after settling
    F_int_over_S_d: float  # m, the e_ss Eq 28 predicts
    error: float  # m, e_ss - F_int / S_d
    rel_error: float | None  # (e_ss - F_int/S_d) / |F_int/S_d| (None: F_int/S_d ~ 0)
    drift: float  # m, mean e of the settled part's second half minus its first half's
    settled: bool  # |drift| within 1 % of F_int / S_d
    raised_fraction: float | None  # of the settled samples with S_c > S_d
    saturated_fraction: float  # of the settled samples with the inputs saturated
    saturated: bool  # saturated beyond SATURATED_FRACTION: e_ss is not Eq 28's


@dataclass(frozen=True)
class SteadyStateResult:
    """The segments of constant reference, impedance and force (analysis.metrics.SteadyState)."""

    segments: list[SegmentResult]
    too_short: int  # segments too short to settle
    worst_rel_error: float | None  # over settled, unsaturated segments


@dataclass(frozen=True)
class StiffnessResult:
    """Co-contraction raises: S_c = alpha (u1 + u2) [N/m] against S_d (MODEL.md §5)."""

    raised_fraction: float  # of the periods with S_c > S_d
    S_raised_fraction: float  # of the periods with the law's S > S_d
    S_c: Spread  # N/m
    max_raise: float | None  # N/m, largest S_c - S_d
    sigma_max: float | None  # largest admissibility sigma
    infeasible_periods: int  # periods without an admissible input


@dataclass(frozen=True)
class Range:
    """min and max [V] (None without a finite sample)."""

    min: float | None
    max: float | None


@dataclass(frozen=True)
class VoltageInput:
    """One input's commanded range [V] and the fractions of periods at u_min, V_max, 0 V."""

    min: float | None  # V
    max: float | None  # V
    at_u_min_fraction: float
    at_v_max_fraction: float
    at_zero_fraction: float
    supply: Range | None = field(default=None, metadata=OPTIONAL)  # V the supply gave (truth)


@dataclass(frozen=True)
class VoltagesResult:
    """The commanded voltages against the limits (Eq 31)."""

    u_min: float  # V^2
    v_max: float  # V
    V1: VoltageInput
    V2: VoltageInput
    either_at_u_min_fraction: float  # of the periods with an input at u_min


@dataclass(frozen=True)
class ObserverResult:
    """Estimate - truth of the state observer (Eq 22-24), analysis.metrics.OBSERVED's order."""

    delta: ErrorStats  # m
    delta_dot: ErrorStats  # m/s
    gamma1: ErrorStats  # N, the films' internal (viscoelastic) states gamma (Eq 14)
    gamma2: ErrorStats  # N
    F_ve: ErrorStats  # N


@dataclass(frozen=True)
class DobResult:
    """Disturbance observer (Eq 33-39): F_dist_hat - F_dist [N], and F_dist's size [N]."""

    active: bool  # F_dist_hat was ever nonzero
    error: ErrorStats  # N
    F_dist: ErrorStats  # N


@dataclass(frozen=True)
class FaultsResult:
    """Supply trips (plant_state's fault flag)."""

    onsets: int
    faulted_fraction: float  # of the plant_state samples
    first_onset: float | None  # s from the run's first sample


# --- the other sections ----------------------------------------------------------------------


@dataclass(frozen=True)
class FPLoop:
    """A segment of periodic motion (analysis.cycles; paper Fig 5)."""

    V1: float  # V (NaN: not an open-loop voltage set)
    V2: float  # V
    frequency_hz: float  # Hz
    cycles: int  # full cycles
    amplitude: float  # m, half the last cycle's peak-to-peak delta
    loop_area: float  # J, closed integral of F_int d(delta) of the last cycle
    loop_areas: list[float]  # J, every cycle's
    t_start: float  # s, the segment's start from the run's first sample


@dataclass(frozen=True)
class DiagnosticEvent:
    """A /diagnostics status turning non-OK, changing while non-OK, or a lifecycle change."""

    t: float  # s from the run's first sample
    name: str
    level: str  # OK, WARN, ERROR, STALE
    message: str
    kind: str  # lifecycle, watchdog, breakdown, stale, ... (analysis.events)


@dataclass(frozen=True)
class DiagnosticsResult:
    """The /diagnostics events of a run (analysis.events)."""

    statuses: int  # statuses read
    events: int
    by_kind: dict[str, int]
    by_level: dict[str, int]  # WARN, ERROR, STALE
    listed: list[DiagnosticEvent]  # the first MAX_LISTED


@dataclass(frozen=True)
class RateFigures:
    """A topic's log-time figures (two messages or more)."""

    rate_hz: float | None  # Hz, mean (None: all logged at once)
    median_period: float  # s
    max_interval: float  # s
    max_interval_at: float  # s, when it began, from the first log time of the bag
    gaps: int  # intervals over GAP_FACTOR median periods
    missing_estimate: int  # messages those gaps are worth


@dataclass(frozen=True)
class TopicRate:
    """A topic's messages and rate from its log times (analysis.rates)."""

    messages: int
    figures: RateFigures | None = field(default=None, metadata=FLAT)


@dataclass(frozen=True)
class LossFigures:
    """Messages missing by the gaps in a topic's header stamps (three messages or more)."""

    missing: int
    expected: int  # received + missing
    gaps: int
    out_of_order: int  # stamps earlier than the one before


@dataclass(frozen=True)
class StampLoss:
    """A topic's losses from its header stamps against its nominal rate (analysis.rates)."""

    received: int
    nominal_period: float | None  # s, median stamp interval
    figures: LossFigures | None = field(default=None, metadata=FLAT)


@dataclass(frozen=True)
class ControllerModel:
    """The controller model the metrics compare against (analysis.metrics.Model)."""

    mass: float  # kg
    alpha: float  # N/(m V^2)
    d: float  # m


@dataclass(frozen=True)
class Metrics:
    """Everything ``analyze`` found in a bag; None: the bag lacks what a section needs."""

    bag: str
    namespace: str
    namespaces: list[str]  # every namespace with contract topics
    base_topic: str  # the timeline the others are aligned to
    samples: int  # aligned samples
    start_time: float  # s, stamp of the first
    duration: float  # s
    model: ControllerModel
    tracking: TrackingResult | None
    steady_state: SteadyStateResult | None
    stiffness: StiffnessResult | None
    voltages: VoltagesResult | None
    observer: ObserverResult | None
    dob: DobResult | None
    hysteresis: list[FPLoop]
    faults: FaultsResult | None
    diagnostics: DiagnosticsResult
    topics: dict[str, TopicRate]  # by relative topic name
    losses: dict[str, StampLoss]
    findings: list[Finding]
    recording: LossReport | None  # end to end (a recorder or bringup bag; None: sim's)
    other_topics: dict[str, int]  # topics outside the contract: messages
    notes: list[str]
