"""Force-position curves of the actuator (paper Fig 5): run, measure, write CSV."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros.physics.films import FilmModel
from deva_ros.physics.imposed_motion import imposed_motion_force
from deva_ros.scenarios import ForcePositionScenario

CSV_COLUMNS = ("frequency_hz", "V1", "V2", "t", "delta", "force")
SLOPE_WINDOW = 0.1  # fit the slope near 0 over |delta| < 10 % of the amplitude


@dataclass(frozen=True)
class FPCurve:
    """One force-position curve: imposed delta [m] and required force [N] over time t [s]."""

    frequency_hz: float
    v1: float
    v2: float
    amplitude: float
    samples_per_cycle: int
    t: NDArray[np.float64]
    delta: NDArray[np.float64]
    force: NDArray[np.float64]

    def last_cycle(self) -> slice:
        """Samples of the last full cycle, both ends included (a closed loop)."""
        return slice(len(self.t) - 1 - self.samples_per_cycle, len(self.t))


@dataclass(frozen=True)
class FPMetrics:
    """Figures of one curve, taken on its last cycle."""

    frequency_hz: float
    v1: float
    v2: float
    force_at_plus_a: float  # N, at delta = +A
    force_at_minus_a: float  # N, at delta = -A
    loop_area: float  # J, closed integral of F d(delta): energy dissipated per cycle
    slope_at_zero: float  # N/m, least-squares slope of F over |delta| < 0.1 A


def run_curve(
    films: FilmModel, scenario: ForcePositionScenario, frequency_hz: float, v1: float, v2: float
) -> FPCurve:
    """Impose delta = A sin(2 pi f t) for the scenario's cycles, starting relaxed at 0."""
    n = scenario.cycles * scenario.samples_per_cycle
    t = np.arange(n + 1) / (frequency_hz * scenario.samples_per_cycle)
    delta = scenario.amplitude * np.sin(2.0 * math.pi * frequency_hz * t)
    force = imposed_motion_force(films, t, delta, v1, v2)
    return FPCurve(
        frequency_hz, v1, v2, scenario.amplitude, scenario.samples_per_cycle, t, delta, force
    )


def run_force_position(scenario: ForcePositionScenario) -> list[FPCurve]:
    """All curves of the scenario: every frequency times every voltage set."""
    films = FilmModel(scenario.plant.films)
    return [
        run_curve(films, scenario, f, v1, v2)
        for f in scenario.frequencies_hz
        for v1, v2 in scenario.voltage_sets
    ]


def loop_area(delta: NDArray[np.float64], force: NDArray[np.float64]) -> float:
    """Closed integral of F d(delta) [J] by the trapezoidal rule (positive = dissipative)."""
    return float(np.sum(0.5 * (force[1:] + force[:-1]) * np.diff(delta)))


def curve_metrics(curve: FPCurve) -> FPMetrics:
    """Force at +-A, loop area and slope near 0 of the curve's last cycle."""
    cycle = curve.last_cycle()
    delta, force = curve.delta[cycle], curve.force[cycle]
    near = np.abs(delta) < SLOPE_WINDOW * curve.amplitude
    slope = float(np.polyfit(delta[near], force[near], 1)[0])
    return FPMetrics(
        frequency_hz=curve.frequency_hz,
        v1=curve.v1,
        v2=curve.v2,
        force_at_plus_a=float(force[np.argmax(delta)]),
        force_at_minus_a=float(force[np.argmin(delta)]),
        loop_area=loop_area(delta, force),
        slope_at_zero=slope,
    )


def write_csv(curves: list[FPCurve], path: Path) -> None:
    """One row per sample of every curve, columns CSV_COLUMNS (SI units)."""
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(CSV_COLUMNS)
        for c in curves:
            # Python floats: csv writes their shortest round-trip repr
            rows = zip(c.t.tolist(), c.delta.tolist(), c.force.tolist(), strict=True)
            writer.writerows((c.frequency_hz, c.v1, c.v2, *row) for row in rows)


def format_table(metrics: list[FPMetrics]) -> str:
    """A plain-text table of the curve metrics."""
    head = (
        f"{'f [Hz]':>8} {'V1 [kV]':>8} {'V2 [kV]':>8} {'F(+A) [N]':>10} {'F(-A) [N]':>10} "
        f"{'loop area [mJ]':>15} {'slope@0 [N/m]':>14}"
    )
    rows = [head, "-" * len(head)]
    for m in metrics:
        rows.append(
            f"{m.frequency_hz:>8g} {m.v1 / 1e3:>8.2f} {m.v2 / 1e3:>8.2f} "
            f"{m.force_at_plus_a:>10.4f} {m.force_at_minus_a:>10.4f} "
            f"{m.loop_area * 1e3:>15.5f} {m.slope_at_zero:>14.2f}"
        )
    return "\n".join(rows)
