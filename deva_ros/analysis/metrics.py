"""Closed-loop metrics of a run, accumulated window by window (``analysis.stream``): memory does
not grow with the run's length.

Each section takes the aligned windows in order (:meth:`add`) and gives its figures at the end
(:meth:`result`, a type of ``analysis.results``; None where the bag lacks what the section
needs). Which recorded
column a section uses (the plant's truth or the measurement, ...) is decided from the topics
the bag holds (:class:`Sources`). Column names are those of ``contract.COLUMNS``.

Long because: the metric sections share the window protocol and its helpers; each section is
short.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.analysis.results import (
    DobResult,
    ErrorStats,
    FaultsResult,
    ObserverResult,
    Range,
    SegmentResult,
    Spread,
    SteadyStateResult,
    StiffnessResult,
    TrackingResult,
    VoltageInput,
    VoltagesResult,
)
from deva_ros.analysis.stream import Window
from deva_ros.control.params import ControllerParams

Array = NDArray[np.float64]

RAISE_TOLERANCE = 1e-6  # S_c > S_d (1 + this) counts as a raised stiffness
SATURATED_FRACTION = 0.01  # a settled segment saturated beyond this has no clean e_ss
CAP_TOLERANCE = 1e-6  # relative: a command within this of V_max is at the cap
SETTLE_TIME_CONSTANTS = 10.0  # settling = 10 slowest time constants of Eq 28 (e^-10 = 5e-5)
MIN_WINDOW = 10  # samples of a settled window
SEGMENT_SIGNALS = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command")
CHANGE = 1e-9  # relative change between samples that ends a constant segment
KEPT_ERRORS = 2**20  # error samples of a segment kept for its drift (beyond: every 2nd, ...)


@dataclass(frozen=True)
class Model:
    """The controller's model and limits the metrics compare against (MODEL.md §5-6)."""

    mass: float  # kg, m of Eq 28 and p = m delta'
    alpha: float  # N/(m V^2), Eq 11
    d: float  # m, half the ring spacing
    u_min: float  # V^2, Eq 31
    v_max: float  # V

    @classmethod
    def of(cls, params: ControllerParams) -> Model:
        """The model a controller with these parameters uses."""
        films = params.films
        return cls(params.mass, films.alpha, films.d, params.u_min, params.v_max)

    def f_em(self, delta: Array, u1: Array, u2: Array) -> Array:
        """F_em = alpha d (u2 - u1) - alpha delta (u1 + u2) [N] (Eq 20), u = V^2."""
        return self.alpha * (self.d * (u2 - u1) - delta * (u1 + u2))


def _f(x: float | np.floating[Any]) -> float | None:
    """A JSON-ready float (None for NaN and infinities)."""
    x = float(x)
    return x if math.isfinite(x) else None


def error_stats(x: Array) -> ErrorStats:
    """RMS and largest magnitude of the finite samples of ``x``."""
    stats = Stats()
    stats.add(x)
    return stats.result()


@dataclass
class Stats:
    """RMS, largest magnitude, extremes and mean of the finite samples seen so far."""

    squares: float = 0.0
    total: float = 0.0
    samples: int = 0
    max_abs: float = -math.inf
    low: float = math.inf
    high: float = -math.inf

    def add(self, x: Array) -> None:
        x = x[np.isfinite(x)]
        if len(x):
            self.squares += float(np.sum(x * x))  # (not np.dot: BLAS threads stall here)
            self.total += float(np.sum(x))
            self.samples += len(x)
            self.low, self.high = min(self.low, float(x.min())), max(self.high, float(x.max()))
            self.max_abs = max(self.max_abs, float(np.max(np.abs(x))))

    def result(self) -> ErrorStats:
        """RMS, max |x| and the samples (None without a finite sample)."""
        if not self.samples:
            return ErrorStats(None, None, 0)
        rms = math.sqrt(self.squares / self.samples)
        return ErrorStats(_f(rms), _f(self.max_abs), self.samples)

    def spread(self, p50: float | None, p95: float | None) -> Spread:
        """min, mean, median, 95th percentile and max (the percentiles given)."""
        if not self.samples:
            return Spread(None, None, None, None, None)
        return Spread(_f(self.low), _f(self.total / self.samples), p50, p95, _f(self.high))


