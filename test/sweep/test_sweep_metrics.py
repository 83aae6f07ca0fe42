"""Per-member metrics of a sweep (deva_ros.sweep.metrics) against analyze's metrics and the
plant's ground truth of the same run; the divergence rule on known cases."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from deva_ros.analysis import metrics as am
from deva_ros.analysis.report import analyse_bag
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.batch import BatchResult
from deva_ros.sim.closed_loop import ClosedLoopResult, ideal_response, run_closed_loop
from deva_ros.sim.output import write_bag
from deva_ros.sweep.metrics import member_metrics


def _as_batch(sc: ClosedLoopScenario, cols: dict[str, NDArray[np.float64]], k: int) -> BatchResult:
    """A one-member BatchResult of a scalar run, recorded every k-th period at t = j T (as
    run_batch records it)."""
    n = len(cols["t"])

    def c(name: str) -> NDArray[np.float64]:
        return cols[name][::k][:, None]

    t = np.arange(0, n, k) * sc.controller.period
    return BatchResult(t, c("plant_delta"), c("plant_delta_dot"), c("V1_command"),
                       c("V2_command"), c("controller_S_c"), c("controller_F_dist_hat"),
                       c("controller_infeasible") > 0.5)  # fmt: skip


def _run(name: str, overrides: dict[str, Any] | None = None) -> tuple[Any, Any]:
    sc = load_scenario(name, overrides or {})
    return sc, run_closed_loop(sc).columns


@pytest.fixture(scope="module")
def shipped() -> Callable[[str], tuple[ClosedLoopScenario, ClosedLoopResult]]:
    """The run of a shipped scenario as it is, simulated once per module (read only)."""
    runs: dict[str, tuple[ClosedLoopScenario, ClosedLoopResult]] = {}

    def run(name: str) -> tuple[ClosedLoopScenario, ClosedLoopResult]:
        if name not in runs:
            sc = load_scenario(name, {})
            assert isinstance(sc, ClosedLoopScenario)
            runs[name] = sc, run_closed_loop(sc)
            for column in runs[name][1].columns.values():
                column.flags.writeable = False  # (shared: a test changing it fails)
        return runs[name]

    return run


@pytest.mark.parametrize("name", ["fig8", "fig10"])
def test_metrics_equal_analyze_on_every_sample(
    name: str, tmp_path: Path, shipped: Callable[[str], tuple[Any, Any]]
) -> None:
    """record_every = 1: the same samples analyze reads (the run's bag), the same figures."""
    sc, result = shipped(name)
    cols = result.columns
    m = {k: v[0] for k, v in member_metrics([sc], _as_batch(sc, cols, 1)).items()}
    write_bag(result, tmp_path / "bag")
    a = analyse_bag(tmp_path / "bag", None, am.Model.of(sc.controller)).metrics
    track, ss = a.tracking, a.steady_state
    assert track is not None and ss is not None
    assert m["rms_error"] == pytest.approx(track.stats.rms, rel=1e-12)
    assert m["max_error"] == pytest.approx(track.stats.max_abs, rel=1e-12)
    settled = [s for s in ss.segments if s.settled]
    assert len(settled) == 6  # fig8/fig10: every force / reference segment settles
    for s in settled:
        assert s.t_start is not None
        assert m[f"ss_error_t{round(s.t_start, 6):g}"] == pytest.approx(s.error, abs=1e-12)
    assert m["ss_worst_rel_error"] == pytest.approx(ss.worst_rel_error, rel=1e-12)
    assert m["ss_worst_rel_error"] < 1e-3  # Eq 28 at rest: e = F_int / S_d
    stiff, volts = a.stiffness, a.voltages
    assert stiff is not None and volts is not None
    assert m["raised_fraction"] == pytest.approx(stiff.raised_fraction, rel=1e-12)
    assert m["raised_fraction"] > 0.3  # the 8 mm step raises S_c for the rest of the run
    assert m["S_c_max"] == pytest.approx(stiff.S_c.max, rel=1e-12)
    assert m["u_min_fraction"] == pytest.approx(volts.either_at_u_min_fraction, rel=1e-12)
    assert volts.V1.max is not None and volts.V2.max is not None
    assert m["V_max"] == pytest.approx(max(volts.V1.max, volts.V2.max), rel=1e-12)
    assert m["V_min"] == pytest.approx(1.0)  # an input at u_min = (1 V)^2
    ideal = ideal_response(cols, mass=sc.controller.mass)
    dev = cols["plant_delta"] - ideal
    assert m["rms_dev_ideal"] == pytest.approx(np.sqrt(np.mean(dev**2)), rel=1e-6)
    assert m["rms_dev_ideal"] < 1e-5  # fig10: the DOB keeps it on the ideal response
    # the largest commanded field leads the supplies' (first-order lag, no overshoot)
    true_field = max(cols["plant_E1"].max(), cols["plant_E2"].max())
    assert true_field <= m["field_max"] <= 1.01 * true_field
    assert m["stable"] and np.isnan(m["diverged_at"]) and not m["breakdown_trip"]
    assert m["bT_over_m"] == pytest.approx(10.0 * 1e-3 / 0.1)


def test_decimated_metrics_stay_close(shipped: Callable[[str], tuple[Any, Any]]) -> None:
    """record_every = 10 (the default): the figures move by little."""
    sc, result = shipped("fig10")
    cols = result.columns
    full = member_metrics([sc], _as_batch(sc, cols, 1))
    every = member_metrics([sc], _as_batch(sc, cols, 10))
    for name, rel in (("rms_error", 1e-3), ("rms_dev_ideal", 0.2), ("raised_fraction", 1e-3),
                      ("S_c_max", 0.01), ("V_max", 0.01), ("ss_error_t5", 0.05)):  # fmt: skip
        assert every[name][0] == pytest.approx(full[name][0], rel=rel), name


def test_breakdown_trip_matches_the_plant() -> None:
    """With the breakdown field lowered to 80 MV/m the plant's supply trips in fig8 (the
    8 mm step needs ~120 MV/m): the sweep reports the trip."""
    early = {"duration": 2.0, "delta_d.step_times": [1.0]}  # the step at 1 s, not 30 s
    sc, cols = _run("fig8", {**early, "plant.supply.breakdown_field": 80e6})
    m = member_metrics([sc], _as_batch(sc, cols, 10))
    assert cols["plant_fault"].max() == 1.0
    assert m["breakdown_trip"][0] and m["field_max"][0] > 80e6
    nominal, cols = _run("fig8", early)
    assert cols["plant_fault"].max() == 0.0
    assert not member_metrics([nominal], _as_batch(nominal, cols, 10))["breakdown_trip"][0]


def test_divergence_needs_sustained_saturation() -> None:
    """Diverged: half of a 0.1 s window infeasible, |delta| >= d, or a non-finite value;
    a brief infeasible spell is not divergence."""
    sc = load_scenario("fig8", {"duration": 1.0})
    n, period = 1000, sc.controller.period
    t = np.arange(n) * period
    zeros = np.zeros((n, 4))
    infeasible = np.zeros((n, 4), dtype=bool)
    infeasible[300:330, 0] = True  # 30 ms: brief
    infeasible[500::2, 1] = True  # every other period from 0.5 s: sustained
    delta = zeros.copy()
    delta[700, 2] = 0.02  # reaches d
    delta[800, 3] = np.nan
    v = np.full((n, 4), 100.0)
    result = BatchResult(t, delta, zeros, v, v, zeros + 50.0, zeros, infeasible)
    m = member_metrics([sc] * 4, result)
    assert m["stable"].tolist() == [True, False, False, False]
    np.testing.assert_allclose(m["diverged_at"][1:], [0.5, 0.7, 0.8])
    assert np.isnan(m["diverged_at"][0])
