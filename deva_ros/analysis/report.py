"""Everything ``analyze`` reports about one bag, in one pass over it: the metrics
(``analysis.results.Metrics``; their JSON: ``results.json_ready``), a table of them, the
retained samples the figures need, and the aligned CSV (streamed).

Peak memory does not grow with the bag: the reader hands over batches, ``analysis.stream``
aligns them window by window, the sections of ``analysis.metrics`` and ``analysis.rates``
accumulate, and only a bounded subsample of the run is kept (every sample up to KEPT_ROWS,
every 2nd, 4th, ... beyond) for what needs the series at once: the figures, the percentiles
of S_c and the FP hysteresis loops.

Long because: the one pass, its retained subsample and the report built from them share one
state (the sections themselves live in ``analysis.metrics``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.analysis import cycles, events, findings, losses, metrics
from deva_ros.analysis.metrics import Model, Sources
from deva_ros.analysis.rates import TopicRates
from deva_ros.analysis.results import (
    ControllerModel,
    ErrorStats,
    FPLoop,
    Metrics,
    StampLoss,
    SteadyStateResult,
    StiffnessResult,
    TopicRate,
    VoltagesResult,
)
from deva_ros.analysis.stream import WINDOW, Aligner, Window
from deva_ros.bag.reader import BagContentError, open_bag
from deva_ros.bag.rows import DiagnosticRow
from deva_ros.sim.force_position import FPCurve

Array = NDArray[np.float64]
BASES = ("plant_state", "joint_states")  # the timeline others are aligned to, in preference
KEPT_ROWS = 2**18  # samples of the run retained for figures, percentiles and FP loops


class Kept:
    """A subsample of a few aligned columns in fixed memory: every ``stride``-th sample of the
    run, the stride doubling (every other sample dropped) whenever more than ``limit`` would
    be kept."""

    def __init__(self, names: Sequence[str], limit: int = KEPT_ROWS) -> None:
        self.limit, self.stride, self.rows = limit, 1, 0
        self.arrays = {name: np.empty(limit) for name in names}

    def add(self, first: int, columns: dict[str, Array]) -> None:
        """Core rows whose index in the run (``first`` + k) is a multiple of the stride."""
        n = len(columns["t"])
        while True:
            pick = slice((-first) % self.stride, n, self.stride)
            count = len(range(*pick.indices(n)))
            if self.rows + count <= self.limit:
                break
            for values in self.arrays.values():  # kept row j is sample j * stride
                values[: (self.rows + 1) // 2] = values[: self.rows : 2].copy()
            self.rows, self.stride = (self.rows + 1) // 2, 2 * self.stride
        for name, values in self.arrays.items():
            values[self.rows : self.rows + count] = columns[name][pick]
        self.rows += count

    def columns(self) -> dict[str, Array]:
        """The retained samples by column."""
        return {name: values[: self.rows] for name, values in self.arrays.items()}


@dataclass
class Analysis:
    """What analyze found in a bag: the metrics, the retained samples, the FP curves."""

    path: Path
    namespace: str
    metrics: Metrics
    kept: dict[str, Array]
    stride: int  # the retained samples are every stride-th of the run
    fp_curves: list[FPCurve]  # of the metrics' hysteresis loops, in their order


class CsvSink:
    """Streams the aligned columns (and F_dist) as CSV, every ``every``-th row, into PATH.part,
    renamed PATH once complete (removed if the bag fails to read)."""

    def __init__(self, path: Path, names: Sequence[str], every: int = 1) -> None:
        from deva_ros.sim.output import write_csv_header  # (the simulator's writer)

        self.path, self.names, self.every = path, list(names), every
        self.part = path.with_name(path.name + ".part")
        self.stream = self.part.open("wb")
        write_csv_header(self.stream, self.names)

    def add(self, first: int, columns: dict[str, Array]) -> None:
        from deva_ros.sim.output import write_csv_block

        n = len(columns["t"])
        pick = slice((-first) % self.every, n, self.every)
        write_csv_block(self.stream, {name: columns[name][pick] for name in self.names})

    def close(self, *, complete: bool) -> None:
        self.stream.close()
        if complete:
            self.part.replace(self.path)
        else:
            self.part.unlink(missing_ok=True)


def _base(present: frozenset[str], path: Path, namespace: str) -> str:
    for base in BASES:
        if base in present:
            return base
    found = ", ".join(sorted(present)) or "none"
    raise BagContentError(
        f"{path}: no {namespace.rstrip('/')}/joint_states or plant_state messages: "
        f"nothing to align to (contract topics with messages: {found})"
    )


@dataclass
class _Sections:
    """The accumulating sections, fed window after window."""

    src: Sources
    model: Model
    dob_available: bool
    kept: Kept
    csv: CsvSink | None
    tracking: metrics.Tracking = field(init=False)
    steady_state: metrics.SteadyState = field(init=False)
    stiffness: metrics.Stiffness = field(init=False)
    voltages: metrics.Voltages = field(init=False)
    observer: metrics.Observer = field(init=False)
    dob: metrics.Dob = field(init=False)
    faults: metrics.Faults = field(init=False)
    samples: int = 0
    t_first: float | None = None
    t_last: float | None = None

    def __post_init__(self) -> None:
        src, model = self.src, self.model
        self.tracking, self.stiffness = metrics.Tracking(src), metrics.Stiffness(src)
        self.steady_state = metrics.SteadyState(src, model)
        self.voltages, self.observer = metrics.Voltages(src, model), metrics.Observer(src)
        self.dob, self.faults = metrics.Dob(src), metrics.Faults(src)

    def add(self, w: Window) -> None:
        if not w.size:
            return
        f_dist = metrics.disturbance(w, self.model, self.src) if self.dob_available else None
        for section in (self.tracking, self.steady_state, self.stiffness, self.voltages,
                        self.observer, self.faults):  # fmt: skip
            section.add(w)
        self.dob.add(w, f_dist)
        core = {name: w.core(name) for name in w.columns}
        if f_dist is not None:
            core["F_dist"] = f_dist
        self.kept.add(w.first, core)
        if self.csv is not None:
            self.csv.add(w.first, core)
        t = core["t"]
        self.t_first = float(t[0]) if self.t_first is None else self.t_first
        self.t_last = float(t[-1])
        self.samples += w.size


def csv_names(dob_available: bool) -> list[str]:
    """The aligned CSV's columns: t, every contract column, then F_dist when rebuilt."""
    names = ["t", *(name for names in c.COLUMNS.values() for name in names)]
    return names + (["F_dist"] if dob_available else [])


