"""``identify``: the films and the moving mass fitted back from bags of plants whose
parameters were changed by up to +-20 %, noise-free (to 1 %) and with the excitation's
sensor noise (to 3 standard errors); what a Fig 5 1 mHz run cannot tell; the written
plant.yaml reproducing the bag through ``sim``; bags of closed-loop runs; usage errors."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deva_ros.bag.reader import read_topics
from deva_ros.bag.writer import ContractBagWriter
from deva_ros.cli import identify as identify_cli
from deva_ros.cli import sim
from deva_ros.config_files import load_params, load_plant_params
from deva_ros.control.params import ControllerParams
from deva_ros.identify.fit import identify
from deva_ros.identify.model import DEFAULT_NAMES, PARAMETERS, value_of
from deva_ros.identify.recording import Recording, read_recording
from deva_ros.identify.result import IdentifyResult
from deva_ros.physics.params import PlantParams, SensorParams
from deva_ros.physics.sensors import Sensors
from deva_ros.scenarios import ClosedLoopScenario, ImposedMotionScenario, load_scenario
from deva_ros.sim import imposed_motion
from deva_ros.sim.closed_loop import run_closed_loop
from deva_ros.sim.output import write_bag as write_closed_loop_bag

NOISE_FREE = {"plant.sensors.position_noise": 0.0, "plant.sensors.force_noise": 0.0}
FORCE_NOISE = 2e-3  # N, identify_excitation's load cell


def perturbed(seed: int, names: tuple[str, ...] = DEFAULT_NAMES) -> dict[str, float]:
    """Overrides that move every parameter of ``names`` by a factor in [0.8, 1.2] (c0
    follows from c1 + c2), drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    base = PlantParams()
    values = {n: value_of(base, n) * float(rng.uniform(0.8, 1.2)) for n in names}
    out = {PARAMETERS[n].key: v for n, v in values.items()}
    c1, c2 = values.get("c1", base.films.c1), values.get("c2", base.films.c2)
    out["films.c0"] = 1.0 - c1 - c2
    return {f"plant.{key}": v for key, v in out.items()}


def excitation_bag(folder: Path, overrides: dict[str, Any]) -> tuple[Path, PlantParams]:
    """The bag of identify_excitation with overrides, and the plant that made it."""
    scenario = excitation(overrides)
    bag = folder / "excitation_bag"
    imposed_motion.write_bag(imposed_motion.run_imposed_motion(scenario), bag)
    return bag, scenario.plant


def excitation(overrides: dict[str, Any]) -> ImposedMotionScenario:
    scenario = load_scenario("identify_excitation", overrides)
    assert isinstance(scenario, ImposedMotionScenario)
    return scenario


Run = imposed_motion.ImposedMotionResult


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, Recording]:
    """identify_excitation as shipped, and the recording read back from its bag."""
    run = imposed_motion.run_imposed_motion(excitation({}))
    bag = tmp_path_factory.mktemp("excitation") / "excitation_bag"
    imposed_motion.write_bag(run, bag)
    return run, read_recording(bag)


def measured(run: Run, grid: Recording, sensors: SensorParams) -> Recording:
    """The recording of ``run``'s bag had its sensors been ``sensors``: ``grid`` (read from
    a bag of identify_excitation: the grid, commands and counts every variant shares) with
    the position and force ``sensors`` measure from the run's true ones, as the run itself
    measures them (test_a_recording_is_its_bags_and_a_seed_only_redraws_the_sensors)."""
    c = run.columns
    delta, force = Sensors(sensors).measure_series(c["plant_delta"], c["plant_F_int"])
    return dataclasses.replace(grid, delta=delta, force=force)


