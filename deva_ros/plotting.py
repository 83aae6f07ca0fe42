"""Figures laid out like the paper's (matplotlib, files only: the Agg backend)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from deva_ros.sim.force_position import FPCurve

_STYLES = {  # the paper's Fig 5 legend: solid {0,0}, circles {V,0}, dotted {0,V}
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


def plot_closed_loop(
    columns: Mapping[str, NDArray[np.float64]],
    path: Path,
    title: str,
    ideal: NDArray[np.float64] | None = None,
) -> None:
    """Paper Figs 6-10: position and reference, stiffness, voltages, F_ve, error, F_dist."""
    t = columns["t"]
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    ax = axes[0, 0]
    ax.plot(t, columns["delta_d"] * 1e3, "k--", label="delta_d")
    ax.plot(t, columns["plant_delta"] * 1e3, "C0", label="delta")
    if ideal is not None:
        ax.plot(t, ideal * 1e3, "C2:", label="delta ideal (Eq 28)")
    ax.set_ylabel("position [mm]")
    ax = axes[0, 1]
    ax.plot(t, columns["S_d_command"], "k--", label="S_d desired")
    ax.plot(t, columns["controller_S_c"], "C1", label="S_c = alpha (u1 + u2)")
    if not np.allclose(columns["controller_S"], columns["S_d_command"]):
        ax.plot(t, columns["controller_S"], "C4", label="S in the law (raised)")
    ax.set_ylabel("stiffness [N/m]")
    ax = axes[1, 0]
    ax.plot(t, columns["V1_command"] / 1e3, "C0", label="V1")
    ax.plot(t, columns["V2_command"] / 1e3, "C3", label="V2")
    ax.set_ylabel("voltage command [kV]")
    ax = axes[1, 1]
    ax.plot(t, columns["plant_F_ve"], "C0", label="F_ve (plant)")
    ax.plot(t, columns["controller_F_ve_hat"], "C1--", label="F_ve_hat (observer)")
    ax.set_ylabel("viscoelastic force [N]")
    ax = axes[2, 0]
    ax.plot(
        t, (columns["plant_delta"] - columns["delta_d"]) * 1e3, "C0", label="e = delta - delta_d"
    )
    ax.plot(t, columns["plant_F_int"] / columns["S_d_command"] * 1e3, "k:", label="F_int / S_d")
    ax.set_ylabel("error [mm]")
    ax = axes[2, 1]
    ax.plot(t, columns["controller_F_dist_hat"], "C1", label="F_dist_hat (DOB)")
    if "F_dist" in columns:  # known offline only
        ax.plot(t, columns["F_dist"], "k:", label="F_dist (unexplained by the model)")
    ax.set_ylabel("disturbance [N]")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=8)
    for a in axes[2]:
        a.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
