"""Figures laid out like the paper's (matplotlib, files only: the Agg backend)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from deva_ros.sim.force_position import FPCurve

# the paper's Fig 5 legend: solid {0,0}, circles {V,0}, dotted {0,V}
_STYLES: dict[str, dict[str, object]] = {
    "off": {"linestyle": "-", "color": "black"},
    "v1": {"linestyle": "none", "marker": "o", "markersize": 3, "markevery": 40, "color": "C0"},
    "v2": {"linestyle": ":", "linewidth": 2, "color": "C3"},
}


def _style(curve: FPCurve) -> tuple[str, dict[str, object]]:
    if np.isnan(curve.v1) or np.isnan(curve.v2):  # a bag without voltage commands
        return f"{curve.amplitude * 1e3:.3g} mm (voltages not recorded)", _STYLES["off"]
    if curve.v1 == 0.0 and curve.v2 == 0.0:
        return "V1 = 0, V2 = 0", _STYLES["off"]
    if curve.v2 == 0.0:
        return f"V1 = {curve.v1 / 1e3:g} kV, V2 = 0", _STYLES["v1"]
    if curve.v1 == 0.0:
        return f"V1 = 0, V2 = {curve.v2 / 1e3:g} kV", _STYLES["v2"]
    return f"V1 = {curve.v1 / 1e3:g} kV, V2 = {curve.v2 / 1e3:g} kV", {}


def plot_fp_curves(curves: list[FPCurve], path: Path) -> None:
    """Fig 5: one panel per frequency, the last cycle of each voltage set, force vs position."""
    frequencies = sorted({c.frequency_hz for c in curves})
    fig, axes = plt.subplots(1, len(frequencies), figsize=(5.5 * len(frequencies), 4.5))
    axes = [axes] if len(frequencies) == 1 else list(axes)
    for panel, (ax, f) in enumerate(zip(axes, frequencies, strict=True)):
        for curve in (c for c in curves if c.frequency_hz == f):
            label, style = _style(curve)
            cycle = curve.last_cycle()
            ax.plot(curve.delta[cycle] * 1e3, curve.force[cycle], label=label, **style)
        rate = f"{f * 1e3:g} mHz" if f < 1.0 else f"{f:g} Hz"
        ax.set_title(f"({chr(ord('a') + panel)}) {rate} position cycles")
        ax.set_xlabel("position delta [mm]")
        ax.set_ylabel("force F [N]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle("Force-position curves (m = 0, F_int = load-cell force)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


GAP_FACTOR = 1.5  # a time step beyond this many nominal periods is a hole in the data
PLOT_BUCKETS = 1500  # min/max pairs per line: finer than the panels' pixel columns


@dataclass(frozen=True)
class Timeline:
    """The time axis of a figure: times from the first sample [s], the holes in them (time
    steps beyond GAP_FACTOR nominal periods), and the buckets a long line is reduced to (its
    min and max per bucket: what the pixel columns show anyway)."""

    t: NDArray[np.float64]  # s, from the first sample
    period: float  # s, the nominal (median) time step
    hole_before: NDArray[np.bool_]  # per sample: a hole precedes it
    missing: int  # samples the holes are worth (each: its length in periods, less one)
    starts: NDArray[np.int64] | None  # first sample of each bucket; None: every sample drawn

    @classmethod
    def of(cls, t: NDArray[np.float64], buckets: int = PLOT_BUCKETS) -> Timeline:
        t = np.asarray(t, dtype=np.float64)
        t = t - t[0] if len(t) else t
        dt = np.diff(t)
        period = float(np.median(dt)) if len(dt) else 0.0
        hole_before = np.zeros(len(t), dtype=bool)
        if period > 0.0:
            hole_before[1:] = dt > GAP_FACTOR * period
        missing = int(np.sum(np.rint(dt[hole_before[1:]] / period) - 1)) if period else 0
        starts = None
        if len(t) > 2 * buckets:
            bucket = np.minimum((t * (buckets / t[-1])).astype(np.int64), buckets - 1)
            new = hole_before.copy()  # a bucket also ends at a hole
            new[0] = True
            new[1:] |= bucket[1:] != bucket[:-1]
            starts = np.flatnonzero(new)
        return cls(t, period, hole_before, missing, starts)

    @property
    def note(self) -> str:
        """How much the figure lacks ('' when nothing)."""
        if not self.missing:
            return ""
        total = len(self.t) + self.missing
        return f"{self.missing} of {total} periods missing (lines broken at the holes)"

    def line(self, y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x, y) to draw for the samples ``y``: every sample, or each bucket's min and max
        in the order they come (NaN ignored); a NaN point where a hole is."""
        y = np.asarray(y, dtype=np.float64)
        if self.starts is None:
            at = np.flatnonzero(self.hole_before)
            return np.insert(self.t, at, np.nan), np.insert(y, at, np.nan)
        starts, ends = self.starts, np.append(self.starts[1:], len(y))
        low, high = np.fmin.reduceat(y, starts), np.fmax.reduceat(y, starts)
        rising = y[starts] <= y[ends - 1]
        pairs = np.where(rising[:, None], np.column_stack((low, high)),
                         np.column_stack((high, low)))  # fmt: skip
        x = np.repeat(self.t[starts], 2)
        at = 2 * np.flatnonzero(self.hole_before[starts])
        return np.insert(x, at, np.nan), np.insert(pairs.reshape(-1), at, np.nan)


