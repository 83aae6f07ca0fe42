"""Figures of a finished sweep (matplotlib, Agg backend, PNG files).

- 1-D grid (``grid.png``): the main metrics against the axis, diverged members marked, the
  sampled-data bound b T / m = 2 drawn where the grid crosses it.
- 2-D grid (``heatmap.png``): one heat map per main metric over the first two axes (cell:
  the mean over its Monte-Carlo members), diverged cells hatched and left out of the colour
  scale, the contour b T / m = 2 drawn over them.
- Monte-Carlo (``montecarlo.png``): histograms of the main metrics over the stable members
  and the worst members' parameters.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyarrow as pa
from matplotlib.collections import PatchCollection
from matplotlib.colors import LogNorm
from matplotlib.patches import Patch, Rectangle

from deva_ros.sweep.report import RANK_BY, column, worst
from deva_ros.sweep.spec import Sweep

MAIN = (  # (column, label, scale to the unit shown)
    ("rms_error", "RMS error e [mm]", 1e3),
    ("rms_dev_ideal", "RMS(delta - delta_ideal) [mm]", 1e3),
    ("S_c_max", "max S_c [N/m]", 1.0),
    ("V_max", "max voltage [kV]", 1e-3),
)
BOUND = 2.0  # b T / m (MODEL.md §5)


def draw(table: pa.Table, sweep: Sweep, out: Path) -> list[Path]:
    """Every figure the sweep's shape calls for; returns the files written."""
    paths = []
    if len(sweep.axes) == 1:
        paths.append(_grid_1d(table, sweep, out / "grid.png"))
    elif len(sweep.axes) >= 2:
        paths.append(_heatmap(table, sweep, out / "heatmap.png"))
    if sweep.spec.samples > 1:
        paths.append(_monte_carlo(table, sweep, out / "montecarlo.png"))
    return paths