@pytest.fixture(scope="module")
def perturbed_run() -> Callable[[int, tuple[str, ...]], Run]:
    """The run of the plant ``perturbed(seed, names)`` (each simulated once, shared by the
    noise-free and the noisy case: only the sensors differ)."""
    runs: dict[tuple[int, tuple[str, ...]], Run] = {}

    def get(seed: int, names: tuple[str, ...] = DEFAULT_NAMES) -> Run:
        if (seed, names) not in runs:
            scenario = excitation(perturbed(seed, names))
            runs[seed, names] = imposed_motion.run_imposed_motion(scenario)
        return runs[seed, names]

    return get


def test_a_recording_is_its_bags_and_a_seed_only_redraws_the_sensors(
    default_run: tuple[Run, Recording],
) -> None:
    """What ``measured`` relies on: the recording of a bag of identify_excitation holds the
    run's measured columns bit for bit, one command per sample, nothing missing; and a run
    with another sensor seed differs from it only in what the sensors draw."""
    run, rec = default_run
    c = run.columns
    assert np.array_equal(rec.delta, c["delta_measured"])
    assert np.array_equal(rec.force, c["force_measured"])
    assert np.array_equal(rec.commands, np.column_stack([c["V1_command"], c["V2_command"]]))
    assert not rec.missing.any() and rec.command_timing == "log time"
    assert np.array_equal(measured(run, rec, run.scenario.plant.sensors).force, rec.force)
    other = excitation({"plant.sensors.seed": 7})
    reseeded = imposed_motion.run_imposed_motion(other).columns
    redrawn = measured(run, rec, other.plant.sensors)
    assert np.array_equal(redrawn.delta, reseeded["delta_measured"])
    assert np.array_equal(redrawn.force, reseeded["force_measured"])
    assert not np.array_equal(redrawn.force, rec.force)


def _errors(result: IdentifyResult, truth: PlantParams) -> dict[str, tuple[float, float]]:
    """Per estimate: (relative error, error in standard errors)."""
    out = {}
    for e in result.estimates:
        true = value_of(truth, e.name)
        out[e.name] = (e.value / true - 1.0, (e.value - true) / e.standard_error)
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_perturbed_plants_are_identified_to_1_percent_noise_free(
    default_run: tuple[Run, Recording], perturbed_run: Callable[..., Run], seed: int
) -> None:
    scenario = excitation(perturbed(seed) | NOISE_FREE)
    truth = scenario.plant
    recording = measured(perturbed_run(seed), default_run[1], scenario.plant.sensors)
    result = identify(recording, PlantParams(), DEFAULT_NAMES)
    errors = _errors(result, truth)
    assert all(abs(rel) < 0.01 for rel, _ in errors.values()), errors
    assert (
        max(abs(value_of(truth, n) / value_of(PlantParams(), n) - 1.0) for n in DEFAULT_NAMES)
        > 0.1
    )  # fmt: skip  (the plant was really off)
    assert result.residual_rms < 1e-4  # N: the model explains the noise-free force


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_perturbed_plants_are_identified_within_3_standard_errors_with_sensor_noise(
    default_run: tuple[Run, Recording], perturbed_run: Callable[..., Run], seed: int
) -> None:
    """With the excitation's 1 um encoder and 2 mN load cell (noise seeded per case), every
    default parameter lands within 3 standard errors and none is reported unidentifiable."""
    scenario = excitation(perturbed(seed) | {"plant.sensors.seed": seed})
    truth = scenario.plant
    recording = measured(perturbed_run(seed), default_run[1], scenario.plant.sensors)
    result = identify(recording, PlantParams(), DEFAULT_NAMES)
    errors = _errors(result, truth)
    assert all(abs(z) < 3.0 for _, z in errors.values()), errors
    assert result.not_identifiable == ()
    assert result.force_noise == pytest.approx(FORCE_NOISE, rel=0.15)  # the noise, found
    assert all(e.relative_error < 0.005 for e in result.estimates)  # under 0.5 % each


