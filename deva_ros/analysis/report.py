"""Everything ``analyze`` reports about one bag: the metrics (a JSON-ready dict) and a table."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis import cycles, events, metrics
from deva_ros.analysis.metrics import Model
from deva_ros.bag.reader import Aligned, BagContentError, BagData, Series
from deva_ros.sim.force_position import FPCurve

Array = NDArray[np.float64]
BASES = ("plant_state", "joint_states")  # the timeline others are aligned to, in preference


@dataclass
class Analysis:
    """A bag's aligned columns, the columns derived from them, and the metrics."""

    data: BagData
    columns: Aligned
    derived: dict[str, Array] = field(default_factory=dict)  # e.g. F_dist, same rows
    metrics: dict[str, Any] = field(default_factory=dict)
    fp_curves: list[FPCurve] = field(default_factory=list)


def held_before(series: Series, name: str, t: Array) -> Array:
    """Value of ``name`` in effect just before each time t (NaN before the first message):
    the command that drove the plant up to t."""
    idx = np.searchsorted(series["t"], t, side="left") - 1
    values = series[name][np.clip(idx, 0, None)]
    values[idx < 0] = np.nan
    return values


def _base(data: BagData) -> str:
    for base in BASES:
        if base in data.topics:
            return base
    found = ", ".join(sorted(data.topics)) or "none"
    raise BagContentError(
        f"{data.path}: no {data.namespace.rstrip('/')}/joint_states or plant_state messages: "
        f"nothing to align to (contract topics with messages: {found})"
    )


def _dob(analysis: Analysis, model: Model) -> dict[str, Any] | None:
    cols, topics = analysis.columns, analysis.data.topics
    needed = ("plant_delta", "plant_delta_dot", "plant_F_em", "controller_F_ve_hat")
    if "voltage_command" not in topics or not all(metrics.has(cols, n) for n in needed):
        return None
    v1, v2 = (held_before(topics["voltage_command"], f"V{i}_command", cols.t) for i in (1, 2))
    f_dist = metrics.disturbance(cols, model, (v1, v2))
    analysis.derived["F_dist"] = f_dist
    return metrics.dob(cols, f_dist)


def _hysteresis(analysis: Analysis) -> list[dict[str, Any]]:
    cols = analysis.columns
    delta, _ = metrics.position(cols)
    force, _ = metrics.interaction_force(cols)
    loops = cycles.fp_loops(cols, delta, force)
    analysis.fp_curves = [loop.pop("curve") for loop in loops]
    return loops


def analyse(data: BagData, model: Model) -> Analysis:
    """All metrics of a bag (see the module docs of deva_ros.analysis)."""
    base = _base(data)
    cols = Aligned(data.topics, base)
    t = cols.t
    analysis = Analysis(data, cols)
    fault = cols["plant_fault"]
    sections: dict[str, Callable[[], Any]] = {
        "tracking": lambda: metrics.tracking(cols),
        "steady_state": lambda: metrics.steady_state(cols, model),
        "stiffness": lambda: metrics.stiffness(cols),
        "voltages": lambda: metrics.voltages(cols, model),
        "observer": lambda: metrics.observer(cols),
        "dob": lambda: _dob(analysis, model),
        "hysteresis": lambda: _hysteresis(analysis),
        "faults": lambda: events.plant_faults(t, fault),
        "diagnostics": lambda: events.diagnostic_events(data.diagnostics, float(t[0])),
        "topics": lambda: events.topic_rates(data.log_ns),
    }
    analysis.metrics = {
        "bag": str(data.path), "namespace": data.namespace, "namespaces": data.namespaces,
        "base_topic": base, "samples": len(t), "start_time": float(t[0]),
        "duration": float(t[-1] - t[0]),
        "model": {"mass": model.mass, "alpha": model.alpha, "d": model.d},
    }  # fmt: skip
    analysis.metrics |= {name: compute() for name, compute in sections.items()}
    analysis.metrics["other_topics"] = data.other_topics
    analysis.metrics["notes"] = data.notes
    return analysis


# --- the table -------------------------------------------------------------------------------


def _num(x: float | None, scale: float = 1.0, fmt: str = ".4g") -> str:
    return "n/a" if x is None else format(x * scale, fmt)


def _stats(s: dict[str, Any], unit: str, scale: float = 1.0) -> str:
    return f"rms {_num(s['rms'], scale)} {unit}, max {_num(s['max_abs'], scale)} {unit}"


def _steady_lines(ss: dict[str, Any]) -> list[str]:
    head = (
        f"  {'t [s]':>13} {'delta_d [mm]':>12} {'S_d [N/m]':>9} {'b':>6} {'F_int [N]':>10} "
        f"{'e_ss [mm]':>10} {'F/S_d [mm]':>10} {'error':>9} {'raised':>7}"
    )
    lines = [head]
    for s in ss["segments"]:
        rel = "n/a" if s["rel_error"] is None else f"{100 * s['rel_error']:+.3f}%"
        flag = "" if s["settled"] else "  (not settled)"
        lines.append(
            f"  {s['settled_from']:>6.2f}-{s['t_end']:<6.2f} {s['delta_d'] * 1e3:>12.3f} "
            f"{s['S_d']:>9.4g} {s['b']:>6.4g} {s['F_int']:>10.4g} {s['e_ss'] * 1e3:>10.5f} "
            f"{s['F_int_over_S_d'] * 1e3:>10.5f} {rel:>9} {100 * s['raised_fraction']:>6.1f}%"
            + flag
        )
    worst = ss["worst_rel_error"]
    lines.append(
        f"  worst |e_ss - F_int/S_d| / |F_int/S_d| over settled segments: "
        f"{_num(worst, 100, '.3f')} %; {ss['too_short']} segment(s) too short to settle"
    )
    return lines