def analyse_bag(
    path: Path, namespace: str | None, model: Model, *, csv: Path | None = None,
    csv_every: int = 1, window: int = WINDOW, kept_rows: int = KEPT_ROWS,
) -> Analysis:  # fmt: skip
    """All metrics of a bag (see the module docs of deva_ros.analysis), in one pass; with
    ``csv``, the aligned columns written there on the way. ``window``: base rows aligned at
    once; ``kept_rows``: samples retained (see :class:`Kept`)."""
    with open_bag(path, namespace) as stream:
        present = frozenset(name for name, count in stream.counts.items() if count > 0)
        if not present:
            raise BagContentError(f"{path}: no messages on the {stream.namespace} topics")
        base = _base(present, path, stream.namespace)
        src = Sources(present)
        dob_available = metrics.disturbance_available(src)
        kept = Kept(metrics.kept_columns(src, dob_available), kept_rows)
        sink = CsvSink(csv, csv_names(dob_available), csv_every) if csv is not None else None
        sections = _Sections(src, model, dob_available, kept, sink)
        rates, aligner = TopicRates(), Aligner(base, window)
        diagnostics: list[DiagnosticRow] = []
        complete = False
        try:
            for batch in stream.batches():
                for name, rows in batch.rows.items():
                    rates.add(name, rows.log_ns, rows.t)
                diagnostics += batch.diagnostics
                for aligned in aligner.feed(batch):
                    sections.add(aligned)
            for aligned in aligner.finish():
                sections.add(aligned)
            complete = True
        finally:
            if sink is not None:
                sink.close(complete=complete)
        info = _Info(str(path), stream.namespace, list(stream.namespaces), base)
        notes = list(stream.notes)
        other_topics = dict(stream.other_topics)
    if not sections.samples:
        raise BagContentError(f"{path}: no {base} messages to analyse")
    notes += [f"{topic}: {n} messages stamped more than 1 s before they were logged (aligned "
              "from then on)" for topic, n in aligner.late.items()]  # fmt: skip
    return _finish(path, info, sections, rates, diagnostics, other_topics, notes)


