"""The fused closed-loop kernel (control/loop.py) against the class path (ClosedLoop): the same
plant and controller computations, so every column agrees to 1e-12 of its scale; options it
does not cover, and periods it does not handle, fall back to the class path."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from deva_ros.contract import controller_state_values, plant_state_values
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import (
    ClosedLoopResult,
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
        {"plant.sensors.position_noise": 1e-6},  # option not covered: noisy sensors
        {"controller.observer": "open_loop"},  # option not covered
        {"delta_d.offset": 0.02},  # beyond the travel limit: 0 V and a fault each period
        {"plant.supply.breakdown_field": 1e6},  # a supply trips during the run
    ],
)
def test_unsupported_cases_fall_back_to_the_class_path(overrides: dict[str, Any]) -> None:
    sc = short("fig8", overrides)
    assert run_fused(sc) is None
    result = run_closed_loop(sc)
    assert isinstance(result.periods, list)
    assert_same(result, run_closed_loop(sc, fused_loop=False))


def test_fallback_keeps_the_safety_behaviour() -> None:
    """A supply trip stops the fused kernel; the class path reports the latched fault."""
    sc = dataclasses.replace(short("fig8", {"plant.supply.breakdown_field": 1e6}))
    result = run_closed_loop(sc)
    assert result.columns["plant_fault"].max() == 1.0
    assert any(p.plant.faults for p in result.periods)
