"""Closed-loop metrics from time-aligned columns (names as in ``deva_ros.bag.reader.NAMES``).

Every function takes a mapping of equally long columns (one row per base sample, times ``t``
[s]) and returns plain JSON-ready values (floats, None where a quantity is not available).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter

from deva_ros.params import ControllerParams

Columns = Mapping[str, NDArray[np.float64]]
Array = NDArray[np.float64]

RAISE_TOLERANCE = 1e-6  # S_c > S_d (1 + this) counts as a raised stiffness
SETTLE_TIME_CONSTANTS = 10.0  # settling = 10 slowest time constants of Eq 28 (e^-10 = 5e-5)
MIN_WINDOW = 10  # samples of a settled window
SEGMENT_SIGNALS = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command")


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


def has(cols: Columns, name: str) -> bool:
    """Whether column ``name`` holds any finite value."""
    return name in cols and bool(np.isfinite(cols[name]).any())


def _f(x: float | np.floating[Any]) -> float | None:
    """A JSON-ready float (None for NaN and infinities)."""
    x = float(x)
    return x if math.isfinite(x) else None


def error_stats(x: Array) -> dict[str, float | int | None]:
    """RMS and largest magnitude of the finite samples of ``x``."""
    x = x[np.isfinite(x)]
    if not len(x):
        return {"rms": None, "max_abs": None, "samples": 0}
    return {"rms": _f(np.sqrt(np.mean(x * x))), "max_abs": _f(np.max(np.abs(x))),
            "samples": len(x)}  # fmt: skip


def spread(x: Array) -> dict[str, float | None]:
    """min, mean, median, 95th percentile and max of the finite samples."""
    x = x[np.isfinite(x)]
    if not len(x):
        return dict.fromkeys(("min", "mean", "p50", "p95", "max"))
    p50, p95 = np.percentile(x, (50, 95))
    return {"min": _f(x.min()), "mean": _f(x.mean()), "p50": _f(p50), "p95": _f(p95),
            "max": _f(x.max())}  # fmt: skip


def position(cols: Columns) -> tuple[Array, str]:
    """delta [m]: the plant's ground truth when recorded, else the measurement."""
    name = "plant_delta" if has(cols, "plant_delta") else "delta_measured"
    return cols[name], name


def interaction_force(cols: Columns) -> tuple[Array, str]:
    """F_int [N] as the controller sees it: the load cell, else the plant's truth."""
    name = "force_measured" if has(cols, "force_measured") else "plant_F_int"
    return cols[name], name


def tracking(cols: Columns) -> dict[str, Any] | None:
    """e = delta - delta_d: RMS and max |e| [m]; None without a reference."""
    if not has(cols, "delta_d"):
        return None
    delta, source = position(cols)
    return {"source": source, **error_stats(delta - cols["delta_d"])}


# --- steady state per constant segment (Eq 28: S_d e = F_int at rest) ------------------------


def constant_segments(signals: Sequence[Array], min_length: int) -> list[tuple[int, int]]:
    """[start, end) index ranges where every signal is finite and constant (relative changes
    below 1e-9), at least ``min_length`` samples long."""
    n = len(signals[0])
    change = np.zeros(n, dtype=bool)
    bad = np.zeros(n, dtype=bool)
    for x in signals:
        bad |= ~np.isfinite(x)
        with np.errstate(invalid="ignore"):
            change[1:] |= np.abs(np.diff(x)) > 1e-9 * np.maximum(1.0, np.abs(x[1:]))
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


def segment_force(cols: Columns) -> Array:
    """The force that defines constant segments: the commanded external force when recorded,
    else the plant's F_int, else the load cell."""
    for name in ("external_force", "plant_F_int", "force_measured"):
        if has(cols, name):
            return cols[name]
    return np.full(len(cols["t"]), np.nan)