def _cell_values(
    table: pa.Table, sweep: Sweep, name: str, *, stable_only: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of the first two axes: the mean of ``name`` over the cell's stable members
    (all members: ``stable_only=False``) and the fraction of diverged members, shape
    (len(axis 0), len(axis 1))."""
    shape = tuple(len(a.values) for a in sweep.axes[:2])
    total, count, diverged, members = (np.zeros(shape) for _ in range(4))
    values, stable = column(table, name), column(table, "stable").astype(bool)
    for row, i in enumerate(column(table, "member").astype(int)):
        k = sweep.cell(i)[:2]
        members[k] += 1
        if (stable[row] or not stable_only) and np.isfinite(values[row]):
            total[k] += values[row]
            count[k] += 1
        diverged[k] += not stable[row]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan), diverged / members


def _title(sweep: Sweep) -> str:
    """ "sweep of fig10 (--set duration=1.0, ...)"."""
    sets = f" (--set {', '.join(sweep.spec.sets)})" if sweep.spec.sets else ""
    return f"sweep of {Path(sweep.spec.scenario).stem}{sets}"


def _bound_text(field: np.ndarray) -> str:
    finite = field[np.isfinite(field)]
    if not len(finite) or (finite.min() < BOUND < finite.max()):
        return "dashed: b T / m = 2"
    return f"b T / m = 2 outside the grid (b T / m = {finite.min():.3g} .. {finite.max():.3g})"


def _ticks(ax: plt.Axes, sweep: Sweep) -> None:
    for setter, label_setter, axis in ((ax.set_xticks, ax.set_xlabel, sweep.axes[0]),
                                       (ax.set_yticks, ax.set_ylabel, sweep.axes[1])):  # fmt: skip
        n = len(axis.values)
        step = max(1, n // 8)
        setter(range(0, n, step), [f"{v:g}" if isinstance(v, float) else str(v)
                                   for v in axis.values[::step]])  # fmt: skip
        label_setter(axis.name)


def _heatmap(table: pa.Table, sweep: Sweep, path: Path) -> Path:
    field, _ = _cell_values(table, sweep, "bT_over_m", stable_only=False)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    for ax, (name, label, scale) in zip(axes.flat, MAIN, strict=True):
        mean, diverged = _cell_values(table, sweep, name)
        data = np.ma.masked_invalid(np.where(diverged > 0, np.nan, mean * scale)).T
        cmap = plt.get_cmap("viridis").copy()
        cmap.set_bad("lightgray")
        positive = data.compressed()[data.compressed() > 0]
        norm = LogNorm() if len(positive) and positive.max() > 100 * positive.min() else None
        mesh = ax.imshow(data, origin="lower", cmap=cmap, norm=norm, aspect="auto",
                         interpolation="nearest")  # fmt: skip
        fig.colorbar(mesh, ax=ax, label=label)
        cells = [Rectangle((x - 0.5, y - 0.5), 1, 1)
                 for x, y in zip(*np.nonzero(diverged > 0), strict=True)]  # fmt: skip
        ax.add_collection(PatchCollection(cells, facecolor="none", hatch="xx",
                                          edgecolor="black", linewidth=0))  # fmt: skip
        if min(field.shape) > 1 and np.isfinite(field).all():
            ax.contour(field.T, levels=[BOUND], colors="red", linestyles="--", linewidths=1.5)
        _ticks(ax, sweep)
        ax.set_title(label, fontsize=10)
    handles = [Patch(facecolor="lightgray", hatch="xx", edgecolor="black", label="diverged"),
               plt.Line2D([], [], color="red", linestyle="--", label="b T / m = 2")]  # fmt: skip
    fig.legend(handles=handles, loc="lower center", ncol=2)
    extra = (
        f", mean over {sweep.samples} Monte-Carlo members per cell" if sweep.samples > 1 else ""
    )
    fig.suptitle(f"{_title(sweep)}: {sweep.size} members{extra}; {_bound_text(field)}",
                 fontsize=11)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _grid_1d(table: pa.Table, sweep: Sweep, path: Path) -> Path:
    axis = sweep.axes[0]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in axis.values)
    members = column(table, "member").astype(int)
    x_index = np.array([sweep.cell(i)[0] for i in members])
    x = np.array(axis.values, dtype=float)[x_index] if numeric else x_index.astype(float)
    stable = column(table, "stable").astype(bool)
    field = column(table, "bT_over_m")
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (name, label, scale) in zip(axes.flat, MAIN, strict=True):
        y = column(table, name) * scale
        ax.plot(x[stable], y[stable], "o", color="C0", markersize=4, label="stable")
        ax.plot(x[~stable], y[~stable], "x", color="C3", markersize=7, label="diverged")
        crossing = _crossing(x, field)
        if crossing is not None:
            ax.axvline(crossing, color="red", linestyle="--", label="b T / m = 2")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(axis.name)
        if not numeric:
            ax.set_xticks(range(len(axis.values)), [str(v) for v in axis.values])
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"{_title(sweep)} over {axis.name}: {sweep.size} members; "
                 f"{_bound_text(field)}", fontsize=11)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _crossing(x: np.ndarray, field: np.ndarray) -> float | None:
    """The x where b T / m crosses the bound (linear between the members around it)."""
    order = np.argsort(x)
    x, f = x[order], field[order]
    for k in range(len(x) - 1):
        if np.isfinite(f[k : k + 2]).all() and (f[k] - BOUND) * (f[k + 1] - BOUND) <= 0:
            if f[k + 1] == f[k]:
                return float(x[k])
            return float(x[k] + (BOUND - f[k]) * (x[k + 1] - x[k]) / (f[k + 1] - f[k]))
    return None


def _monte_carlo(table: pa.Table, sweep: Sweep, path: Path) -> Path:
    stable = column(table, "stable").astype(bool)
    fig = plt.figure(figsize=(12, 8))
    grid = fig.add_gridspec(2, 3)
    for k, (name, label, scale) in enumerate(MAIN):
        ax = fig.add_subplot(grid[k // 2, k % 2])
        values = column(table, name)[stable] * scale
        values = values[np.isfinite(values)]
        if len(values) and np.ptp(values) > 1e-9 * np.abs(values).max():
            ax.hist(values, bins=min(50, max(5, len(values) // 20)), color="C0")
        elif len(values):  # one value (to 1e-9): no bins to spread it over
            ax.axvline(values[0], color="C0", linewidth=3, label=f"all {values[0]:.6g}")
            ax.legend(fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("members")
        ax.grid(True, alpha=0.3)
    ax = fig.add_subplot(grid[:, 2])
    ax.axis("off")
    shown = list(sweep.columns)[:4]
    rows = table.take(worst(table, 12)).to_pylist()
    header = ["member", *shown, f"{RANK_BY} [mm]"]
    cells = [
        [str(r["member"]), *(_short(r[c]) for c in shown),
         "diverged" if not r["stable"] else f"{r[RANK_BY] * 1e3:.3g}"]
        for r in rows
    ]  # fmt: skip
    if cells:
        tab = ax.table(cellText=cells, colLabels=header, loc="upper center", fontsize=7)
        tab.auto_set_font_size(False)
        tab.set_fontsize(7)
    ax.set_title("worst members", fontsize=10)
    title = (f"Monte-Carlo, {_title(sweep)}: {sweep.size} members, "
             f"{int((~stable).sum())} diverged (histograms: stable members)")  # fmt: skip
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _short(value: object) -> str:
    return f"{value:.5g}" if isinstance(value, float) else str(value)
