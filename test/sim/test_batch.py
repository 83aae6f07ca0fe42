"""Batch mode (deva_ros.sim.batch): N closed loops on every core equal N scalar runs, for every
mode, observer and DOB variant, with the wall, noisy sensors and faults."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from deva_ros.errors import ConfigError
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.batch import BatchResult, perturbed, run_batch
from deva_ros.sim.closed_loop import run_closed_loop

SHORT = {  # fig8's force steps and its 8 mm reference step within 0.8 s
    "duration": 0.8,
    "external_force.step_times": [0.1, 0.25, 0.4, 45.0],
    "delta_d.step_times": [0.55],
}
NOISE = {"plant.sensors.position_noise": 2e-6, "plant.sensors.force_noise": 1e-3,
         "plant.sensors.position_resolution": 5e-7}  # fmt: skip
CASES = [
    ("fig8", {}),
    ("fig10", {}),
    ("fig10", {"controller.dob_variant": "paper_eq38"}),
    ("fig8", {"controller.dob_enabled": True}),
    ("fig8", {"controller.admissibility": "stiffness"}),
    ("fig8", {"controller.admissibility": "paper_sigma"}),
    ("fig8", {"controller.observer": "luenberger"}),
    ("fig8", {"controller.observer": "open_loop"}),
    ("fig8", {"controller.observer": "exact", "controller.dob_enabled": True}),
    ("fig8", {"plant.environment.contact_enabled": True,
              "plant.environment.wall_position": 0.004,
              "plant.environment.wall_damping": 2.0}),
    ("fig8", NOISE),
    ("fig8", {"plant.supply.breakdown_field": 9e7}),  # trips after the 8 mm step
    ("fig8", {"delta_d.offset": 0.0185}),  # beyond the travel limit: 0 V and a fault
    ("fig8", {"external_force.step_values": [0.05, 12.0, 0.0, 0.0]}),  # pushed past d
]  # fmt: skip


def assert_equals_scalar_runs(batch: BatchResult, members: list[ClosedLoopScenario]) -> None:
    """delta to 1e-12 m, velocity to 1e-9 m/s, commands to 1e-6 V, S_c to 1e-6 N/m,
    F_dist_hat to 1e-9 N, the same infeasible flags, as run_closed_loop of each member."""
    for i, member in enumerate(members):
        c = run_closed_loop(member).columns
        assert np.max(np.abs(batch.delta[:, i] - c["plant_delta"])) < 1e-12
        assert np.max(np.abs(batch.velocity[:, i] - c["plant_delta_dot"])) < 1e-9
        assert np.max(np.abs(batch.V1[:, i] - c["V1_command"])) < 1e-6
        assert np.max(np.abs(batch.V2[:, i] - c["V2_command"])) < 1e-6
        assert np.max(np.abs(batch.S_c[:, i] - c["controller_S_c"])) < 1e-6
        assert np.max(np.abs(batch.F_dist_hat[:, i] - c["controller_F_dist_hat"])) < 1e-9
        np.testing.assert_array_equal(batch.infeasible[:, i], c["controller_infeasible"] > 0)
    np.testing.assert_allclose(batch.t, c["t"], rtol=0.0, atol=1e-12)  # t_k = k T


@pytest.mark.parametrize(("name", "overrides"), CASES)
def test_batch_equals_scalar_runs(name: str, overrides: dict[str, Any]) -> None:
    """Nominal + 3 perturbed members (15 % film spread, each its own sensor seed)."""
    base = load_scenario(name, {**SHORT, **overrides})
    members = [base, *perturbed(base, n=3, spread=0.15, seed=2)]
    batch = run_batch(members)
    assert_equals_scalar_runs(batch, members)
    assert np.ptp(batch.delta) > 1e-3  # the runs really moved
    assert np.ptp(batch.delta[-1]) > 1e-7  # and the members really differ


def test_cases_reach_what_they_name() -> None:
    """The cases above do what they are there for: raises, contact, trips, noise, a refused
    reference, a safe stop with restarts."""

    def run(overrides: dict[str, Any]) -> Any:
        return run_closed_loop(load_scenario("fig8", {**SHORT, **overrides}))

    sigma = run({"controller.admissibility": "paper_sigma"}).columns
    assert np.max(sigma["controller_sigma"]) > 0.0  # Eq 32 as printed: u_i + sigma
    pushed = run(CASES[-1][1])
    assert any("beyond the films" in p.controller.fault for p in pushed.periods)
    raised = run({"controller.admissibility": "stiffness"}).columns
    assert np.max(raised["controller_S"] - raised["controller_S_d"]) > 1.0
    wall = run(CASES[9][1]).columns
    assert np.max(wall["plant_delta"]) < 0.0045 < np.max(run({}).columns["plant_delta"])
    trip = run({"plant.supply.breakdown_field": 9e7}).columns
    assert trip["plant_fault"][0] == 0.0 and trip["plant_fault"][-1] == 1.0
    noisy = run(NOISE).columns
    assert 1e-6 < np.std(noisy["delta_measured"] - noisy["plant_delta"]) < 3e-6
    refused = run({"delta_d.offset": 0.0185})
    assert refused.periods[-1].controller.fault.endswith("outside travel limit")


def test_members_differ_in_any_parameter_and_profile() -> None:
    """Members with other controller gains, plant mass, modes and profile parameters run in
    one batch, each equal to its own scalar run; the batch equals the class path too."""
    base = load_scenario("fig10", SHORT)
    members = [
        base,
        load_scenario("fig10", {**SHORT, "S_d.offset": 35.0, "b.offset": 14.0}),
        load_scenario("fig10", {**SHORT, "controller.dob_gain": 60.0, "plant.mass": 0.2,
                                "plant.physics_rate_hz": 8000.0}),
        load_scenario("fig10", {**SHORT, "controller.observer": "open_loop",
                                "controller.admissibility": "stiffness",
                                "delta_d.step_values": [0.006], "delta_d.ramp_time": 0.1}),
        load_scenario("fig10", {**SHORT, **NOISE, "plant.sensors.seed": 3,
                                "external_force.sine_amplitude": 0.02,
                                "external_force.sine_frequency_hz": 3.0}),
    ]  # fmt: skip
    batch = run_batch(members)
    assert_equals_scalar_runs(batch, members)
    for i in (0, 3):
        c = run_closed_loop(members[i], fused_loop=False).columns
        assert np.max(np.abs(batch.delta[:, i] - c["plant_delta"])) < 1e-12


def test_record_every_decimates() -> None:
    base = load_scenario("fig8", {**SHORT, "duration": 0.05})
    full, every = run_batch([base, base]), run_batch([base, base], record_every=10)
    assert every.delta.shape == (5, 2) and full.delta.shape == (50, 2)
    np.testing.assert_array_equal(every.delta, full.delta[::10])
    np.testing.assert_array_equal(every.t, full.t[::10])


def test_noisy_members_in_chunks_equal_one_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    """The noise is drawn for a few members at a time (memory); chunks change nothing."""
    from deva_ros.sim import batch as batch_module

    members = perturbed(load_scenario("fig8", {**SHORT, **NOISE, "duration": 0.2}), n=5,
                        spread=0.1, seed=9)  # fmt: skip
    whole = run_batch(members)
    monkeypatch.setattr(batch_module, "NOISE_BUDGET", 2 * 200 * 2)  # two members per chunk
    np.testing.assert_array_equal(run_batch(members).delta, whole.delta)


def test_perturbed_members_stay_valid() -> None:
    """Factors within the spread; c0 + c1 + c2 = 1 is kept; the controller is untouched;
    every member has a sensor seed of its own."""
    base = load_scenario("fig8")
    members = perturbed(base, n=50, spread=0.2, seed=4)
    c1 = np.array([m.plant.films.c1 for m in members]) / base.plant.films.c1
    assert np.all(np.abs(c1 - 1.0) <= 0.2) and np.ptp(c1) > 0.2
    for m in members:
        f = m.plant.films
        assert f.c0 + f.c1 + f.c2 == pytest.approx(1.0, abs=1e-12)
        assert m.controller == base.controller
    assert len({m.plant.sensors.seed for m in members}) == 50


@pytest.mark.parametrize(
    ("overrides", "word"),
    [({"duration": 0.02}, "duration"), ({"controller.control_rate_hz": 500.0}, "control_rate")],
)
def test_members_must_share_the_timing(overrides: dict[str, Any], word: str) -> None:
    a = load_scenario("fig8", {"duration": 0.01})
    b = load_scenario("fig8", {"duration": 0.01, **overrides})
    with pytest.raises(ConfigError, match=word):
        run_batch([a, b])


def test_a_refused_force_raises_as_the_class_path() -> None:
    base = load_scenario("fig8", {"duration": 0.05})
    bad = dataclasses.replace(base, external_force=dataclasses.replace(
        base.external_force, offset=2e4))  # fmt: skip
    with pytest.raises(ConfigError, match="member 1: external_force or disturbance"):
        run_batch([base, bad])


def test_parallel_kernel_is_cached_and_the_nodes_never_load_it() -> None:
    """A fresh process loads the compiled parallel kernel from the cache (no compile) on a
    threading layer of numba's; the ROS nodes' modules, imported first there, do not import
    the batch at all. (This process runs the batch first: it compiles the kernel into the
    cache or loads it from there.)"""
    pytest.importorskip("numba")
    from deva_ros.sim import batch

    batch.run_batch([load_scenario("fig8", {"duration": 0.002})] * 2)
    probe = (
        "import sys, numba\n"
        "import deva_ros.nodes.controller_node, deva_ros.nodes.plant_node\n"
        "import deva_ros.nodes.reference_node\n"
        "nodes_loaded = 'deva_ros.sim.batch' in sys.modules\n"
        "from deva_ros.scenarios import load_scenario\n"
        "from deva_ros.sim import batch\n"
        "batch.run_batch([load_scenario('fig8', {'duration': 0.002})] * 2)\n"
        "s = batch.run_members.stats\n"
        "print(nodes_loaded, sum(s.cache_hits.values()), sum(s.cache_misses.values()),"
        " numba.threading_layer())\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=300).stdout.split()  # fmt: skip
    loaded, hits, misses, layer = out
    assert loaded == "False"
    assert (hits, misses) == ("1", "0") and layer in ("tbb", "omp", "workqueue")
