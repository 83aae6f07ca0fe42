"""Batch mode (deva_ros.sim.batch): N closed loops vectorised over N equal N scalar runs."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from deva_ros.errors import ConfigError
from deva_ros.scenarios import load_scenario
from deva_ros.sim.batch import perturbed, run_batch
from deva_ros.sim.closed_loop import run_closed_loop

SHORT = {  # fig8's force steps and its 8 mm reference step within 0.8 s
    "duration": 0.8,
    "external_force.step_times": [0.1, 0.25, 0.4, 45.0],
    "delta_d.step_times": [0.55],
}


@pytest.mark.parametrize(
    ("name", "overrides"),
    [("fig8", SHORT), ("fig10", SHORT), ("fig8", {**SHORT, "controller.dob_enabled": True})],
)
def test_batch_equals_scalar_runs(name: str, overrides: dict[str, Any]) -> None:
    """Nominal + 3 perturbed members (15 % film spread): delta to 1e-12 m, commands to 1e-6 V,
    S_c to 1e-6 N/m, F_dist_hat to 1e-9 N, same infeasible flags, as run_closed_loop."""
    base = load_scenario(name, overrides)
    members = [base, *perturbed(base, n=3, spread=0.15, seed=2)]
    batch = run_batch(members)
    moved = 0.0
    for i, member in enumerate(members):
        c = run_closed_loop(member).columns
        assert np.max(np.abs(batch.delta[:, i] - c["plant_delta"])) < 1e-12
        assert np.max(np.abs(batch.velocity[:, i] - c["plant_delta_dot"])) < 1e-9
        assert np.max(np.abs(batch.V1[:, i] - c["V1_command"])) < 1e-6
        assert np.max(np.abs(batch.V2[:, i] - c["V2_command"])) < 1e-6
        assert np.max(np.abs(batch.S_c[:, i] - c["controller_S_c"])) < 1e-6
        assert np.max(np.abs(batch.F_dist_hat[:, i] - c["controller_F_dist_hat"])) < 1e-9
        np.testing.assert_array_equal(batch.infeasible[:, i], c["controller_infeasible"] > 0)
        moved = max(moved, float(np.ptp(c["plant_delta"])))
    assert moved > 1e-3  # the runs really moved
    assert np.ptp(batch.delta[-1]) > 1e-7  # and the members really differ
    assert np.max(batch.S_c) > 1.5 * np.min(batch.S_c)  # the co-contraction raise was used


def test_record_every_decimates() -> None:
    base = load_scenario("fig8", {**SHORT, "duration": 0.05})
    full, every = run_batch([base, base]), run_batch([base, base], record_every=10)
    assert every.delta.shape == (5, 2) and full.delta.shape == (50, 2)
    np.testing.assert_array_equal(every.delta, full.delta[::10])


def test_perturbed_members_stay_valid() -> None:
    """Factors within the spread; c0 + c1 + c2 = 1 is kept; the controller is untouched."""
    base = load_scenario("fig8")
    members = perturbed(base, n=50, spread=0.2, seed=4)
    c1 = np.array([m.plant.films.c1 for m in members]) / base.plant.films.c1
    assert np.all(np.abs(c1 - 1.0) <= 0.2) and np.ptp(c1) > 0.2
    for m in members:
        f = m.plant.films
        assert f.c0 + f.c1 + f.c2 == pytest.approx(1.0, abs=1e-12)
        assert m.controller == base.controller


@pytest.mark.parametrize(
    ("overrides", "word"),
    [({"plant.environment.contact_enabled": True}, "contact"),
     ({"plant.sensors.position_noise": 1e-6}, "sensors"),
     ({"controller.observer": "exact"}, "observer"),
     ({"controller.admissibility": "stiffness"}, "admissibility")],
)  # fmt: skip
def test_unsupported_settings_are_refused(overrides: dict[str, Any], word: str) -> None:
    with pytest.raises(ConfigError, match=word):
        run_batch([load_scenario("fig8", {"duration": 0.01, **overrides})])


def test_members_must_share_the_profiles() -> None:
    a = load_scenario("fig8", {"duration": 0.01})
    b = load_scenario("fig8", {"duration": 0.01, "S_d.offset": 40.0})
    with pytest.raises(ConfigError, match="S_d"):
        run_batch([a, b])