def _segment(cols: Columns, e: Array, force: Array, raised: Array, a: int, w: int, b: int,
             t: Array) -> dict[str, Any]:  # fmt: skip
    """Figures of one segment [a, b) settled from w on."""
    S_d, damping = float(cols["S_d_command"][a]), float(cols["b_command"][a])
    window = slice(w, b)
    half = (w + b) // 2
    e_ss, f_int = float(np.mean(e[window])), float(np.mean(force[window]))
    expected = f_int / S_d
    drift = float(np.mean(e[half:b]) - np.mean(e[w:half]))
    rel = (e_ss - expected) / abs(expected) if abs(expected) > 1e-9 else None
    return {
        "t_start": _f(t[a] - t[0]), "t_end": _f(t[b - 1] - t[0]), "settled_from": _f(t[w] - t[0]),
        "delta_d": _f(cols["delta_d"][a]), "S_d": S_d, "b": damping, "F_int": f_int,
        "e_ss": e_ss, "F_int_over_S_d": expected, "error": e_ss - expected, "rel_error": rel,
        "drift": drift, "settled": abs(drift) <= 0.01 * abs(expected) + 1e-7,
        "raised_fraction": _f(np.mean(raised[window])),
    }  # fmt: skip


def steady_state(cols: Columns, model: Model) -> dict[str, Any] | None:
    """Per segment of constant reference, impedance and force: the mean error e after
    settling against F_int / S_d (Eq 28 at rest); None without reference and impedance."""
    if not all(has(cols, name) for name in SEGMENT_SIGNALS):
        return None
    t = cols["t"]
    delta, _ = position(cols)
    e = delta - cols["delta_d"]
    force, _ = interaction_force(cols)
    raised = stiffness_raised(cols)
    signals = [cols[name] for name in SEGMENT_SIGNALS] + [segment_force(cols)]
    segments, short = [], 0
    for a, b in constant_segments(signals, 2 * MIN_WINDOW):
        settle = settle_time(model.mass, cols["b_command"][a], cols["S_d_command"][a])
        w = int(np.searchsorted(t, t[a] + settle)) if math.isfinite(settle) else b
        if b - w < MIN_WINDOW or w < a:
            short += 1
            continue
        segments.append(_segment(cols, e, force, raised, a, w, b, t))
    rel = [abs(s["rel_error"]) for s in segments if s["settled"] and s["rel_error"] is not None]
    return {"segments": segments, "too_short": short, "worst_rel_error": max(rel, default=None)}


# --- stiffness, voltages --------------------------------------------------------------------


def _desired_stiffness(cols: Columns) -> Array:
    """S_d [N/m] the controller used (its report), else the impedance command."""
    return cols["controller_S_d"] if has(cols, "controller_S_d") else cols["S_d_command"]


def stiffness_raised(cols: Columns) -> Array:
    """1.0 where the co-contraction S_c was raised above S_d (MODEL.md §5), else 0.0."""
    if not has(cols, "controller_S_c"):
        return np.zeros(len(cols["t"]))
    return (cols["controller_S_c"] > _desired_stiffness(cols) * (1 + RAISE_TOLERANCE)) * 1.0


def stiffness(cols: Columns) -> dict[str, Any] | None:
    """How often and how far the stiffness was raised; S_c = alpha (u1 + u2) statistics."""
    if not has(cols, "controller_S_c"):
        return None
    S_c, S_d = cols["controller_S_c"], _desired_stiffness(cols)
    law_raised = cols["controller_S"] > S_d * (1 + RAISE_TOLERANCE)
    return {
        "raised_fraction": _f(np.mean(stiffness_raised(cols))),
        "S_raised_fraction": _f(np.mean(law_raised)),
        "S_c": spread(S_c),
        "max_raise": _f(np.nanmax(S_c - S_d)),
        "sigma_max": _f(np.nanmax(cols["controller_sigma"])),
        "infeasible_periods": int(np.nansum(cols["controller_infeasible"] > 0.5)),
    }


