"""Figures laid out like the paper's (matplotlib, files only: the Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from deva_ros.sim.force_position import FPCurve

_STYLES = {  # the paper's Fig 5 legend: solid {0,0}, circles {V,0}, dotted {0,V}
    "off": {"linestyle": "-", "color": "black"},
    "v1": {"linestyle": "none", "marker": "o", "markersize": 3, "markevery": 40, "color": "C0"},
    "v2": {"linestyle": ":", "linewidth": 2, "color": "C3"},
}


def _style(curve: FPCurve) -> tuple[str, dict[str, object]]:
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
