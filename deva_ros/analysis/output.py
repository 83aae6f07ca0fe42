"""Files of an analysis: the aligned series (CSV), figures like the paper's (PNG), the metrics
(JSON)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.metrics import has
from deva_ros.analysis.report import Analysis

Array = NDArray[np.float64]
MAX_PLOT_POINTS = 60_000  # samples per line in a figure (longer runs are strided)
MAX_IDEAL_SAMPLES = 200_000  # the Eq 28 reference response is integrated up to this length


def write_csv(analysis: Analysis, path: Path, every: int = 1) -> None:
    """Aligned columns (and the derived ones), every ``every``-th row, SI units."""
    from deva_ros.sim.output import write_columns_csv  # (the simulator's stack: on demand)

    cols = analysis.columns
    names = [*cols, *analysis.derived]
    picked = {n: (cols[n] if n in cols else analysis.derived[n])[::every] for n in names}
    write_columns_csv(picked, path)


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _json_ready(value.item())
    return value


def metrics_json(analysis: Analysis) -> str:
    """The metrics as JSON (NaN and infinities as null)."""
    return json.dumps(_json_ready(analysis.metrics), indent=2)


def _plot_columns(analysis: Analysis) -> dict[str, Array]:
    """The columns plot_closed_loop draws: the plant's truth, or the measurements instead."""
    cols = analysis.columns
    names = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command",
             "controller_S_c", "controller_S", "V1_command", "V2_command", "plant_F_ve",
             "controller_F_ve_hat", "controller_F_dist_hat")  # fmt: skip
    out = {"t": cols.t - cols.t[0]} | {name: cols[name] for name in names}
    for truth, measured in (("plant_delta", "delta_measured"), ("plant_F_int", "force_measured")):
        out[truth] = cols[truth] if has(cols, truth) else cols[measured]
    return out | analysis.derived


def _ideal(columns: dict[str, Array], mass: float) -> Array | None:
    """delta of the ideal Eq 28 response, for short uniformly sampled runs with a reference."""
    from deva_ros.sim.closed_loop import ideal_response

    needed = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command", "plant_F_int")
    t = columns["t"]
    if not 2 < len(t) <= MAX_IDEAL_SAMPLES or mass <= 0.0:
        return None
    dt = np.diff(t)
    if not all(np.isfinite(columns[n]).all() for n in needed) or dt.max() > 1.01 * dt.min():
        return None
    return ideal_response(columns, mass=mass)


def write_plots(analysis: Analysis, folder: Path, name: str) -> list[Path]:
    """NAME.png (paper Figs 6-10 layout) when a controller or reference was recorded, and
    NAME_fp.png (Fig 5 layout) when the motion was periodic."""
    from deva_ros.plotting import plot_closed_loop, plot_fp_curves

    written = []
    cols = analysis.columns
    if has(cols, "delta_d") or has(cols, "controller_S_c"):
        columns = _plot_columns(analysis)
        ideal = _ideal(columns, analysis.metrics["model"]["mass"])
        stride = max(1, math.ceil(len(cols.t) / MAX_PLOT_POINTS))
        title = f"{analysis.data.path.name} ({analysis.data.namespace})"
        if stride > 1:
            title += f" (1 sample in {stride} plotted)"
        picked = {k: v[::stride] for k, v in columns.items()}
        path = folder / f"{name}.png"
        plot_closed_loop(picked, path, title, None if ideal is None else ideal[::stride])
        written.append(path)
    if analysis.fp_curves:
        path = folder / f"{name}_fp.png"
        plot_fp_curves(analysis.fp_curves, path)
        written.append(path)
    return written