def percentiles(x: Array) -> tuple[float | None, float | None]:
    """Median and 95th percentile of the finite samples (None, None without one)."""
    x = x[np.isfinite(x)]
    if not len(x):
        return None, None
    p50, p95 = np.percentile(x, (50, 95))
    return _f(p50), _f(p95)


@dataclass
class Extremes:
    """min and max of the finite samples seen so far (NaN-aware)."""

    low: float = math.nan
    high: float = math.nan

    def add(self, x: Array) -> None:
        if len(x) and np.isfinite(x).any():
            self.low = float(np.fmin(self.low, np.nanmin(x)))
            self.high = float(np.fmax(self.high, np.nanmax(x)))


_OWNER = {name: topic for topic, names in c.COLUMNS.items() for name in names}


@dataclass(frozen=True)
class Sources:
    """The recorded columns the metrics use, chosen from the topics the bag has messages on."""

    present: frozenset[str]  # contract topics with messages

    def has(self, name: str) -> bool:
        """Whether column ``name`` was recorded (its topic has messages)."""
        return _OWNER.get(name) in self.present

    @property
    def position(self) -> str:
        """delta [m]: the plant's ground truth when recorded, else the measurement."""
        return "plant_delta" if self.has("plant_delta") else "delta_measured"

    @property
    def force(self) -> str:
        """F_int [N] as the controller sees it: the load cell, else the plant's truth."""
        return "force_measured" if self.has("force_measured") else "plant_F_int"

    @property
    def segment_force(self) -> str | None:
        """The force that defines constant segments: the commanded external force when
        recorded, else the plant's F_int, else the load cell."""
        for name in ("external_force", "plant_F_int", "force_measured"):
            if self.has(name):
                return name
        return None

    @property
    def desired_stiffness(self) -> str:
        """S_d [N/m] the controller used (its report), else the impedance command."""
        return "controller_S_d" if self.has("controller_S_d") else "S_d_command"


def saturated_periods(columns: Mapping[str, Array], v_max: float) -> NDArray[np.bool_]:
    """Per row: the inputs were saturated: the controller's infeasible flag (no admissible
    input, MODEL.md §5), else (no controller_state) a command at V_max (the one rule of
    ``analyze`` and ``analysis.findings``)."""
    flag = columns.get("controller_infeasible")
    if flag is not None and np.isfinite(flag).any():
        return np.nan_to_num(flag) > 0.5
    if "V1_command" not in columns:
        return np.zeros(len(columns["t"]), dtype=bool)
    volts = np.column_stack([columns["V1_command"], columns["V2_command"]])
    return cast(NDArray[np.bool_], (volts >= v_max * (1.0 - CAP_TOLERANCE)).any(axis=1))


def saturated(w: Window, src: Sources, v_max: float) -> NDArray[np.bool_]:
    """Core rows of a window where the inputs were saturated (:func:`saturated_periods`)."""
    names = [n for n in ("controller_infeasible", "V1_command", "V2_command") if src.has(n)]
    return saturated_periods({"t": w.core("t"), **{n: w.core(n) for n in names}}, v_max)


def raised(w: Window, src: Sources) -> NDArray[np.bool_]:
    """Core rows where the co-contraction S_c was raised above S_d (MODEL.md §5)."""
    if not src.has("controller_S_c"):
        return np.zeros(w.size, dtype=bool)
    return w.core("controller_S_c") > w.core(src.desired_stiffness) * (1 + RAISE_TOLERANCE)


# --- sections --------------------------------------------------------------------------------


@dataclass
class Tracking:
    """e = delta - delta_d: RMS and max |e| [m]; None without a reference."""

    src: Sources
    stats: Stats = field(default_factory=Stats)

    def add(self, w: Window) -> None:
        self.stats.add(w.core(self.src.position) - w.core("delta_d"))

    def result(self) -> TrackingResult | None:
        if not self.src.has("delta_d"):
            return None
        return TrackingResult(self.src.position, self.stats.result())