def voltages(cols: Columns, model: Model) -> dict[str, Any] | None:
    """Per input: commanded range [V], fraction of time at u_min, at V_max and at 0 V; the
    range the supplies really gave when the plant's truth is recorded."""
    if not has(cols, "V1_command"):
        return None
    out: dict[str, Any] = {"u_min": model.u_min, "v_max": model.v_max}
    at_min = np.zeros(len(cols["t"]), dtype=bool)
    for i in (1, 2):
        v = cols[f"V{i}_command"]
        finite = v[np.isfinite(v)]
        low = (v > 0.0) & (v * v <= model.u_min * (1 + RAISE_TOLERANCE))
        at_min |= low
        out[f"V{i}"] = {
            "min": _f(finite.min()), "max": _f(finite.max()),
            "at_u_min_fraction": _f(np.mean(low)),
            "at_v_max_fraction": _f(np.mean(v >= model.v_max * (1 - RAISE_TOLERANCE))),
            "at_zero_fraction": _f(np.mean(v == 0.0)),
        }  # fmt: skip
        if has(cols, f"plant_V{i}"):
            out[f"V{i}"]["supply"] = {
                "min": _f(np.nanmin(cols[f"plant_V{i}"])),
                "max": _f(np.nanmax(cols[f"plant_V{i}"])),
            }
    out["either_at_u_min_fraction"] = _f(np.mean(at_min))
    return out


# --- estimators against the plant's ground truth --------------------------------------------

OBSERVED = (  # (estimate, truth) of the state observer (Eq 22-24)
    ("delta", "controller_delta_hat", "plant_delta"),
    ("delta_dot", "controller_delta_dot_hat", "plant_delta_dot"),
    ("gamma1", "controller_gamma1_hat", "plant_gamma1"),
    ("gamma2", "controller_gamma2_hat", "plant_gamma2"),
    ("F_ve", "controller_F_ve_hat", "plant_F_ve"),
)


def observer(cols: Columns) -> dict[str, Any] | None:
    """Estimate - truth of each observed quantity (SI units); None without both topics."""
    if not (has(cols, "controller_delta_hat") and has(cols, "plant_delta")):
        return None
    return {name: error_stats(cols[est] - cols[true]) for name, est, true in OBSERVED}


def disturbance(cols: Columns, model: Model, u_held: tuple[Array, Array]) -> Array:
    """F_dist [N], the force the controller's model does not explain (MODEL.md §6):
    m delta'' = F_int - F_ve_hat - F_em_model(delta, u) + F_dist, u = V^2 of the commands
    held before each sample. With the plant's truth this is
    F_dist = (F_ve_hat - F_ve) + (F_em_model - F_em) + (F_int - F_int measured) + f,
    where f = m delta'' - (F_int - F_ve - F_em) is the force nothing recorded explains (an
    unmeasured disturbance; m: the model's). delta'' is differentiated from the true delta';
    a 5-sample running median of f drops the spikes differentiating leaves at jumps."""
    t = cols["t"]
    accel = np.gradient(cols["plant_delta_dot"], t) if len(t) > 1 else np.zeros(len(t))
    f_int, f_ve, f_em = cols["plant_F_int"], cols["plant_F_ve"], cols["plant_F_em"]
    measured, _ = interaction_force(cols)
    model_f_em = model.f_em(cols["plant_delta"], u_held[0] ** 2, u_held[1] ** 2)
    unexplained = median_filter(model.mass * accel - (f_int - f_ve - f_em), size=5, mode="nearest")
    return (
        (cols["controller_F_ve_hat"] - f_ve)
        + (model_f_em - f_em)
        + (f_int - measured)
        + unexplained
    )


def dob(cols: Columns, f_dist: Array | None) -> dict[str, Any] | None:
    """Disturbance observer: F_dist_hat - F_dist (Eq 33-39) and the size of F_dist."""
    if f_dist is None or not has(cols, "controller_F_dist_hat"):
        return None
    f_hat = cols["controller_F_dist_hat"]
    return {
        "active": bool(np.nanmax(np.abs(f_hat)) > 0.0),
        "error": error_stats(f_hat - f_dist),
        "F_dist": error_stats(f_dist),
    }
