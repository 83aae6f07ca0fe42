"""The fast plant path is accurate: against a tight LSODA solution of the same closed loop,
and the pure-Python and numba-compiled kernels agree (when numba is installed)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from deva_ros.physics import kernels
from deva_ros.physics.params import PlantParams
from deva_ros.physics.plant import Plant
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import run_closed_loop

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from baseline_lsoda import run_lsoda_loop

SHORT = {"duration": 1.0, "external_force.step_times": [0.2, 0.4, 0.6, 45.0],
         "delta_d.step_times": [0.8]}  # fmt: skip


def test_default_plant_matches_tight_lsoda_closed_loop() -> None:
    """fig8 (force steps, 8 mm reference step) at the default 5 kHz: |delta - LSODA(rtol
    1e-11)| < 1e-7 m (measured 4.5e-8 m; 40 kHz SDIRK3 and tight LSODA agree to 1e-10 m)."""
    scenario = load_scenario("fig8", SHORT)
    fast = run_closed_loop(scenario).columns["plant_delta"]
    reference = run_lsoda_loop(scenario, rtol=1e-11, atol=1e-14)
    assert np.ptp(reference) > 5e-3
    error = np.max(np.abs(fast - reference))
    assert error < 1e-7
    fine = run_closed_loop(load_scenario("fig8", {**SHORT, "plant.physics_rate_hz": 40000.0}))
    assert np.max(np.abs(fine.columns["plant_delta"] - reference)) < 1e-9


def test_compiled_kernels_equal_python_kernels() -> None:
    """With numba, one compiled 1 ms plant step equals the Python one to 1e-13 m."""
    pytest.importorskip("numba")
    plant = Plant(PlantParams())
    plant.command(6000.0, 2500.0)
    s1, s2 = plant.supplies
    args = (5, 2e-4, 0.0, kernels.PlantX(0.0, 0.0, 0.0, 0.0), s1.state,
            s2.state, 0.1, 0.3, 0.0, plant.films.constants,
            plant.environment.constants, s1.constants)  # fmt: skip
    compiled = kernels.advance(*args)
    python = kernels.advance.py_func(*args)  # type: ignore[attr-defined]
    assert abs(compiled.x.delta) > 1e-6  # it moved (1.5 um in 1 ms)
    assert compiled.ok and python.ok
    for a, b in ((compiled.x, python.x), (compiled.s1, python.s1), (compiled.s2, python.s2)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)