@dataclass
class Stiffness:
    """How often and how far the stiffness was raised; S_c = alpha (u1 + u2) statistics."""

    src: Sources
    rows: int = 0
    raised: int = 0
    law_raised: int = 0
    infeasible: int = 0
    S_c: Stats = field(default_factory=Stats)
    raise_: Extremes = field(default_factory=Extremes)
    sigma: Extremes = field(default_factory=Extremes)

    def add(self, w: Window) -> None:
        if not self.src.has("controller_S_c"):
            return
        S_c, S_d = w.core("controller_S_c"), w.core(self.src.desired_stiffness)
        self.rows += w.size
        self.raised += int(np.count_nonzero(raised(w, self.src)))
        law = w.core("controller_S") > S_d * (1 + RAISE_TOLERANCE)
        self.law_raised += int(np.count_nonzero(law))
        self.infeasible += int(np.count_nonzero(w.core("controller_infeasible") > 0.5))
        self.S_c.add(S_c)
        self.raise_.add(S_c - S_d)
        self.sigma.add(w.core("controller_sigma"))

    def result(self, S_c_kept: Array) -> StiffnessResult | None:
        """The figures; percentiles of S_c from ``S_c_kept`` (the retained samples)."""
        if not self.src.has("controller_S_c"):
            return None
        rows = max(self.rows, 1)
        return StiffnessResult(
            raised_fraction=self.raised / rows,
            S_raised_fraction=self.law_raised / rows,
            S_c=self.S_c.spread(*percentiles(S_c_kept)),
            max_raise=_f(self.raise_.high),
            sigma_max=_f(self.sigma.high),
            infeasible_periods=self.infeasible,
        )


@dataclass
class Voltages:
    """Per input: commanded range [V], fraction of time at u_min, at V_max and at 0 V; the
    range the supplies really gave when the plant's truth is recorded."""

    src: Sources
    model: Model
    rows: int = 0
    either_at_min: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    ranges: dict[str, Extremes] = field(default_factory=dict)

    def add(self, w: Window) -> None:
        if not self.src.has("V1_command"):
            return
        self.rows += w.size
        at_min = np.zeros(w.size, dtype=bool)
        for i in (1, 2):
            v = w.core(f"V{i}_command")
            low = (v > 0.0) & (v * v <= self.model.u_min * (1 + RAISE_TOLERANCE))
            at_min |= low
            at_max = v >= self.model.v_max * (1 - RAISE_TOLERANCE)
            for kind, hits in (("u_min", low), ("zero", v == 0.0), ("v_max", at_max)):
                key = f"V{i}_{kind}"
                self.counts[key] = self.counts.get(key, 0) + int(np.count_nonzero(hits))
            self.ranges.setdefault(f"V{i}", Extremes()).add(v)
            if self.src.has(f"plant_V{i}"):
                self.ranges.setdefault(f"plant_V{i}", Extremes()).add(w.core(f"plant_V{i}"))
        self.either_at_min += int(np.count_nonzero(at_min))

    def result(self) -> VoltagesResult | None:
        if not self.src.has("V1_command"):
            return None
        rows = max(self.rows, 1)
        return VoltagesResult(self.model.u_min, self.model.v_max, self._input(1, rows),
                              self._input(2, rows), self.either_at_min / rows)  # fmt: skip

    def _input(self, i: int, rows: int) -> VoltageInput:
        span = self.ranges.get(f"V{i}", Extremes())
        supply = self.ranges.get(f"plant_V{i}")
        return VoltageInput(
            _f(span.low), _f(span.high),
            at_u_min_fraction=self.counts.get(f"V{i}_u_min", 0) / rows,
            at_v_max_fraction=self.counts.get(f"V{i}_v_max", 0) / rows,
            at_zero_fraction=self.counts.get(f"V{i}_zero", 0) / rows,
            supply=None if supply is None else Range(_f(supply.low), _f(supply.high)),
        )  # fmt: skip


