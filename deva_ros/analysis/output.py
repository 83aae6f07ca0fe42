"""Files of an analysis: figures like the paper's (PNG) and the metrics (JSON). The aligned
CSV is streamed while the bag is read (``report.analyse_bag``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros.analysis.metrics import has_values
from deva_ros.analysis.report import Analysis, losses_note
from deva_ros.analysis.results import json_ready

Array = NDArray[np.float64]
MAX_IDEAL_SAMPLES = 200_000  # the Eq 28 reference response is integrated up to this length


def metrics_json(analysis: Analysis) -> str:
    """The metrics as JSON (NaN and infinities as null; ``analysis.results``)."""
    return json.dumps(json_ready(analysis.metrics), indent=2)


def _plot_columns(analysis: Analysis) -> dict[str, Array]:
    """The columns plot_closed_loop draws: the plant's truth, or the measurements instead."""
    kept = analysis.kept
    names = ("t", "delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command",
             "controller_S_c", "controller_S", "V1_command", "V2_command", "plant_F_ve",
             "controller_F_ve_hat", "controller_F_dist_hat")  # fmt: skip
    out = {name: kept[name] for name in names}
    for truth, measured in (("plant_delta", "delta_measured"), ("plant_F_int", "force_measured")):
        out[truth] = kept[truth] if has_values(kept, truth) else kept[measured]
    if has_values(kept, "plant_delta_dot"):  # (the ideal response starts from it)
        out["plant_delta_dot"] = kept["plant_delta_dot"]
    return out | ({"F_dist": kept["F_dist"]} if "F_dist" in kept else {})


def _ideal(analysis: Analysis, columns: dict[str, Array]) -> Array | None:
    """delta of the ideal Eq 28 response from the plant's first retained state (delta, and
    delta' when recorded), for short uniformly sampled runs with a reference (every sample
    retained)."""
    from deva_ros.sim.closed_loop import ideal_response

    needed = ("delta_d", "delta_d_dot", "delta_d_ddot", "S_d_command", "b_command", "plant_F_int")
    t, mass = columns["t"], analysis.metrics.model.mass
    if analysis.stride > 1 or not 2 < len(t) <= MAX_IDEAL_SAMPLES or mass <= 0.0:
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
    kept = analysis.kept
    if has_values(kept, "delta_d") or has_values(kept, "controller_S_c"):
        columns = _plot_columns(analysis)
        ideal = _ideal(analysis, columns)
        title = f"{analysis.path.name} ({analysis.namespace})"
        if analysis.stride > 1:
            title += f" (1 sample in {analysis.stride} plotted)"
        note = losses_note(analysis.metrics.losses)
        path = folder / f"{name}.png"
        plot_closed_loop(columns, path, title, ideal, note=note)
        written.append(path)
    if analysis.fp_curves:
        path = folder / f"{name}_fp.png"
        plot_fp_curves(analysis.fp_curves, path)
        written.append(path)
    return written
