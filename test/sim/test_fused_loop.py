"""The fused closed-loop kernel (sim/loop.py) against the class path (ClosedLoop): the same
plant and controller kernels, so every column agrees to 1e-12 of its scale, for every mode,
with noise, the wall and faults; a period the plant refuses falls back to the class path."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from deva_ros.contract import (
    CONTROLLER_STATE_NAMES,
    PLANT_STATE_NAMES,
    controller_state_values,
    plant_state_values,
)
from deva_ros.control.kernels import Report
from deva_ros.errors import ConfigError
from deva_ros.physics.kernels import Truth
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import (
    ClosedLoopResult,
    FusedRefusal,
    PeriodRows,
    run_closed_loop,
    run_fused,
)

FORCE_STEPS = {"external_force.step_times": [0.3, 0.6, 0.9, 45.0]}
SHORT: dict[str, dict[str, Any]] = {  # each figure compressed into 1.2 s, its events kept
    "fig6": {"delta_d.step_times": [0.1, 0.4, 0.7, 1.0], "S_d.sine_frequency_hz": 1.0},
    "fig7": {"delta_d.step_times": [0.1, 0.4, 0.7, 1.0], "S_d.sine_frequency_hz": 1.0},
    "fig8": {**FORCE_STEPS, "delta_d.step_times": [1.0]},
    "fig10": {**FORCE_STEPS, "delta_d.step_times": [1.0]},
}
VARIANTS = [
    ("fig8", {}),
    ("fig6", {}),
    ("fig7", {}),
    ("fig10", {}),
    ("fig6", {"controller.admissibility": "stiffness"}),
    ("fig6", {"controller.admissibility": "paper_sigma"}),
    ("fig10", {"controller.dob_variant": "paper_eq38"}),
    ("fig8", {"controller.observer": "luenberger", "controller.control_rate_hz": 400.0}),
]


def short(name: str, overrides: dict[str, Any] | None = None) -> Any:
    return load_scenario(name, {"duration": 1.2, **SHORT[name], **(overrides or {})})


def assert_same(fused: ClosedLoopResult, reference: ClosedLoopResult) -> None:
    """Every column within 1e-12 of its largest magnitude."""
    assert fused.columns.keys() == reference.columns.keys()
    for name, ref in reference.columns.items():
        scale = max(float(np.max(np.abs(ref))), 1e-300)
        diff = float(np.max(np.abs(fused.columns[name] - ref)))
        assert diff <= 1e-12 * scale, f"{name}: {diff:.3g} of {scale:.3g}"


@pytest.mark.parametrize(("name", "overrides"), VARIANTS)
def test_fused_path_equals_class_path(name: str, overrides: dict[str, Any]) -> None:
    sc = short(name, overrides)
    fused = run_closed_loop(sc)
    assert isinstance(fused.periods, PeriodRows)  # the fused kernel ran it
    assert_same(fused, run_closed_loop(sc, fused_loop=False))
    volts = np.concatenate([fused.columns["V1_command"], fused.columns["V2_command"]])
    assert volts.min() >= 0.0 and volts.max() <= sc.controller.v_max


def test_period_rows_rebuild_the_class_path_periods() -> None:
    sc = short("fig8")
    fused, ref = run_closed_loop(sc), run_closed_loop(sc, fused_loop=False)
    assert len(fused.periods) == len(ref.periods)
    for k in (0, 1, 500, len(ref.periods) - 1):
        a, b = fused.periods[k], ref.periods[k]
        for values in (controller_state_values, plant_state_values):
            state = "controller" if values is controller_state_values else "plant"
            np.testing.assert_allclose(values(getattr(a, state)), values(getattr(b, state)),
                                       rtol=1e-12, atol=1e-15)  # fmt: skip
        assert (a.plant.command, a.plant.watchdog, a.plant.faults, a.controller.fault) == (
            b.plant.command, b.plant.watchdog, b.plant.faults, b.controller.fault)  # fmt: skip
        assert (a.external_force, a.measurement.t) == (b.external_force, b.measurement.t)
    assert len(fused.periods[2:5]) == 3


@pytest.mark.parametrize(
    "overrides",
    [
        {"plant.sensors.position_noise": 2e-6, "plant.sensors.force_noise": 1e-3,
         "plant.sensors.position_resolution": 1e-6, "plant.sensors.seed": 7},  # noisy sensors
        {"plant.sensors.force_noise": 1e-3},  # one noisy channel
        {"controller.observer": "open_loop"},
        {"controller.observer": "exact"},
        {"delta_d.offset": 0.02},  # beyond the travel limit: 0 V and a fault each period
        {"plant.supply.breakdown_field": 1e6},  # a supply trips during the run
        {"plant.environment.contact_enabled": True, "plant.environment.wall_position": 0.003,
         "plant.environment.wall_damping": 5.0},  # the wall
        {"controller.control_rate_hz": 10.0},  # the watchdog fires between commands
    ],
)  # fmt: skip
def test_noise_observers_faults_and_the_wall_are_fused_too(overrides: dict[str, Any]) -> None:
    """Everything the class path does, the fused kernel does: equal to 1e-12 of each scale."""
    sc = short("fig8", overrides)
    fused = run_closed_loop(sc)
    assert isinstance(fused.periods, PeriodRows)
    reference = run_closed_loop(sc, fused_loop=False)
    assert_same(fused, reference)
    for k in (0, 1, len(reference.periods) // 2, len(reference.periods) - 1):
        a, b = fused.periods[k], reference.periods[k]
        assert (a.plant.faults, a.plant.watchdog, a.controller.fault) == (
            b.plant.faults, b.plant.watchdog, b.controller.fault)  # fmt: skip


def test_noise_is_the_class_paths_draws() -> None:
    """The measurement noise is seeded: the same seed repeats a run, another changes it."""
    noisy = {"plant.sensors.position_noise": 2e-6}
    a, b = (run_closed_loop(short("fig8", {**noisy, "plant.sensors.seed": s})) for s in (1, 2))
    again = run_closed_loop(short("fig8", {**noisy, "plant.sensors.seed": 1}))
    error = a.columns["delta_measured"] - a.columns["plant_delta"]
    assert 1.5e-6 < float(np.std(error)) < 2.5e-6
    np.testing.assert_array_equal(a.columns["delta_measured"], again.columns["delta_measured"])
    assert np.max(np.abs(a.columns["delta_measured"] - b.columns["delta_measured"])) > 1e-6


def test_faults_are_reported_by_the_fused_rows() -> None:
    """A supply trip and a refused reference: the fused periods carry the class path's
    fault texts (the latched supply fault, the controller's reason)."""
    sc = short("fig8", {"plant.supply.breakdown_field": 1e6})
    result = run_closed_loop(sc)
    assert isinstance(result.periods, PeriodRows)
    assert result.columns["plant_fault"].max() == 1.0
    faults = [p.plant.faults for p in result.periods if p.plant.faults]
    assert faults and faults[-1][0].startswith("supply")
    refused = run_closed_loop(short("fig8", {"delta_d.offset": 0.02}))
    assert "outside travel limit" in refused.periods[3].controller.fault


def test_a_refused_force_stops_the_fused_kernel_and_the_class_path_reports_it() -> None:
    """The fused kernel says why it stopped (the force, in period 0); the class path raises
    the plant's error."""
    sc = short("fig8", {"external_force.offset": 2e4})
    refusal = run_fused(sc)
    assert isinstance(refusal, FusedRefusal) and refusal.period == 0
    assert "input force beyond +-10000 N" in refusal.reason and "t = 0 s" in refusal.reason
    with pytest.raises(ConfigError, match="external_force"):
        run_closed_loop(sc)


def test_a_run_the_class_path_finishes_notes_why_the_fused_kernel_did_not() -> None:
    """Shorter than one period: nothing for the fused kernel; the class path's (empty) run
    carries the reason in its notes, a fused run none."""
    sc = short("fig8", {"duration": 0.0004})
    refusal = run_fused(sc)
    assert isinstance(refusal, FusedRefusal) and refusal.period is None
    result = run_closed_loop(sc)
    assert result.notes == (refusal.note,) and "no period to run" in refusal.note
    assert len(result.columns["t"]) == 0
    assert run_closed_loop(short("fig8", {"duration": 0.01})).notes == ()


def test_kernel_records_carry_the_contract_names() -> None:
    """The kernels' report and truth are the controller_state and plant_state vectors."""
    assert Report._fields == CONTROLLER_STATE_NAMES
    assert Truth._fields == PLANT_STATE_NAMES