@dataclass(frozen=True)
class _Info:
    """Where the metrics come from."""

    bag: str
    namespace: str
    namespaces: list[str]
    base_topic: str


def _finish(path: Path, info: _Info, s: _Sections, rates: TopicRates,
            diagnostics: list[DiagnosticRow], other_topics: dict[str, int],
            notes: list[str]) -> Analysis:  # fmt: skip
    kept, t0 = s.kept.columns(), s.t_first or 0.0
    if s.kept.stride > 1:
        notes.append(f"S_c percentiles, FP loops and figures from every {s.kept.stride}th "
                     f"sample (the run is longer than {s.kept.limit} samples)")  # fmt: skip
    loops = cycles.fp_loops(kept, kept[s.src.position], kept[s.src.force])
    topics = rates.rates()
    model = s.model
    metrics = Metrics(
        bag=info.bag, namespace=info.namespace, namespaces=info.namespaces,
        base_topic=info.base_topic, samples=s.samples, start_time=t0,
        duration=(s.t_last or t0) - t0, model=ControllerModel(model.mass, model.alpha, model.d),
        tracking=s.tracking.result(),
        steady_state=s.steady_state.result(),
        stiffness=s.stiffness.result(kept["controller_S_c"]),
        voltages=s.voltages.result(),
        observer=s.observer.result(),
        dob=s.dob.result(),
        hysteresis=[loop for loop, _ in loops],
        faults=s.faults.result(),
        diagnostics=events.diagnostic_events(diagnostics, t0),
        topics=topics,
        losses=rates.losses(),
        findings=findings.findings(kept, d=model.d, v_max=model.v_max, mass=model.mass),
        recording=_recording(path, info.namespace, topics, diagnostics),
        other_topics=other_topics,
        notes=notes,
    )  # fmt: skip
    curves = [curve for _, curve in loops]
    return Analysis(path, info.namespace, metrics, kept, s.kept.stride, curves)


def _recording(path: Path, namespace: str, topics: dict[str, TopicRate],
               diagnostics: list[DiagnosticRow]) -> losses.LossReport | None:  # fmt: skip
    """End to end (deva_ros.analysis.losses): each topic's messages its publisher counted at
    exit against the bag, with the recorder's counts; None for a bag without them (sim)."""
    recorded = {topic: r.messages for topic, r in topics.items()}
    traffic = losses.last_traffic(((row.name, row.values) for row in diagnostics), namespace)
    folder = path if path.is_dir() else path.parent
    report = losses.build_report(namespace, recorded, traffic, losses.recorder_report(folder))
    return report if report.known else None


# --- the table -------------------------------------------------------------------------------


def _num(x: float | None, scale: float = 1.0, fmt: str = ".4g") -> str:
    return "n/a" if x is None else format(x * scale, fmt)


def _stats(s: ErrorStats, unit: str, scale: float = 1.0) -> str:
    return f"rms {_num(s.rms, scale)} {unit}, max {_num(s.max_abs, scale)} {unit}"


def _steady_lines(ss: SteadyStateResult) -> list[str]:
    head = (
        f"  {'t [s]':>13} {'delta_d [mm]':>12} {'S_d [N/m]':>9} {'b':>6} {'F_int [N]':>10} "
        f"{'e_ss [mm]':>10} {'F/S_d [mm]':>10} {'error':>9} {'raised':>7}"
    )
    lines = [head]
    for s in ss.segments:
        rel = "n/a" if s.rel_error is None else f"{100 * s.rel_error:+.3f}%"
        flag = "" if s.settled else "  (not settled)"
        e_ss = f"{s.e_ss * 1e3:>10.5f}"
        if s.saturated:  # no clean figure: the inputs were clipped
            e_ss, rel = f"{'saturated':>10}", f"{100 * s.saturated_fraction:.0f}% sat"
            flag = f"  (saturated on {100 * s.saturated_fraction:.1f} %: e_ss not Eq 28's)"
        lines.append(
            f"  {s.settled_from:>6.2f}-{s.t_end:<6.2f} {_mm(s.delta_d):>12.3f} "
            f"{s.S_d:>9.4g} {s.b:>6.4g} {s.F_int:>10.4g} {e_ss} "
            f"{s.F_int_over_S_d * 1e3:>10.5f} {rel:>9} {_pct(s.raised_fraction):>6.1f}%" + flag
        )
    lines.append(
        f"  worst |e_ss - F_int/S_d| / |F_int/S_d| over settled, unsaturated segments: "
        f"{_num(ss.worst_rel_error, 100, '.3f')} %; {ss.too_short} segment(s) too short to settle"
    )
    return lines


