"""delta_ideal (``sim.closed_loop.ideal_response``): Eq 28 from the plant's initial state.

The references here start away from the plant, which starts at rest at 0: a +-5 mm square
from t = 0 (delta_d(0) = 5 mm) and a 3 mm sine (delta_d'(0) = 9.4 mm/s). The ideal response
must start where the plant is and equal Eq 28, m e'' + b e' + S_d e = F_int, integrated here
by LSODA (independently of the project's matrix exponentials) from that state; the sweep's
deviation from it likewise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from lsoda_reference import eq28
from numpy.typing import NDArray

from deva_ros.params import from_mapping
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sim.batch import run_batch
from deva_ros.sim.closed_loop import ideal_response, run_closed_loop
from deva_ros.sweep.metrics import member_metrics

Arr = NDArray[np.float64]
SQUARE: dict[str, Any] = {
    "duration": 3.0,
    "delta_d": {"step_times": [0.0, 1.0, 2.0], "step_values": [0.005, -0.005, 0.005]},
    "S_d": {"offset": 50.0},
    "b": {"offset": 10.0},
    "external_force": {"step_times": [0.5], "step_values": [0.05]},
}
SINE = {**SQUARE, "delta_d": {"sine_amplitude": 0.003, "sine_frequency_hz": 0.5}}


Run = tuple[ClosedLoopScenario, dict[str, Arr]]


def run(data: dict[str, Any]) -> Run:
    scenario = from_mapping(ClosedLoopScenario, data)
    return scenario, run_closed_loop(scenario).columns


@pytest.fixture(scope="module")
def square() -> Run:
    return run(SQUARE)


@pytest.fixture(scope="module")
def sine() -> Run:
    return run(SINE)


def test_ideal_starts_from_the_plant_and_obeys_eq28(square: Run) -> None:
    scenario, c = square
    mass = scenario.controller.mass
    assert c["delta_d"][0] == 0.005 and c["plant_delta"][0] == 0.0  # 5 mm apart at t = 0
    ideal = ideal_response(c, mass=mass)
    want = eq28(c, mass, float(c["plant_delta"][0]), float(c["plant_delta_dot"][0]))
    assert np.max(np.abs(ideal - want)) < 1e-9  # m
    # the model is exact, so the plant follows it (the paper's claim, Eq 28): to 1 % of the
    # 10 mm steps, where the reference's start was 5 mm off
    assert np.max(np.abs(c["plant_delta"] - ideal)) < 1e-4


def test_ideal_starts_at_rest_under_a_moving_reference(sine: Run) -> None:
    """delta_d'(0) = 9.4 mm/s, the plant at rest: Eq 28 from the plant's (0, 0)."""
    scenario, c = sine
    assert c["delta_d_dot"][0] > 9e-3 and c["plant_delta_dot"][0] == 0.0
    ideal = ideal_response(c, mass=scenario.controller.mass)
    want = eq28(c, scenario.controller.mass, 0.0, 0.0, scenario)
    assert np.max(np.abs(ideal - want)) < 2e-7  # m (a quadratic reference per period: 0.08 um)
    # the plant (model exact) is much nearer to it than to Eq 28 from the reference's velocity
    from_reference = ideal_response(c, mass=scenario.controller.mass, delta0=0.0,
                                    velocity0=float(c["delta_d_dot"][0]))  # fmt: skip
    near, far = (np.max(np.abs(c["plant_delta"] - x)) for x in (ideal, from_reference))
    assert near < 0.5 * far


def test_explicit_initial_state() -> None:
    """delta0 and velocity0 given (a plant moving at the first sample): Eq 28 from them."""
    t = np.arange(2000) * 1e-3
    zero = np.zeros_like(t)
    c = {
        "t": t, "delta_d": np.where(t < 1.0, -0.004, 0.003), "delta_d_dot": zero,
        "delta_d_ddot": zero, "S_d_command": np.where(t < 0.5, 25.0, 50.0),
        "b_command": np.full_like(t, 10.0), "plant_F_int": np.where(t < 1.5, 0.0, 0.1),
    }  # fmt: skip
    ideal = ideal_response(c, mass=0.05, delta0=0.002, velocity0=0.05)
    assert np.max(np.abs(ideal - eq28(c, 0.05, 0.002, 0.05))) < 1e-9
    assert ideal[0] == 0.002


@pytest.mark.parametrize("name", ["square", "sine"])
def test_sweep_deviation_is_from_the_plants_start(name: str, request: Any) -> None:
    """The sweep's rms/max_dev_ideal: delta - Eq 28 from the member's own initial state."""
    scenario, c = request.getfixturevalue(name)
    result = run_batch([scenario])
    m = member_metrics([scenario], result)
    delta = result.delta[:, 0]
    assert delta[0] == 0.0 and result.velocity[0, 0] == 0.0
    smooth = scenario if name == "sine" else None
    want = delta - eq28(c, scenario.controller.mass, 0.0, 0.0, smooth)
    assert m["rms_dev_ideal"][0] == pytest.approx(np.sqrt(np.mean(want**2)), abs=2e-7)
    assert m["max_dev_ideal"][0] == pytest.approx(np.max(np.abs(want)), abs=2e-7)
    assert m["max_dev_ideal"][0] < 1e-4
