"""Per-member metrics of one batch (members sharing their profiles), from its BatchResult.

Everything is computed over the recorded samples (every ``record_every``-th period, at t_k):
fractions are of those samples. The definitions follow ``deva_ros.analysis.metrics`` (the
raise tolerance, the settling rule of the steady-state segments) and the ideal response of
Eq 28 (``deva_ros.sim.closed_loop.ideal_response``); ``test/sweep/test_sweep_metrics.py`` checks
them against ``analyze``'s metrics of the same run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.metrics import (
    MIN_WINDOW,
    RAISE_TOLERANCE,
    constant_segments,
    settle_time,
)
from deva_ros.physics.films import FilmModel
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sim.batch import BatchResult
from deva_ros.sim.closed_loop import ideal_response
from deva_ros.sweep.columns import DIVERGE_WINDOW, SEGMENT_PREFIX

Arr = NDArray[np.float64]
G = TypeVar("G", bound=np.generic)


def _profiles(sc: ClosedLoopScenario, t: Arr) -> dict[str, Arr]:
    """The shared inputs at the recorded times, named as analysis columns."""
    ref = sc.delta_d.sample_array(t)
    return {
        "t": t, "delta_d": ref[0], "delta_d_dot": ref[1], "delta_d_ddot": ref[2],
        "S_d_command": sc.S_d.sample_array(t)[0], "b_command": sc.b.sample_array(t)[0],
        "external_force": sc.external_force.sample_array(t)[0],
    }  # fmt: skip


def _by(
    members: Sequence[ClosedLoopScenario], key: Callable[[ClosedLoopScenario], Hashable]
) -> dict[Hashable, list[int]]:
    """Member indices grouped by ``key(member)``, in order of appearance."""
    out: dict[Hashable, list[int]] = {}
    for i, m in enumerate(members):
        out.setdefault(key(m), []).append(i)
    return out


def _ideal_deviation(
    members: Sequence[ClosedLoopScenario], cols: dict[str, Arr], delta: Arr, velocity: Arr
) -> Arr:
    """delta - delta_ideal (N, n), each from its plant's recorded state at t = 0 (delta,
    velocity: (N, n)): one ideal response per distinct (model m, constant force, initial
    state)."""
    dev = np.full(delta.shape, np.nan)
    if len(cols["t"]) < 2:
        return dev
    start = [(float(delta[i, 0]), float(velocity[i, 0])) for i in range(len(members))]
    keys = [(m.controller.mass, m.plant.environment.external_force, *start[i])
            for i, m in enumerate(members)]  # fmt: skip
    groups: dict[tuple[float, ...], list[int]] = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    for (mass, force, delta0, velocity0), idx in groups.items():
        f_int = cols["external_force"] + force
        ideal = ideal_response({**cols, "plant_F_int": f_int}, mass=mass, delta0=delta0,
                               velocity0=velocity0)  # fmt: skip
        dev[idx] = delta[idx] - ideal
    return dev


def _segments(
    members: Sequence[ClosedLoopScenario], cols: dict[str, Arr], e: Arr
) -> dict[str, Arr]:
    """Per constant segment (analysis.metrics.steady_state's rule, vectorised over the
    members): e_ss - F_int / S_d after settling (10 time constants of Eq 28), NaN when the
    segment is too short or not settled; and the worst relative error. e: (N, n)."""
    t, n = cols["t"], len(members)
    names = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command")
    signals = [cols[k] for k in names] + [cols["external_force"]]
    out: dict[str, Arr] = {}
    worst = np.full(n, np.nan)
    by_mass = _by(members, lambda m: m.controller.mass)
    force = np.array([m.plant.environment.external_force for m in members])
    for a, b in constant_segments(signals, 2 * MIN_WINDOW):
        S, damping = float(cols["S_d_command"][a]), float(cols["b_command"][a])
        column = np.full(n, np.nan)
        for mass, idx in by_mass.items():
            settle = settle_time(float(mass), damping, S)  # type: ignore[arg-type]  # _by's keys (Hashable) are masses here
            w = int(np.searchsorted(t, t[a] + settle)) if math.isfinite(settle) else b
            if b - w < MIN_WINDOW or w < a:
                continue
            half = (w + b) // 2
            ei = e[idx]
            e_ss = ei[:, w:b].mean(axis=1)
            expected = (cols["external_force"][w:b].mean() + force[idx]) / S
            drift = ei[:, half:b].mean(axis=1) - ei[:, w:half].mean(axis=1)
            settled = np.abs(drift) <= 0.01 * np.abs(expected) + 1e-7
            error = np.where(settled, e_ss - expected, np.nan)
            column[idx] = error
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(np.abs(expected) > 1e-9, np.abs(error) / np.abs(expected), np.nan)
            worst[idx] = np.fmax(worst[idx], rel)
        out[f"{SEGMENT_PREFIX}{t[a] - t[0]:g}"] = column
    out["ss_worst_rel_error"] = worst
    return out


def _diverged_at(t: Arr, infeasible: NDArray[np.bool_], lost: NDArray[np.bool_]) -> Arr:
    """First time [s] the loop lost control per member (NaN: never); arrays (N, n).
    ``lost``: samples with |delta| >= d or non-finite values."""
    members, n = infeasible.shape
    h = float(t[1] - t[0]) if n > 1 else DIVERGE_WINDOW
    w = min(max(1, round(DIVERGE_WINDOW / h)), n)
    counts = np.cumsum(np.hstack([np.zeros((members, 1)), infeasible]), axis=1)
    saturated = (counts[:, w:] - counts[:, :-w]) >= 0.5 * w  # (N, n - w + 1) window starts
    first = np.full(members, np.nan)
    for j in np.flatnonzero(saturated.any(axis=1) | lost.any(axis=1)):
        starts = np.flatnonzero(saturated[j])
        k = np.flatnonzero(infeasible[j, starts[0] :])[0] + starts[0] if len(starts) else n
        bad = np.flatnonzero(lost[j])
        first[j] = t[min(k, bad[0] if len(bad) else n)]
    return first


def _margins(members: Sequence[ClosedLoopScenario]) -> Arr:
    """The stability check's fast spectral radius per member (one check per distinct
    controller model and supply bandwidth; the members share their profiles)."""
    from deva_ros.control.margins import scenario_margin

    out = np.empty(len(members))
    for idx in _by(members, lambda m: (m.controller, m.plant.supply.bandwidth_hz)).values():
        out[idx] = scenario_margin(members[idx[0]]).fast_radius
    return out


def _field_max(members: Sequence[ClosedLoopScenario], delta: Arr, V1: Arr, V2: Arr) -> Arr:
    """Largest V / t of either film [V/m] (t at the sampled delta; x1 = d + delta carries V1,
    x2 = d - delta carries V2); arrays (N, n)."""
    out = np.empty(len(members))
    for idx in _by(members, lambda m: _geometry(m.plant.films)).values():
        model = FilmModel(members[idx[0]].plant.films)
        d = model.d
        f1 = V1[idx] / model.thickness(d + delta[idx])
        f2 = V2[idx] / model.thickness(d - delta[idx])
        out[idx] = np.nanmax(np.maximum(f1, f2), axis=1)
    return out


def _geometry(films: object) -> tuple[float, ...]:
    """The film parameters the thickness depends on."""
    return tuple(getattr(films, k) for k in ("r_M", "r_m", "d", "t0", "lambda_p", "lambda_r"))


def _rows(x: NDArray[G]) -> NDArray[G]:
    """(n, N) records -> (N, n), one C-contiguous row per member: every reduction along a
    row then adds in the same order whatever N is (a member's figures do not depend on the
    chunk it ran in)."""
    return np.ascontiguousarray(x.T)


def member_metrics(
    members: Sequence[ClosedLoopScenario], result: BatchResult
) -> dict[str, NDArray[np.generic]]:
    """The metric columns (``columns.METRICS``, then one per steady-state segment) of a batch of
    members that share their profiles (``group_key``), from ``run_batch(members)``."""
    first = members[0]
    t = result.t
    cols = _profiles(first, t)
    delta, V1, V2, S_c = (_rows(x) for x in (result.delta, result.V1, result.V2, result.S_c))
    velocity = _rows(result.velocity)
    infeasible = _rows(result.infeasible)

    def column(values: Sequence[float]) -> Arr:
        return np.array(values, dtype=float)[:, None]

    with np.errstate(invalid="ignore"):
        e = delta - cols["delta_d"]
        dev = _ideal_deviation(members, cols, delta, velocity)
        finite = np.isfinite(delta) & np.isfinite(V1) & np.isfinite(V2)
        lost = ~finite | (np.abs(delta) >= column([m.plant.films.d for m in members]))
    diverged_at = _diverged_at(t, infeasible, lost)
    raised = S_c > cols["S_d_command"] * (1.0 + RAISE_TOLERANCE)
    u_min = column([m.controller.u_min for m in members])
    v_max = column([m.controller.v_max for m in members])
    at_min = np.zeros(delta.shape, dtype=bool)
    at_max = np.zeros(delta.shape, dtype=bool)
    for v in (V1, V2):
        at_min |= (v > 0.0) & (v * v <= u_min * (1.0 + RAISE_TOLERANCE))
        at_max |= v >= v_max * (1.0 - RAISE_TOLERANCE)
    field_max = _field_max(members, delta, V1, V2)
    breakdown = np.array([m.plant.supply.breakdown_field for m in members])
    checked = np.array([m.plant.supply.breakdown_check for m in members])
    mass = np.array([m.plant.mass for m in members])
    b_max = float(np.max(cols["b_command"]))
    with np.errstate(divide="ignore"):  # m = 0: inf
        bT_over_m = b_max / (mass * first.controller.control_rate_hz)
    radius = _margins(members)
    out: dict[str, NDArray[np.generic]] = {
        "stable": np.isnan(diverged_at),
        "predicted_stable": radius < 1.0,
        "spectral_radius": radius,
        "diverged_at": diverged_at,
        "rms_error": np.sqrt(np.mean(e * e, axis=1)),
        "max_error": np.max(np.abs(e), axis=1),
        "rms_dev_ideal": np.sqrt(np.mean(dev * dev, axis=1)),
        "max_dev_ideal": np.max(np.abs(dev), axis=1),
    }
    segments = _segments(members, cols, e)
    out["ss_worst_rel_error"] = segments.pop("ss_worst_rel_error")
    out.update({
        "raised_fraction": raised.mean(axis=1),
        "S_c_max": S_c.max(axis=1),
        "V_min": np.minimum(V1.min(axis=1), V2.min(axis=1)),
        "V_max": np.maximum(V1.max(axis=1), V2.max(axis=1)),
        "u_min_fraction": at_min.mean(axis=1),
        "v_max_fraction": at_max.mean(axis=1),
        "infeasible_fraction": infeasible.mean(axis=1),
        "field_max": field_max,
        "breakdown_trip": checked & (field_max >= breakdown),
        "bT_over_m": bT_over_m,
    })  # fmt: skip
    out.update(segments)
    return out