def _mm(x: float | None) -> float:
    """x [m] in mm for a fixed-point column (NaN for None, printed as 'nan')."""
    return math.nan if x is None else x * 1e3


def _pct(x: float | None) -> float:
    return math.nan if x is None else 100 * x


def _voltage_line(v: VoltagesResult) -> str:
    parts = []
    for i, x in ((1, v.V1), (2, v.V2)):
        parts.append(
            f"V{i} {_num(x.min, 1, '.1f')}-{_num(x.max, 1, '.0f')} V (at u_min "
            f"{_num(x.at_u_min_fraction, 100, '.1f')} %, at V_max "
            f"{_num(x.at_v_max_fraction, 100, '.1f')} %, at 0 V "
            f"{_num(x.at_zero_fraction, 100, '.1f')} %)"
        )
    return "voltages: " + "; ".join(parts)


def _stiffness_line(s: StiffnessResult) -> str:
    sc = s.S_c
    return (
        f"stiffness: S_c > S_d {100 * s.raised_fraction:.1f} % of the time (S in the law "
        f"raised {100 * s.S_raised_fraction:.1f} %); S_c [N/m] min {_num(sc.min)}, mean "
        f"{_num(sc.mean)}, p95 {_num(sc.p95)}, max {_num(sc.max)}; "
        f"infeasible periods {s.infeasible_periods}"
    )


def _loops_lines(loops: list[FPLoop]) -> list[str]:
    if not loops:
        return ["FP hysteresis loops: none (no periodic motion)"]
    lines = ["FP hysteresis loops (closed integral of F_int d(delta), last full cycle):",
             f"  {'V1 [kV]':>8} {'V2 [kV]':>8} {'f [Hz]':>9} {'A [mm]':>7} {'cycles':>6} "
             f"{'loop area [mJ]':>15}"]  # fmt: skip
    for loop in loops:
        lines.append(
            f"  {loop.V1 / 1e3:>8.2f} {loop.V2 / 1e3:>8.2f} {loop.frequency_hz:>9.4g} "
            f"{loop.amplitude * 1e3:>7.2f} {loop.cycles:>6} {loop.loop_area * 1e3:>15.5f}"
        )
    return lines


def losses_line(losses: dict[str, StampLoss], end_to_end: bool = False) -> str:
    """One line: per topic, the messages missing by stamp gaps against its nominal rate. With
    the nodes' own counts in the bag (``end_to_end``) a gap may be a message never published
    (a period the controller skipped, a slow timer): the counts, on the next line, tell."""
    parts = []
    for topic, loss in losses.items():
        f = loss.figures
        if f is None:
            parts.append(f"{topic} n/a ({loss.received} received)")
            continue
        share = 100 * f.missing / max(f.expected, 1)
        parts.append(f"{topic} {f.missing} of {f.expected} ({share:.1f} %)")
    if end_to_end:
        return "stamp gaps against the nominal rate (not published or lost): " + ", ".join(parts)
    lost = any(loss.figures is not None and loss.figures.missing for loss in losses.values())
    return ("LOSSES" if lost else "losses") + " (missing by stamp gaps): " + ", ".join(parts)


def losses_note(losses: dict[str, StampLoss]) -> str:
    """The topics that lost messages, for a figure's title ('' when none did)."""
    lost = [f"{topic}: {f.missing} of {f.expected} missing" for topic, loss in losses.items()
            if (f := loss.figures) is not None and f.missing]  # fmt: skip
    return "; ".join(lost)