OBSERVED = (  # (estimate, truth) of the state observer (Eq 22-24)
    ("delta", "controller_delta_hat", "plant_delta"),
    ("delta_dot", "controller_delta_dot_hat", "plant_delta_dot"),
    ("gamma1", "controller_gamma1_hat", "plant_gamma1"),
    ("gamma2", "controller_gamma2_hat", "plant_gamma2"),
    ("F_ve", "controller_F_ve_hat", "plant_F_ve"),
)


@dataclass
class Observer:
    """Estimate - truth of each observed quantity (SI units); None without both topics."""

    src: Sources
    stats: dict[str, Stats] = field(default_factory=dict)

    @property
    def active(self) -> bool:
        return self.src.has("controller_delta_hat") and self.src.has("plant_delta")

    def add(self, w: Window) -> None:
        if self.active:
            for name, est, true in OBSERVED:
                self.stats.setdefault(name, Stats()).add(w.core(est) - w.core(true))

    def result(self) -> ObserverResult | None:
        if not self.active:
            return None
        return ObserverResult(**{name: self.stats.get(name, Stats()).result()
                                 for name, _, _ in OBSERVED})  # fmt: skip


DOB_NEEDS = ("plant_delta", "plant_delta_dot", "plant_F_em", "controller_F_ve_hat", "V1_command")


def disturbance_available(src: Sources) -> bool:
    """Whether F_dist can be rebuilt from the bag (plant truth, controller, commands)."""
    return all(src.has(name) for name in DOB_NEEDS)


def disturbance(w: Window, model: Model, src: Sources) -> Array:
    """F_dist [N] of the core rows, the force the controller's model does not explain
    (MODEL.md §6): m delta'' = F_int - F_ve_hat - F_em_model(delta, u) + F_dist, u = V^2 of
    the commands held before each sample. With the plant's truth this is
    F_dist = (F_ve_hat - F_ve) + (F_em_model - F_em) + (F_int - F_int measured) + f,
    where f = m delta'' - (F_int - F_ve - F_em) is the force nothing recorded explains (an
    unmeasured disturbance; m: the model's). delta'' is differentiated from the true delta';
    a 5-sample running median of f drops the spikes differentiating leaves at jumps (the
    window's context rows make both equal to those of the whole run)."""
    from scipy.ndimage import median_filter  # (on demand: ~0.2 s to import)

    cols = w.columns
    t = cols["t"]
    accel = derivative(cols["plant_delta_dot"], t)
    f_int, f_ve, f_em = cols["plant_F_int"], cols["plant_F_ve"], cols["plant_F_em"]
    measured = cols[src.force]
    v1, v2 = w.held["V1_command"], w.held["V2_command"]
    model_f_em = model.f_em(cols["plant_delta"], v1**2, v2**2)
    unexplained = median_filter(model.mass * accel - (f_int - f_ve - f_em), size=5, mode="nearest")
    f_dist = (cols["controller_F_ve_hat"] - f_ve) + (model_f_em - f_em) + (f_int - measured)
    f_dist = f_dist + unexplained
    kept: NDArray[np.float64] = f_dist[w.left : len(t) - w.right]  # (scipy is untyped)
    return kept