def _voltage_line(v: dict[str, Any]) -> str:
    parts = []
    for i in (1, 2):
        x = v[f"V{i}"]
        parts.append(
            f"V{i} {_num(x['min'], 1, '.1f')}-{_num(x['max'], 1, '.0f')} V (at u_min "
            f"{_num(x['at_u_min_fraction'], 100, '.1f')} %, at V_max "
            f"{_num(x['at_v_max_fraction'], 100, '.1f')} %, at 0 V "
            f"{_num(x['at_zero_fraction'], 100, '.1f')} %)"
        )
    return "voltages: " + "; ".join(parts)


def _stiffness_line(s: dict[str, Any]) -> str:
    sc = s["S_c"]
    return (
        f"stiffness: S_c > S_d {100 * s['raised_fraction']:.1f} % of the time (S in the law "
        f"raised {100 * s['S_raised_fraction']:.1f} %); S_c [N/m] min {_num(sc['min'])}, mean "
        f"{_num(sc['mean'])}, p95 {_num(sc['p95'])}, max {_num(sc['max'])}; "
        f"infeasible periods {s['infeasible_periods']}"
    )


def _loops_lines(loops: list[dict[str, Any]]) -> list[str]:
    if not loops:
        return ["FP hysteresis loops: none (no periodic motion)"]
    lines = ["FP hysteresis loops (closed integral of F_int d(delta), last full cycle):",
             f"  {'V1 [kV]':>8} {'V2 [kV]':>8} {'f [Hz]':>9} {'A [mm]':>7} {'cycles':>6} "
             f"{'loop area [mJ]':>15}"]  # fmt: skip
    for loop in loops:
        lines.append(
            f"  {loop['V1'] / 1e3:>8.2f} {loop['V2'] / 1e3:>8.2f} {loop['frequency_hz']:>9.4g} "
            f"{loop['amplitude'] * 1e3:>7.2f} {loop['cycles']:>6} {loop['loop_area'] * 1e3:>15.5f}"
        )
    return lines


def _topic_lines(rates: dict[str, dict[str, Any]], namespace: str) -> list[str]:
    lines = [f"topics ({namespace}): {'messages':>9} {'rate [Hz]':>10} {'max gap [ms]':>13} "
             f"{'gaps':>6} {'missing':>8}"]  # fmt: skip
    for topic, r in rates.items():
        lines.append(
            f"  {topic:<18} {r['messages']:>9} {_num(r.get('rate_hz'), 1, '.1f'):>10} "
            f"{_num(r.get('max_interval'), 1e3, '.2f'):>13} {r.get('gaps', 0):>6} "
            f"{r.get('missing_estimate', 0):>8}"
        )
    return lines


def _events_line(m: dict[str, Any]) -> list[str]:
    f, d = m["faults"], m["diagnostics"]
    trips = "n/a" if f is None else f"{f['onsets']} (faulted {100 * f['faulted_fraction']:.1f} %)"
    kinds = ", ".join(f"{k} {n}" for k, n in d["by_kind"].items()) or "none"
    lines = [f"faults: plant supply trips {trips}; /diagnostics: {d['statuses']} statuses, "
             f"{d['events']} events ({kinds})"]  # fmt: skip
    lines += [
        f"  {e['t']:9.3f} s {e['level']:<5} {e['name']}: {e['message']}" for e in d["listed"]
    ]
    return lines


def format_table(m: dict[str, Any]) -> str:
    """The metrics as a plain-text table (positions in mm, the JSON stays SI)."""
    lines = [
        f"bag: {m['bag']} (namespace {m['namespace']}): {m['samples']} samples over "
        f"{m['duration']:.3f} s, aligned to {m['base_topic']}"
    ]
    tr = m["tracking"]
    lines.append(
        "tracking error e = delta - delta_d: n/a (no reference)" if tr is None
        else f"tracking error e = delta - delta_d ({tr['source']}): {_stats(tr, 'mm', 1e3)}"
    )  # fmt: skip
    if m["steady_state"] is not None:
        lines.append("steady state vs F_int/S_d (Eq 28) per constant segment, after settling:")
        lines += _steady_lines(m["steady_state"])
    if m["stiffness"] is not None:
        lines.append(_stiffness_line(m["stiffness"]))
    if m["voltages"] is not None:
        lines.append(_voltage_line(m["voltages"]))
    ob = m["observer"]
    lines.append(
        "observer error: n/a (needs controller_state and plant_state)" if ob is None
        else "observer error (estimate - truth): " + "; ".join(
            f"{k} {_stats(v, u, s)}" for (k, v), (u, s) in zip(
                ob.items(), [("mm", 1e3), ("mm/s", 1e3), ("N", 1), ("N", 1), ("N", 1)],
                strict=True))
    )  # fmt: skip
    dob = m["dob"]
    lines.append(
        "disturbance observer: n/a (needs plant_state, controller_state, voltage_command)"
        if dob is None else
        f"disturbance observer ({'on' if dob['active'] else 'off'}): F_dist_hat - F_dist "
        f"{_stats(dob['error'], 'N')} (F_dist itself {_stats(dob['F_dist'], 'N')})"
    )  # fmt: skip
    lines += _loops_lines(m["hysteresis"])
    lines += _events_line(m)
    lines += _topic_lines(m["topics"], m["namespace"])
    if m["other_topics"]:
        lines.append(
            "other topics: " + ", ".join(f"{k} ({v})" for k, v in m["other_topics"].items())
        )
    lines += [f"note: {n}" for n in m["notes"]]
    return "\n".join(lines)