def _recording_lines(rec: losses.LossReport | None) -> list[str]:
    """Published by the nodes vs in the bag (a recorder or bringup bag), WARNING lines."""
    if rec is None:
        return []

    def n(x: int | None) -> str:
        return "?" if x is None else str(x)

    parts = [f"{x.topic} {n(x.recorded)}/{n(x.published)}" for x in rec.topics]
    found = rec.findings
    head = "LOSSES" if found else "losses"
    lines = [f"{head} (in the bag / published, by the nodes' own counts): " + ", ".join(parts)]
    p = rec.periods
    if p:
        lines.append(f"  plant periods: {p.get('published', 0)} published, {p.get('missed', 0)} "
                     f"missed, {p.get('without_command', 0)} without a fresh command")  # fmt: skip
    return lines + [f"WARNING: {line}" for line in found]


def _topic_lines(rates: dict[str, TopicRate], namespace: str) -> list[str]:
    lines = [f"topics ({namespace}): {'messages':>9} {'rate [Hz]':>10} {'max gap [ms]':>13} "
             f"{'gaps':>6} {'missing':>8}"]  # fmt: skip
    for topic, r in rates.items():
        f = r.figures
        rate, longest = (None, None) if f is None else (f.rate_hz, f.max_interval)
        gaps, missing = (0, 0) if f is None else (f.gaps, f.missing_estimate)
        lines.append(
            f"  {topic:<18} {r.messages:>9} {_num(rate, 1, '.1f'):>10} "
            f"{_num(longest, 1e3, '.2f'):>13} {gaps:>6} {missing:>8}"
        )
    return lines


def _events_line(m: Metrics) -> list[str]:
    f, d = m.faults, m.diagnostics
    trips = "n/a" if f is None else f"{f.onsets} (faulted {100 * f.faulted_fraction:.1f} %)"
    kinds = ", ".join(f"{k} {n}" for k, n in d.by_kind.items()) or "none"
    lines = [f"faults: plant supply trips {trips}; /diagnostics: {d.statuses} statuses, "
             f"{d.events} events ({kinds})"]  # fmt: skip
    lines += [f"  {e.t:9.3f} s {e.level:<5} {e.name}: {e.message}" for e in d.listed]
    return lines


OBSERVER_UNITS = {"delta": ("mm", 1e3), "delta_dot": ("mm/s", 1e3), "gamma1": ("N", 1.0),
                  "gamma2": ("N", 1.0), "F_ve": ("N", 1.0)}  # fmt: skip


def format_table(m: Metrics) -> str:
    """The metrics as a plain-text table (positions in mm, the JSON stays SI)."""
    lines = [
        f"bag: {m.bag} (namespace {m.namespace}): {m.samples} samples over "
        f"{m.duration:.3f} s, aligned to {m.base_topic}",
        losses_line(m.losses, end_to_end=m.recording is not None),
    ]
    lines += _recording_lines(m.recording)
    tr = m.tracking
    lines.append(
        "tracking error e = delta - delta_d: n/a (no reference)" if tr is None
        else f"tracking error e = delta - delta_d ({tr.source}): {_stats(tr.stats, 'mm', 1e3)}"
    )  # fmt: skip
    if m.steady_state is not None:
        lines.append("steady state vs F_int/S_d (Eq 28) per constant segment, after settling:")
        lines += _steady_lines(m.steady_state)
    if m.stiffness is not None:
        lines.append(_stiffness_line(m.stiffness))
    if m.voltages is not None:
        lines.append(_voltage_line(m.voltages))
    ob = m.observer
    lines.append(
        "observer error: n/a (needs controller_state and plant_state)" if ob is None
        else "observer error (estimate - truth): " + "; ".join(
            f"{f.name} {_stats(getattr(ob, f.name), *OBSERVER_UNITS[f.name])}"
            for f in fields(ob))
    )  # fmt: skip
    dob = m.dob
    lines.append(
        "disturbance observer: n/a (needs plant_state, controller_state, voltage_command)"
        if dob is None else
        f"disturbance observer ({'on' if dob.active else 'off'}): F_dist_hat - F_dist "
        f"{_stats(dob.error, 'N')} (F_dist itself {_stats(dob.F_dist, 'N')})"
    )  # fmt: skip
    lines += _loops_lines(m.hysteresis)
    lines += _events_line(m)
    lines += _topic_lines(m.topics, m.namespace)
    if m.other_topics:
        lines.append("other topics: " + ", ".join(f"{k} ({v})" for k, v in m.other_topics.items()))
    lines += findings.findings_text(m.findings).splitlines()
    lines += [f"note: {n}" for n in m.notes]
    return "\n".join(lines)