def test_all_nine_parameters_fit_but_the_yeoh_terms_are_reported_correlated(
    default_run: tuple[Run, Recording], perturbed_run: Callable[..., Run]
) -> None:
    names = tuple(PARAMETERS)
    scenario = excitation(perturbed(4, names) | {"plant.sensors.seed": 4})
    truth = scenario.plant
    recording = measured(perturbed_run(4, names), default_run[1], scenario.plant.sensors)
    result = identify(recording, PlantParams(), names)
    errors = _errors(result, truth)
    assert all(abs(z) < 3.0 for _, z in errors.values()), errors
    reported = {f.parameters for f in result.not_identifiable}
    assert reported and all(set(p) <= {"C1", "C2", "C3"} and len(p) == 2 for p in reported)
    assert any("larger stroke" in f.suggestion for f in result.not_identifiable)


def fig5_slow_bag(folder: Path) -> tuple[Path, PlantParams]:
    """Fig 5's 1 mHz cycle (40 mm, V = 0, m = 0) imposed for one period, sampled at 10 Hz
    with the excitation's sensors."""
    overrides = {
        "duration": 1000.0, "sample_rate_hz": 10.0, "plant.physics_rate_hz": 100.0,
        "plant.mass": 0.0, "delta.step_times": [], "delta.step_values": [],
        "delta.sine_amplitude": 0.04, "delta.sine_frequency_hz": 0.001, "chirp.amplitude": 0.0,
        "V1.step_times": [], "V1.step_values": [], "V2.step_times": [], "V2.step_values": [],
    }  # fmt: skip
    return excitation_bag(folder, overrides)


def test_a_fig5_1_mhz_run_cannot_tell_v1_and_v2(tmp_path: Path) -> None:
    bag, plant = fig5_slow_bag(tmp_path)
    result = identify(read_recording(bag), plant, ("v1", "v2"))
    reported = {p for f in result.not_identifiable for p in f.parameters}
    assert reported == {"v1", "v2"}, result.not_identifiable
    assert any("relaxation" in f.suggestion for f in result.not_identifiable)


def test_the_excitation_tells_v1_and_v2(default_run: tuple[Run, Recording]) -> None:
    run, recording = default_run
    result = identify(recording, run.scenario.plant, ("v1", "v2"))
    assert result.not_identifiable == ()
    assert result.estimate("v2").relative_error < 1e-3