def derivative(f: Array, t: Array) -> Array:
    """df/dt by second-order central differences on the uneven grid t (first order at the
    ends), as np.gradient computes it, always by the same formula (np.gradient switches to
    another one when a stretch happens to be evenly spaced, which a window may be and the
    whole run not)."""
    out = np.zeros(len(f))
    if len(f) < 2:
        return out
    dx = np.diff(t)
    dx1, dx2 = dx[:-1], dx[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        out[1:-1] = (-dx2 / (dx1 * (dx1 + dx2)) * f[:-2] + (dx2 - dx1) / (dx1 * dx2) * f[1:-1]
                     + dx1 / (dx2 * (dx1 + dx2)) * f[2:])  # fmt: skip
        out[0] = (f[1] - f[0]) / dx[0]
        out[-1] = (f[-1] - f[-2]) / dx[-1]
    return out


@dataclass
class Dob:
    """Disturbance observer: F_dist_hat - F_dist (Eq 33-39) and the size of F_dist."""

    src: Sources
    error: Stats = field(default_factory=Stats)
    size: Stats = field(default_factory=Stats)
    peak: float = 0.0  # max |F_dist_hat|

    def add(self, w: Window, f_dist: Array | None) -> None:
        if f_dist is None or not self.src.has("controller_F_dist_hat"):
            return
        f_hat = w.core("controller_F_dist_hat")
        if np.isfinite(f_hat).any():
            self.peak = max(self.peak, float(np.nanmax(np.abs(f_hat))))
        self.error.add(f_hat - f_dist)
        self.size.add(f_dist)

    def result(self) -> DobResult | None:
        if not disturbance_available(self.src) or not self.src.has("controller_F_dist_hat"):
            return None
        return DobResult(self.peak > 0.0, self.error.result(), self.size.result())


@dataclass
class Faults:
    """Supply trips from plant_state's fault flag: onsets, time faulted, first onset [s]."""

    src: Sources
    t0: float | None = None
    rows: int = 0
    faulted: int = 0
    onsets: int = 0
    first_onset: float | None = None
    _on: bool = False

    def add(self, w: Window) -> None:
        if not self.src.has("plant_fault"):
            return
        t = w.core("t")
        if self.t0 is None and len(t):
            self.t0 = float(t[0])
        on = w.core("plant_fault") > 0.5
        starts = np.flatnonzero(on & ~np.concatenate(([self._on], on[:-1])))
        if len(starts) and self.first_onset is None:
            self.first_onset = float(t[starts[0]]) - (self.t0 or 0.0)
        self.onsets += len(starts)
        self.faulted += int(np.count_nonzero(on))
        self.rows += len(on)
        if len(on):
            self._on = bool(on[-1])

    def result(self) -> FaultsResult | None:
        if not self.src.has("plant_fault"):
            return None
        return FaultsResult(self.onsets, self.faulted / max(self.rows, 1), self.first_onset)


# --- steady state per constant segment (Eq 28: S_d e = F_int at rest) ------------------------


def constant_segments(signals: Sequence[Array], min_length: int) -> list[tuple[int, int]]:
    """[start, end) index ranges of a whole run where every signal is finite and constant
    (relative changes below CHANGE), at least ``min_length`` samples long: SteadyState's
    segment rule over arrays at once (the sweep's per-member metrics use it)."""
    n = len(signals[0])
    change = np.zeros(n, dtype=bool)
    bad = np.zeros(n, dtype=bool)
    for x in signals:
        bad |= ~np.isfinite(x)
        with np.errstate(invalid="ignore"):
            change[1:] |= np.abs(np.diff(x)) > CHANGE * np.maximum(1.0, np.abs(x[1:]))
    change[0] = True
    change[1:] |= bad[1:] != bad[:-1]
    starts = np.flatnonzero(change)
    ends = np.append(starts[1:], n)
    keep = (ends - starts >= min_length) & ~bad[starts]
    return [(int(a), int(b)) for a, b in zip(starts[keep], ends[keep], strict=True)]


def settle_time(mass: float, b: float, S: float) -> float:
    """Settling time [s] of m e'' + b e' + S e = F_int (Eq 28): SETTLE_TIME_CONSTANTS times
    its slowest time constant (inf when it does not settle)."""
    if S <= 0.0:
        return math.inf
    if mass == 0.0:
        return SETTLE_TIME_CONSTANTS * b / S
    decay = float(np.min(-np.roots([mass, b, S]).real))
    return SETTLE_TIME_CONSTANTS / decay if decay > 0.0 else math.inf


@dataclass
class _Segment:
    """A segment of constant reference, impedance and force, as it is read."""

    start: int  # index of its first row in the run
    t_start: float
    bad: bool  # not finite at its start: not a segment
    delta_d: float
    S_d: float
    b: float
    settle_at: float  # s, the time from which it counts as settled (inf: never)
    rows: int = 0
    settled_from: float | None = None
    t_end: float = math.nan
    e_sum: float = 0.0
    f_sum: float = 0.0
    raised: int = 0
    saturated: int = 0
    count: int = 0
    errors: list[Array] = field(default_factory=list)  # e since settled, every `stride`-th
    kept: int = 0
    stride: int = 1

    def add(self, t: Array, e: Array, force: Array, up: NDArray[np.bool_],
            sat: NDArray[np.bool_]) -> None:  # fmt: skip
        """The segment's next rows (``up``: raised, ``sat``: saturated)."""
        self.rows += len(t)
        self.t_end = float(t[-1])
        j = int(np.searchsorted(t, self.settle_at, side="left"))
        if j >= len(t):
            return
        if self.settled_from is None:
            self.settled_from = float(t[j])
        e, force, up = e[j:], force[j:], up[j:]
        self.e_sum += float(np.sum(e))
        self.f_sum += float(np.sum(force))
        self.raised += int(np.count_nonzero(up))
        self.saturated += int(np.count_nonzero(sat[j:]))
        first = self.count
        self.count += len(e)
        picked = e[(-first) % self.stride :: self.stride].copy()  # (not a view: frees e)
        self.errors.append(picked)
        self.kept += len(picked)
        if self.kept > KEPT_ERRORS:  # keep every other one (of those kept so far)
            kept = np.concatenate(self.errors)[::2]
            self.errors, self.kept, self.stride = [kept], len(kept), 2 * self.stride

    def result(self, t0: float) -> SegmentResult | None:
        """The segment's figures, or None when it is too short to settle."""
        if self.settled_from is None or self.count < MIN_WINDOW:
            return None
        e_ss, f_int = self.e_sum / self.count, self.f_sum / self.count
        errors = np.concatenate(self.errors)
        half = (len(errors)) // 2
        drift = float(np.mean(errors[half:]) - np.mean(errors[:half]))
        expected = f_int / self.S_d
        rel = (e_ss - expected) / abs(expected) if abs(expected) > 1e-9 else None
        return SegmentResult(
            t_start=_f(self.t_start - t0), t_end=_f(self.t_end - t0),
            settled_from=_f(self.settled_from - t0), delta_d=_f(self.delta_d),
            S_d=self.S_d, b=self.b, F_int=f_int, e_ss=e_ss,
            F_int_over_S_d=expected, error=e_ss - expected, rel_error=rel,
            drift=drift, settled=abs(drift) <= 0.01 * abs(expected) + 1e-7,
            raised_fraction=_f(self.raised / self.count),
            saturated_fraction=self.saturated / self.count,
            saturated=self.saturated > SATURATED_FRACTION * self.count,
        )  # fmt: skip


@dataclass
class SteadyState:
    """Per segment of constant reference, impedance and force: the mean error e after
    settling against F_int / S_d (Eq 28 at rest); None without reference and impedance.

    A segment ends where any of its signals changes by more than CHANGE (relative) from one
    sample to the next or stops being finite; segments under 2 MIN_WINDOW samples are not
    segments. It settles SETTLE_TIME_CONSTANTS time constants after its start; its drift
    (mean e of the second half of the settled part minus that of the first) tells whether it
    had settled (to 1 % of F_int / S_d). A segment whose settled part is saturated (the
    inputs clipped, :func:`saturated`) on more than SATURATED_FRACTION of its samples is marked
    ``saturated``: its e_ss is not Eq 28's and stays out of the worst error."""

    src: Sources
    model: Model
    segments: list[SegmentResult] = field(default_factory=list)
    too_short: int = 0
    t0: float | None = None
    _open: _Segment | None = None
    _last: Array | None = None  # the signals of the last row read
    _last_bad: bool = False

    @property
    def active(self) -> bool:
        return all(self.src.has(name) for name in SEGMENT_SIGNALS)

    def _signals(self, w: Window) -> Array:
        names = [*SEGMENT_SIGNALS, self.src.segment_force]
        return np.column_stack(
            [w.core(n) if n is not None else np.full(w.size, np.nan) for n in names]
        )

    def add(self, w: Window) -> None:
        if not self.active or not w.size:
            return
        t = w.core("t")
        if self.t0 is None:
            self.t0 = float(t[0])
        x = self._signals(w)
        e = w.core(self.src.position) - w.core("delta_d")
        force, up = w.core(self.src.force), raised(w, self.src)
        sat = saturated(w, self.src, self.model.v_max)
        bad = cast(NDArray[np.bool_], ~np.isfinite(x).all(axis=1))  # x is 2-D: one per row
        before = x[:1] if self._last is None else self._last[None, :]
        both = np.concatenate((before, x))
        with np.errstate(invalid="ignore"):
            step = np.abs(np.diff(both, axis=0)) > CHANGE * np.maximum(1.0, np.abs(both[1:]))
        change = step.any(axis=1) | (bad != np.concatenate(([self._last_bad], bad[:-1])))
        if self._open is None:
            change[0] = True
        bounds = [*np.flatnonzero(change).tolist(), len(t)]
        if bounds[0] != 0:  # the open segment goes on
            self._extend(t, e, force, up, sat, 0, bounds[0])
        for a, b in pairwise(bounds):
            self._close()
            self._open = None
            if b - a < 2 * MIN_WINDOW and b < len(t):
                continue  # complete and short: not a segment (nor counted as one)
            self._begin(w, x, bad, t, a)
            self._extend(t, e, force, up, sat, a, b)
        self._last, self._last_bad = x[-1], bool(bad[-1])

    def _begin(self, w: Window, x: Array, bad: NDArray[np.bool_], t: Array, a: int) -> None:
        S_d, damping = float(x[a, 3]), float(x[a, 4])
        settle = math.inf if bad[a] else settle_time(self.model.mass, damping, S_d)
        self._open = _Segment(w.first + a, float(t[a]), bool(bad[a]), float(x[a, 0]), S_d,
                              damping, float(t[a]) + settle)  # fmt: skip

    def _extend(self, t: Array, e: Array, force: Array, up: NDArray[np.bool_],
                sat: NDArray[np.bool_], a: int, b: int) -> None:  # fmt: skip
        if self._open is not None and b > a:
            self._open.add(t[a:b], e[a:b], force[a:b], up[a:b], sat[a:b])

    def _close(self) -> None:
        """Finish the open segment (if it is one)."""
        seg = self._open
        if seg is None or seg.bad or seg.rows < 2 * MIN_WINDOW:
            return
        figures = seg.result(self.t0 or 0.0)
        if figures is None:
            self.too_short += 1
        else:
            self.segments.append(figures)

    def result(self) -> SteadyStateResult | None:
        if not self.active:
            return None
        self._close()
        self._open = None
        rel = [abs(s.rel_error) for s in self.segments
               if s.settled and not s.saturated and s.rel_error is not None]  # fmt: skip
        return SteadyStateResult(list(self.segments), self.too_short, max(rel, default=None))


def kept_columns(src: Sources, dob: bool) -> list[str]:
    """The columns a run's retained samples need (figures, loops, percentiles)."""
    names = ["t", *SEGMENT_SIGNALS, "controller_S_c", "controller_S", "V1_command",
             "V2_command", "plant_F_ve", "controller_F_ve_hat", "controller_F_dist_hat",
             "plant_delta", "plant_delta_dot", "delta_measured", "plant_F_int",
             "force_measured", "controller_infeasible"]  # fmt: skip
    return names + (["F_dist"] if dob else [])


def has_values(columns: Mapping[str, Array], name: str) -> bool:
    """Whether column ``name`` holds any finite value."""
    return name in columns and bool(np.isfinite(columns[name]).any())


def ordered(names: Sequence[str]) -> list[str]:
    """Column names in the contract's order ('t' first)."""
    rank = {n: i for i, n in enumerate(["t", *(n for ns in c.COLUMNS.values() for n in ns)])}
    return sorted(names, key=lambda n: rank.get(n, len(rank)))
