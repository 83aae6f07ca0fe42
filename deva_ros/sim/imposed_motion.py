"""An imposed-motion run (scenario kind ``imposed_motion``): a stage drives the output, the
supplies follow their commands, the load cell measures the force (MODEL.md §7-8, Eq 21).

The motion, its derivatives and the supplies are evaluated on the physics grid (sample period
/ sub-steps of ``physics_rate_hz``); gamma follows Eq 14 exactly for Fin linear between grid
points; the load cell sees F_int = m delta'' + F_ve + F_em at each sample. A field V / t above
the breakdown field anywhere in the run refuses the scenario (a real experiment must not ask
for it either).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros.bag.writer import ContractBagWriter
from deva_ros.contract import PLANT_STATE_NAMES
from deva_ros.errors import ConfigError
from deva_ros.physics.films import FilmModel
from deva_ros.physics.imposed_motion import relaxation_states
from deva_ros.physics.plant import sub_steps
from deva_ros.physics.sensors import Sensors
from deva_ros.physics.supply import output_series
from deva_ros.scenarios import ImposedMotionScenario

BAG_TOPICS = ("joint_states", "load_cell", "voltage_command", "plant_state")
Columns = dict[str, NDArray[np.float64]]


@dataclass(frozen=True)
class ImposedMotionResult:
    """A finished run: one row per sample (t_k = k / sample_rate_hz), named columns (those of
    ``contract.COLUMNS`` for its bag topics), and the largest field in each film [V/m]."""

    scenario: ImposedMotionScenario
    columns: Columns
    peak_field: tuple[float, float]


def motion(scenario: ImposedMotionScenario, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """delta [m], delta' [m/s], delta'' [m/s^2] of the imposed motion at times t: (3, n)."""
    return scenario.delta.sample_array(t) + scenario.chirp.sample_array(t)


def commands(scenario: ImposedMotionScenario, t: NDArray[np.float64]) -> NDArray[np.float64]:
    """The voltage commands [V] at the sample times t: (n, 2); refused if outside [0, v_max]."""
    out = np.column_stack([scenario.V1.sample_array(t)[0], scenario.V2.sample_array(t)[0]])
    v_max = scenario.plant.supply.v_max
    for i, name in enumerate(("V1", "V2")):
        low, high = float(out[:, i].min()), float(out[:, i].max())
        if low < 0.0 or high > v_max:
            raise ConfigError(f"{name}: commands must stay within [0, {v_max:g}] V "
                              f"(plant.supply.v_max), got {low:g} to {high:g} V")  # fmt: skip
    return out


def run_imposed_motion(scenario: ImposedMotionScenario) -> ImposedMotionResult:
    """Simulate the run; ConfigError if a film's field would exceed the breakdown field."""
    plant = scenario.plant
    period = 1.0 / scenario.sample_rate_hz
    n = round(scenario.duration * scenario.sample_rate_hz)
    n_sub = sub_steps(period, plant.physics_rate_hz)
    h = period / n_sub
    fine = np.arange((n - 1) * n_sub + 1, dtype=np.float64) * h  # the physics grid, to t[-1]
    t = np.arange(n, dtype=np.float64) * period
    delta, velocity, acceleration = motion(scenario, fine)
    commanded = commands(scenario, t)
    grid_commands = np.full((len(fine), 2), np.nan)
    grid_commands[::n_sub] = commanded
    volts = output_series(plant.supply, grid_commands, h)
    films = FilmModel(plant.films)
    fin = np.asarray(films.f_in(delta))  # an array for an array delta
    gamma1, gamma2 = relaxation_states(fin, h, films.v_rates, films.B)
    f_ve = films.f_ve(gamma1, gamma2, fin)  # Eq 15
    f_em = films.f_em(delta, volts[:, 0] ** 2, volts[:, 1] ** 2)  # Eq 20
    f_int = plant.mass * acceleration + f_ve + f_em  # Eq 21: what the stage must apply
    fields = (volts[:, 0] / films.thickness(films.d + delta),
              volts[:, 1] / films.thickness(films.d - delta))  # fmt: skip
    peak = _check_fields(fields, fine, scenario)
    truth = (delta, velocity, gamma1, gamma2, f_ve, f_em, f_int, volts[:, 0], volts[:, 1],
             fields[0], fields[1], np.zeros(len(fine)))  # fmt: skip
    columns: Columns = {"t": t}
    columns |= {f"plant_{name}": v[::n_sub] for name, v in zip(PLANT_STATE_NAMES, truth,
                                                                strict=True)}  # fmt: skip
    measured = Sensors(plant.sensors).measure_series(delta[::n_sub], f_int[::n_sub])
    columns["delta_measured"], columns["force_measured"] = measured
    columns["V1_command"], columns["V2_command"] = commanded[:, 0], commanded[:, 1]
    return ImposedMotionResult(scenario, columns, peak)


def _check_fields(
    fields: tuple[NDArray[np.float64], NDArray[np.float64]],
    t: NDArray[np.float64],
    scenario: ImposedMotionScenario,
) -> tuple[float, float]:
    """The peak field of each film [V/m]; ConfigError where one exceeds the breakdown field."""
    supply = scenario.plant.supply
    for i, field in enumerate(fields):
        k = int(np.argmax(field))
        if supply.breakdown_check and field[k] > supply.breakdown_field:
            raise ConfigError(
                f"film {i + 1}: the field reaches {field[k] / 1e6:.1f} MV/m at t = {t[k]:.3f} s "
                f"(breakdown: {supply.breakdown_field / 1e6:g} MV/m): lower V{i + 1} or the "
                "stroke there"
            )
    return float(fields[0].max()), float(fields[1].max())


def write_bag(result: ImposedMotionResult, path: Path, *, storage: str = "mcap") -> None:
    """One message per sample on each of BAG_TOPICS, stamped and logged at t_k."""
    with ContractBagWriter(path, storage=storage) as bag:
        bag.write_periods(result.columns["t"], result.columns, BAG_TOPICS)


def summary(result: ImposedMotionResult) -> str:
    """Headline figures of a run, as text."""
    c, sc = result.columns, result.scenario
    delta, force = c["plant_delta"], c["plant_F_int"]
    e1, e2 = result.peak_field
    return "\n".join([
        f"samples: {len(c['t'])} at {sc.sample_rate_hz:g} Hz, {sc.duration:g} s",
        f"delta: {delta.min() * 1e3:.2f} to {delta.max() * 1e3:.2f} mm; force F_int: "
        f"{force.min():.3f} to {force.max():.3f} N",
        f"voltages: up to {c['plant_V1'].max():.0f} V (V1), {c['plant_V2'].max():.0f} V (V2); "
        f"peak field {e1 / 1e6:.1f} / {e2 / 1e6:.1f} MV/m (breakdown "
        f"{sc.plant.supply.breakdown_field / 1e6:g} MV/m)",
    ])  # fmt: skip