def test_plant_yaml_reproduces_the_bag_through_sim(
    tmp_path: Path, default_run: tuple[Run, Recording]
) -> None:
    """identify's plant.yaml, given to ``sim --set plant=...`` with the sensors' noise off,
    reproduces the recorded force to the load cell's noise (2 mN rms); the plant identify
    started from (its force without noise: F_int of the default run) does not. The file is
    also what the nodes and the controller's model read."""
    bag, truth = excitation_bag(tmp_path, perturbed(5))
    out = tmp_path / "id"
    assert identify_cli.main([str(bag), "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"plant.yaml", "identify.json", "identify.png"}
    recorded = read_topics(bag)["load_cell"]["force_measured"]

    quiet = [f"--set=plant.sensors.{k}_noise=0" for k in ("position", "force")]
    assert sim.main(["--scenario", "identify_excitation", "--out", str(tmp_path / "twin"),
                     f"--set=plant={out / 'plant.yaml'}", *quiet, "--no-csv",
                     "--no-plots"]) == 0  # fmt: skip
    twin = read_topics(tmp_path / "twin" / "identify_excitation_bag")["load_cell"]
    rms = float(np.sqrt(np.mean((twin["force_measured"] - recorded) ** 2)))
    assert rms == pytest.approx(FORCE_NOISE, rel=0.03)
    nominal = default_run[0].columns["plant_F_int"]
    assert float(np.sqrt(np.mean((nominal - recorded) ** 2))) > 50 * FORCE_NOISE  # far off
    plant = load_plant_params(out / "plant.yaml")
    model = load_params(ControllerParams, out / "plant.yaml", "controller")
    assert (model.films, model.mass) == (plant.films, plant.mass)
    assert abs(plant.films.C1 / truth.films.C1 - 1.0) < 1e-3
    _check_node_params_file(out / "plant.yaml", plant)


def _check_node_params_file(path: Path, plant: PlantParams) -> None:
    """rclpy's params-file parser reads the /**/plant and /**/controller sections (the form of
    config/*.yaml, which rcl applies in any namespace) as doubles for declared parameters
    only: the nodes take the file as it is."""
    from rclpy.parameter import parameter_dict_from_yaml_file

    from deva_ros.node_params import ControllerNodeParams, PlantNodeParams
    from deva_ros.params import iter_specs

    for node, params in (("plant", PlantNodeParams()), ("controller", ControllerNodeParams())):
        found = parameter_dict_from_yaml_file(str(path), target_nodes=[f"/**/{node}"])
        declared = {key for key, _, _ in iter_specs(params)}
        assert set(found) <= declared and "films.C1" in found and "mass" in found
        assert all(p.value.type == 3 for p in found.values())  # PARAMETER_DOUBLE
        assert found["films.v1"].value.double_value == plant.films.v1


CLOSED_LOOP_TOLERANCE = 0.02  # the plant holds F_int over each period; the model takes the
# load cell's samples as a smooth force: at each F_int step this costs ~1 mN, ~1 % of C1


def test_a_closed_loop_bag_is_identified(tmp_path: Path) -> None:
    """fig8 in 2.5 s (force steps and the reference step, as test_lockstep): the controller
    moved the output; the motion and the load cell still tell C1, chi and m (to 2 %)."""
    overrides = {"duration": 2.5, "external_force.step_times": [0.4, 0.9, 1.4, 45.0],
                 "delta_d.step_times": [1.8], **perturbed(6, ("C1", "chi", "m"))}  # fmt: skip
    scenario = load_scenario("fig8", overrides)
    assert isinstance(scenario, ClosedLoopScenario)
    bag = tmp_path / "fig8_bag"
    write_closed_loop_bag(run_closed_loop(scenario), bag)
    result = identify(read_recording(bag), PlantParams(), ("C1", "chi", "m"))
    errors = _errors(result, scenario.plant)
    assert all(abs(rel) < CLOSED_LOOP_TOLERANCE for rel, _ in errors.values()), errors


def test_a_bag_without_the_needed_topics_exits_2_naming_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "positions_only_bag"
    t = np.arange(1000) * 1e-3
    with ContractBagWriter(bag) as writer:
        writer.write_periods(t, {"delta_measured": np.zeros(1000)}, ["joint_states"])
    assert identify_cli.main([str(bag), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("identify: error:")
    assert "load_cell (the load-cell force)" in err and "voltage_command" in err
    assert "joint_states (" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--params", "C1,bogus"], "--params: bogus: choose from C1,C2,C3"),
     (["--scenario", "nope"], "unknown scenario 'nope'")],
)  # fmt: skip
def test_usage_errors_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    bag, _ = excitation_bag(tmp_path, {"duration": 1.0})
    assert identify_cli.main([str(bag), "--out", str(tmp_path / "o"), *args]) == 2
    assert message in capsys.readouterr().err
    assert identify_cli.main([str(tmp_path / "missing_bag"), "--out", str(tmp_path)]) == 2
    assert "no such file or directory" in capsys.readouterr().err


def test_standard_errors_are_honest_over_noise_seeds(default_run: tuple[Run, Recording]) -> None:
    """Over 12 noise seeds of one plant, the errors divided by their standard errors have a
    spread near 1 (0.6-1.5): the standard errors neither flatter nor hide."""
    run, grid = default_run
    truth = run.scenario.plant
    z = []
    for seed in range(12):
        sensors = dataclasses.replace(truth.sensors, seed=100 + seed)
        result = identify(measured(run, grid, sensors), PlantParams(), DEFAULT_NAMES)
        z.append([zi for _, zi in _errors(result, truth).values()])
    spread = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((spread > 0.6) & (spread < 1.5)), dict(zip(DEFAULT_NAMES, spread, strict=True))
    assert math.isfinite(float(spread.max()))
