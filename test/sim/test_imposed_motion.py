"""Imposed-motion runs (scenario kind ``imposed_motion``, e.g. identify_excitation): the force
a stage must apply along a motion with the supplies commanded, F_int = m delta'' + F_ve + F_em
(Eq 21), against an independent ODE solution; the supplies' and sensors' series forms against
their classes; the safe field; ``sim`` writing the bag."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import odeint

from deva_ros.bag.reader import read_topics
from deva_ros.cli import sim
from deva_ros.errors import ConfigError
from deva_ros.physics.films import FilmModel
from deva_ros.physics.params import SensorParams, SupplyParams
from deva_ros.physics.sensors import Sensors
from deva_ros.physics.supply import HVSupply, output_series
from deva_ros.scenarios import Chirp, ImposedMotionScenario, load_scenario
from deva_ros.sim.imposed_motion import run_imposed_motion

SHORT = {  # identify_excitation in 4 s: two position steps, a voltage step, a chirp
    "duration": 4.0,
    "delta.step_times": [0.2, 1.5],
    "delta.step_values": [0.02, -0.01],
    "chirp.start": 2.5,
    "chirp.end": 3.9,
    "V1.step_times": [1.0, 2.0],
    "V1.step_values": [3000.0, 0.0],
    "V2.step_times": [1.8],
    "V2.step_values": [2000.0],
}


def _short(**more: object) -> ImposedMotionScenario:
    scenario = load_scenario("identify_excitation", {**SHORT, **more})
    assert isinstance(scenario, ImposedMotionScenario)
    return scenario


def test_chirp_derivatives_match_finite_differences() -> None:
    chirp = Chirp(amplitude=0.002, f_start=0.5, f_end=6.0, start=1.0, end=4.0)
    t = np.linspace(0.5, 4.5, 40001)
    value, first, second = chirp.sample_array(t)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(value, h), first, atol=1e-5 * np.abs(first).max())
    inner = np.abs(t - 4.0) > 2 * h  # the sin^2 fade's curvature ends there: delta'' jumps
    np.testing.assert_allclose(np.gradient(first, h)[inner], second[inner],
                               atol=1e-4 * np.abs(second).max())  # fmt: skip
    assert value[t <= 1.0].max() == 0.0 and value[t >= 4.0].max() == 0.0  # faded in and out
    # the frequency grows as f_start e^(k tau), k = ln(f_end / f_start) / (end - start)
    crossings = t[np.flatnonzero(np.diff(np.sign(value)) != 0)]
    crossings = crossings[(crossings > 1.01) & (crossings < 3.99)]
    middle, measured = (crossings[1:] + crossings[:-1]) / 2, 0.5 / np.diff(crossings)
    expected = 0.5 * np.exp(math.log(6.0 / 0.5) / 3.0 * (middle - 1.0))
    np.testing.assert_allclose(measured, expected, rtol=0.02)
    assert measured[-1] > 5.5


def test_force_is_eq21_along_the_motion_against_an_ode_solution() -> None:
    """F_int - F_em(measured V) - m delta'' equals F_ve from Eq 14-15 integrated by LSODA
    along the same delta(t), to 1e-6 N; F_em uses the supplies' outputs, which match
    HVSupply stepped sample by sample."""
    scenario = _short(**{"plant.sensors.position_noise": 0.0, "plant.sensors.force_noise": 0.0})
    c = run_imposed_motion(scenario).columns
    films = FilmModel(scenario.plant.films)
    t = c["t"]
    motion = scenario.delta.sample_array(t) + scenario.chirp.sample_array(t)

    def rhs(time: float, gamma: np.ndarray) -> np.ndarray:
        delta = float((scenario.delta.sample_array(np.array([time]))
                       + scenario.chirp.sample_array(np.array([time])))[0, 0])  # fmt: skip
        fin = films.f_in(delta)
        return np.array([-v * g + b * fin for v, b, g in
                         zip(films.v_rates, films.B, gamma, strict=True)])  # fmt: skip

    gamma0 = films.relaxed_gamma(films.f_in(motion[0, 0]))
    gamma, info = odeint(rhs, gamma0, t, rtol=1e-10, atol=1e-12, hmax=0.002, tfirst=True,
                         full_output=True)  # fmt: skip
    assert info["message"] == "Integration successful.", info["message"]
    f_ve = films.f_ve(gamma[:, 0], gamma[:, 1], films.f_in(motion[0]))
    f_em = films.f_em(motion[0], c["plant_V1"] ** 2, c["plant_V2"] ** 2)
    expected = scenario.plant.mass * motion[2] + f_ve + f_em
    assert np.max(np.abs(c["force_measured"] - expected)) < 1e-6
    assert np.ptp(motion[2]) > 3.0  # the chirp really accelerates (m delta'' ~ 0.4 N)
    supplies = (HVSupply(scenario.plant.supply), HVSupply(scenario.plant.supply))
    period = 1.0 / scenario.sample_rate_hz
    stepped = np.empty((len(t), 2))
    for k in range(len(t)):
        for i, supply in enumerate(supplies):
            stepped[k, i] = supply.voltage
            supply.command(c[f"V{i + 1}_command"][k], t[k])
            for j in range(5):  # the plant's 5 kHz sub-steps
                supply.advance(period / 5, t[k] + (j + 1) * period / 5)
    assert np.max(np.abs(stepped - np.column_stack([c["plant_V1"], c["plant_V2"]]))) <= 1e-9


def test_supply_series_equals_the_class_with_gaps_and_refused_commands() -> None:
    params = SupplyParams()
    h, n = 2e-4, 3000
    rng = np.random.default_rng(0)
    commands = np.full((n, 2), np.nan)
    commands[::5, 0] = np.repeat(rng.uniform(0.0, 12000.0, n // 50), 10)[: n // 5]  # clamped
    commands[::5, 1] = 3000.0
    commands[1000:1500] = np.nan  # 100 ms without commands: the watchdog ramps to 0 V
    commands[5, 0], commands[10, 1] = -5.0, math.inf  # refused
    out = output_series(params, commands, h)
    supplies = (HVSupply(params), HVSupply(params))
    for j in range(n):
        for i, supply in enumerate(supplies):
            assert out[j, i] == supply.voltage
            if not math.isnan(commands[j, i]):
                supply.command(commands[j, i], j * h)
            supply.advance(h, (j + 1) * h)
    assert out[1499, 1] < out[999, 1] - 2000.0  # the watchdog acted
    assert out[:, 0].max() <= params.v_max


@pytest.mark.parametrize(
    "sensors",
    [SensorParams(position_noise=1e-6, force_noise=2e-3, seed=4),
     SensorParams(force_noise=1e-3, force_resolution=1e-4),
     SensorParams(position_noise=1e-6, position_resolution=1e-7)],
)  # fmt: skip
def test_sensor_series_draws_what_measure_draws(sensors: SensorParams) -> None:
    delta = np.linspace(-0.01, 0.01, 1001)
    force = np.sin(delta * 300.0)
    one_by_one = Sensors(sensors)
    expected = np.array([one_by_one.measure(d, f) for d, f in zip(delta, force, strict=True)])
    measured = Sensors(sensors).measure_series(delta, force)
    assert np.array_equal(expected[:, 0], measured[0])
    assert np.array_equal(expected[:, 1], measured[1])


def test_unsafe_field_and_bad_commands_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"film 1: the field reaches 1\d\d\.\d MV/m"):
        run_imposed_motion(_short(**{"V1.step_values": [9000.0, 0.0]}))  # 9 kV at 20 mm
    with pytest.raises(ConfigError, match=r"V2: commands must stay within \[0, 10000\] V"):
        run_imposed_motion(_short(**{"V2.offset": -1.0}))
    with pytest.raises(ConfigError, match=r"delta\.ramp_time: an imposed motion needs ramps"):
        _short(**{"delta.ramp_time": 0.0})


def test_shipped_excitation_stays_inside_the_safe_field() -> None:
    result = run_imposed_motion(load_scenario("identify_excitation"))  # type: ignore[arg-type]
    limit = result.scenario.plant.supply.breakdown_field
    assert max(result.peak_field) < 0.65 * limit  # 87 MV/m against 150
    assert np.ptp(result.columns["plant_delta"]) == pytest.approx(0.06)


def test_sim_writes_the_bag_of_an_imposed_motion_run(tmp_path: Path) -> None:
    args = [arg for key, value in SHORT.items() for arg in ("--set", f"{key}={value}")]
    out = tmp_path / "out"
    assert sim.main(["--scenario", "identify_excitation", "--out", str(out), *args]) == 0
    topics = read_topics(out / "identify_excitation_bag")
    assert sorted(topics) == ["joint_states", "load_cell", "plant_state", "voltage_command"]
    expected = run_imposed_motion(_short()).columns
    pairs = (("joint_states", "delta_measured"), ("load_cell", "force_measured"),
             ("voltage_command", "V1_command"), ("plant_state", "plant_F_int"))  # fmt: skip
    for topic, name in pairs:
        assert np.array_equal(topics[topic][name], expected[name])
        np.testing.assert_allclose(topics[topic]["t"], expected["t"], atol=1e-9)
    assert (out / "identify_excitation.csv").is_file()
    assert (out / "identify_excitation.png").is_file()