def plot_closed_loop(
    columns: Mapping[str, NDArray[np.float64]],
    path: Path,
    title: str,
    ideal: NDArray[np.float64] | None = None,
    *,
    note: str = "",
) -> None:
    """Paper Figs 6-10: position and reference, stiffness, voltages, F_ve, error, F_dist.
    Time runs from the first sample; lines break where samples are missing (a NaN value, or
    a time step over GAP_FACTOR nominal periods), and the title says how many are (with
    ``note``, the caller's account of other losses, below)."""
    time = Timeline.of(columns["t"])
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True)

    def draw(ax: Any, y: NDArray[np.float64], *style: str, **kwargs: Any) -> None:
        ax.plot(*time.line(y), *style, **kwargs)

    ax = axes[0, 0]
    draw(ax, columns["delta_d"] * 1e3, "k--", label="delta_d")
    draw(ax, columns["plant_delta"] * 1e3, "C0", label="delta")
    if ideal is not None:
        draw(ax, ideal * 1e3, "C2:", label="delta ideal (Eq 28)")
    ax.set_ylabel("position [mm]")
    ax = axes[0, 1]
    draw(ax, columns["S_d_command"], "k--", label="S_d desired")
    draw(ax, columns["controller_S_c"], "C1", label="S_c = alpha (u1 + u2)")
    if not np.allclose(columns["controller_S"], columns["S_d_command"], equal_nan=True):
        draw(ax, columns["controller_S"], "C4", label="S in the law (raised)")
    ax.set_ylabel("stiffness [N/m]")
    ax = axes[1, 0]
    draw(ax, columns["V1_command"] / 1e3, "C0", label="V1")
    draw(ax, columns["V2_command"] / 1e3, "C3", label="V2")
    ax.set_ylabel("voltage command [kV]")
    ax = axes[1, 1]
    draw(ax, columns["plant_F_ve"], "C0", label="F_ve (plant)")
    draw(ax, columns["controller_F_ve_hat"], "C1--", label="F_ve_hat (observer)")
    ax.set_ylabel("viscoelastic force [N]")
    ax = axes[2, 0]
    error = (columns["plant_delta"] - columns["delta_d"]) * 1e3
    draw(ax, error, "C0", label="e = delta - delta_d")
    draw(ax, columns["plant_F_int"] / columns["S_d_command"] * 1e3, "k:", label="F_int / S_d")
    ax.set_ylabel("error [mm]")
    ax = axes[2, 1]
    draw(ax, columns["controller_F_dist_hat"], "C1", label="F_dist_hat (DOB)")
    if "F_dist" in columns:  # known offline only
        draw(ax, columns["F_dist"], "k:", label="F_dist (unexplained by the model)")
    ax.set_ylabel("disturbance [N]")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=8)
    for a in axes[2]:
        a.set_xlabel("time from the start [s]")
    lines = [line for line in (title, time.note, note) if line]
    fig.suptitle("\n".join(lines))
    # fixed margins (what tight_layout finds for these panels; it costs a draw of its own)
    fig.subplots_adjust(left=0.065, right=0.985, bottom=0.065, top=0.97 - 0.024 * len(lines),
                        wspace=0.2, hspace=0.1)  # fmt: skip
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_force_record(
    columns: Mapping[str, NDArray[np.float64]],
    path: Path,
    title: str,
    fitted: Mapping[str, NDArray[np.float64]] | None = None,
) -> None:
    """An imposed-motion record (or any run with load-cell force): position and voltage
    commands, force in time, force against position. With ``fitted`` (``t``, ``force`` [N]
    and ``residual`` [N] of a model, e.g. identify's, on a time grid of its own) the model's
    force is drawn over the measured one and its residual in a panel of its own."""
    time = Timeline.of(columns["t"])
    rows = 3 if fitted is not None else 2
    fig, axes = plt.subplots(rows, 2, figsize=(12, 3.2 * rows))
    t0 = float(columns["t"][0])

    def draw(ax: Any, y: NDArray[np.float64], *style: str, **kwargs: Any) -> None:
        ax.plot(*time.line(y), *style, **kwargs)

    draw(axes[0, 0], columns["delta_measured"] * 1e3, "C0", label="delta (measured)")
    axes[0, 0].set_ylabel("position [mm]")
    draw(axes[0, 1], columns["V1_command"] / 1e3, "C0", label="V1")
    draw(axes[0, 1], columns["V2_command"] / 1e3, "C3", label="V2")
    axes[0, 1].set_ylabel("voltage command [kV]")
    draw(axes[1, 0], columns["force_measured"], "C7", label="F_int (load cell)")
    axes[1, 0].set_ylabel("force [N]")
    fp = axes[1, 1]
    fp.plot(columns["delta_measured"] * 1e3, columns["force_measured"], "C7", linewidth=0.6,
            label="measured")  # fmt: skip
    if fitted is not None:
        draw(axes[1, 0], fitted["force"], "C1", linewidth=0.8, label="model (fitted)")
        fp.plot(columns["delta_measured"] * 1e3, fitted["force"], "C1--", linewidth=0.6,
                label="model (fitted)")  # fmt: skip
        res = axes[2, 0]
        res.plot(fitted["residual_t"] - t0, fitted["residual"] * 1e3, "C3", linewidth=0.6,
                 label="model - measured (smoothed)")  # fmt: skip
        res.set_ylabel("residual [mN]")
        res.set_xlabel("time from the start [s]")
        spread = axes[2, 1]
        spread.hist(fitted["residual"] * 1e3, bins=60, color="C3")
        spread.set_xlabel("residual [mN]")
        spread.set_ylabel("samples")
    fp.set_xlabel("position delta [mm]")
    fp.set_ylabel("force F_int [N]")
    axes[1, 0].set_xlabel("time from the start [s]")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    lines = [line for line in (title, time.note) if line]
    fig.suptitle("\n".join(lines))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
