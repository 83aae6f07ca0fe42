"""Sweep specs (deva_ros.sweep.spec) and the sweep CLI's refusals: everything before any work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deva_ros.cli import sweep as sweep_cli
from deva_ros.config_files import with_overrides
from deva_ros.errors import ConfigError
from deva_ros.scenarios import load_scenario
from deva_ros.sweep.spec import SweepSpec, apply_overrides, auto_chunk_size, build, plan_chunks


def test_range_includes_stop_on_the_step_with_exact_decimals() -> None:
    s = build(SweepSpec("fig10", grids=("S_d.offset=20:200:10", "b.offset=0.1:0.35:0.05")))
    assert s.axes[0].values == tuple(float(v) for v in range(20, 201, 10))  # 19, STOP in
    assert s.axes[1].values == (0.1, 0.15, 0.2, 0.25, 0.3, 0.35)  # no 0.30000000000000004
    assert s.size == 19 * 6
    # the first axis varies slowest; member i is cell (i // 6, i % 6)
    assert s.parameters(7) == {"S_d.offset": 30.0, "b.offset": 0.15}
    assert s.member(7).S_d.offset == 30.0 and s.member(7).b.offset == 0.15
    off_step = build(SweepSpec("fig10", grids=("b.offset=2:51:4",)))
    assert off_step.axes[0].values[-1] == 50.0  # STOP not on the step: not included


def test_lists_tied_keys_and_typed_values() -> None:
    s = build(SweepSpec("fig10", grids=("controller.observer=kalman,luenberger",
                                        "plant.mass,controller.mass=0.05,0.2")))  # fmt: skip
    assert s.axes[0].values == ("kalman", "luenberger")
    m = s.member(3)  # luenberger, 0.2 kg
    assert m.controller.observer == "luenberger"
    assert m.plant.mass == m.controller.mass == 0.2
    assert s.columns == ("controller.observer", "plant.mass,controller.mass")
    steps = build(SweepSpec("fig10", grids=("external_force.step_values=[0.05,-0.05,0.1,-0.1],"
                                            "[0.1,-0.1,0.2,-0.2]",)))  # fmt: skip
    assert steps.member(1).external_force.step_values == (0.1, -0.1, 0.2, -0.2)


def test_spreads_are_reproducible_per_key_and_independent_of_n() -> None:
    one = build(SweepSpec("fig10", spreads=("plant.films.C1=0.1",), samples=50, seed=3))
    two = build(SweepSpec("fig10", spreads=("plant.films.v1=0.2,normal", "plant.films.C1=0.1"),
                          samples=500, seed=3))  # fmt: skip
    c1_one = np.array([one.parameters(i)["plant.films.C1"] for i in range(50)])
    c1_two = np.array([two.parameters(i)["plant.films.C1"] for i in range(50)])
    np.testing.assert_array_equal(c1_one, c1_two)  # same stream: other spreads, N don't matter
    nominal = load_scenario("fig10").plant.films.C1
    factors = c1_one / nominal - 1.0
    assert np.all(np.abs(factors) <= 0.1) and np.ptp(factors) > 0.1  # uniform in [-0.1, 0.1]
    v1 = np.array([two.parameters(i)["plant.films.v1"] for i in range(500)]) / 5.16 - 1.0
    assert abs(np.std(v1) - 0.2) < 0.03 and np.max(np.abs(v1)) > 0.3  # normal, sd 20 %
    other = build(SweepSpec("fig10", spreads=("plant.films.C1=0.1",), samples=50, seed=4))
    assert other.parameters(0) != one.parameters(0)


def test_c2_follows_a_varied_c1_and_grid_cells_share_the_draws() -> None:
    s = build(SweepSpec("fig10", grids=("b.offset=10,20",), spreads=("plant.films.c1=0.2",),
                        samples=4, seed=1))  # fmt: skip
    assert s.derived == ("plant.films.c2",) and s.size == 8
    for i in range(8):
        films = s.member(i).plant.films
        assert films.c0 + films.c1 + films.c2 == pytest.approx(1.0, abs=1e-12)
        assert s.parameters(i)["plant.films.c2"] == films.c2
    assert s.parameters(1)["plant.films.c1"] == s.parameters(5)["plant.films.c1"]
    assert s.member(1).b.offset == 10.0 and s.member(5).b.offset == 20.0


def test_members_that_share_profiles_are_batched_together() -> None:
    s = build(SweepSpec("fig10", grids=("plant.mass=0.05,0.1", "b.offset=10,20,30")))
    plan = plan_chunks(s.members, chunk_size=100)
    assert plan == [[0, 3], [1, 4], [2, 5]]  # one batch per b (a profile), masses within
    assert plan_chunks(s.members, chunk_size=1) == [[0], [3], [1], [4], [2], [5]]
    mc = build(SweepSpec("fig10", spreads=("plant.films.C1=0.1",), samples=1000))
    assert auto_chunk_size(mc.members, workers=2, record_every=10) == 250  # 2 chunks a worker
    assert auto_chunk_size(mc.members, workers=2, record_every=1) < 250  # memory bound


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--grid", "b.ofset=1:5:1"], "b.ofset: unknown key"),
        (["--grid", "plant.mass=0.1,-0.1"], "plant.mass: must be >= 0"),
        (["--grid", "b.offset=5:1:1"], "--grid b.offset: needs STEP > 0 and STOP >= START"),
        (["--grid", "b.offset=1:x:1"], "--grid b.offset: START:STOP:STEP must be numbers"),
        (["--grid", "controller.admissibility=co_contraction,sigma"],
         "controller.admissibility: 'sigma' is not one of"),
        (["--monte-carlo", "10", "--spread", "plant.films.C1=abc"],
         "--spread plant.films.C1: REL must be a number"),
        (["--monte-carlo", "10", "--spread", "controller.observer=0.1"],
         "--spread controller.observer: a relative spread needs a real-valued parameter"),
        (["--monte-carlo", "10", "--spread", "plant.films.C1=0.1,gauss"],
         "--spread plant.films.C1: 'gauss' is not one of uniform, normal"),
        (["--monte-carlo", "10", "--spread", "plant.films.C1=2,normal"],
         "plant.films.C1: must be >= 0 Pa"),  # a member draws a negative C1
        (["--grid", "b.offset=1,2", "--set", "b.offset=3"], "b.offset: given more than once"),
        (["--set", "plant.mas=1", "--grid", "b.offset=1,2"], "plant.mas: unknown key"),
        (["--spread", "plant.films.C1=0.1"], "--monte-carlo N and --spread KEY=REL go together"),
        ([], "nothing to sweep"),
        (["--grid", "b.offset=1,2", "--set", "duration=0.01"],
         "--record-every: 10 leaves fewer than 2 samples of the 10 control periods"),
        # what the batch path refuses (as the class path would): refused before any work
        (["--grid", "b.offset=1,2", "--set", "external_force.offset=2e4"],
         "--set external_force.offset=2e4: the batch path cannot run it"),
        (["--grid", "b.offset=1,2", "--scheduler", "localhost"], "--scheduler: expected tcp://"),
        (["--grid", "b.offset=1,2", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
         "--workers sizes the local cluster"),
    ],
)  # fmt: skip
def test_bad_specs_exit_2_naming_the_key_before_any_work(
    flags: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    status = sweep_cli.main(["--scenario", "fig10", "--out", str(out), *flags])
    err = capsys.readouterr().err
    assert status == 2, err
    assert named in err and err.startswith("sweep: error: ") and err.count("\n") == 1, err
    assert not out.exists()  # nothing written, no cluster started


def test_force_position_scenarios_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--scenario", "fig5", "--grid", "amplitude=0.01,0.02", "--out", str(tmp_path / "o")]
    assert sweep_cli.main(args) == 2
    assert "fig5: is a force_position scenario" in capsys.readouterr().err


def test_member_index_is_checked() -> None:
    s = build(SweepSpec("fig10", grids=("b.offset=10,20",)))
    with pytest.raises(ConfigError, match=r"member 2: the sweep has members 0 \.\. 1"):
        s.member(2)


def test_members_equal_with_overrides_and_errors_read_the_same() -> None:
    """apply_overrides (the fast path members use) = config_files.with_overrides."""
    s = build(SweepSpec("fig10", grids=("plant.mass,controller.mass=0.05,0.2",
                                        "delta_d.step_times=[1.0],[2.0]"),
                        spreads=("plant.films.c1=0.2", "controller.films.C1=0.1,normal"),
                        samples=3, seed=5))  # fmt: skip
    for i in range(s.size):
        assert s.member(i) == with_overrides(s.base, s.overrides(i))
    assert s.member(3).delta_d.step_times == (2.0,)  # cell 1: (0.05 kg, 2.0 s)
    for bad in ({"plant.films.c1": 0.5}, {"controller.films.C1": -1.0}, {"b.offset": "x"}):
        with pytest.raises(ConfigError) as slow:
            with_overrides(s.base, bad)
        with pytest.raises(ConfigError) as fast:
            apply_overrides(s.base, bad)
        assert str(fast.value) == str(slow.value)


def test_the_record_reads_back_as_written_and_an_incomplete_one_is_refused(
    tmp_path: Path,
) -> None:
    """sweep.json (SweepRecord): written and read back equal, keys in the documented order,
    the summary only once there is one; a record missing a key is a ConfigError naming it."""
    import json

    from deva_ros.sweep.report import Summary
    from deva_ros.sweep.store import ResultsFolder, RunEntry, new_record

    s = build(SweepSpec("fig10", sets=("duration=0.3",), grids=("S_d.offset=40,60",),
                        spreads=("plant.films.C1=0.05",), samples=2))  # fmt: skip
    record = new_record(s, plan_chunks(s.members, 3), 3)
    folder = ResultsFolder(tmp_path / "sw")
    folder.write_record(record)
    assert folder.read_record() == record
    stored = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert list(stored) == ["format", "command", "spec", "scenario", "members", "axes",
                            "spreads", "derived", "metrics", "chunk_size", "chunks", "versions",
                            "runs", "status"]  # fmt: skip
    assert stored["spec"] == s.spec.to_json() and stored["chunks"] == record.chunks
    assert stored["axes"] == [{"column": "S_d.offset", "keys": ["S_d.offset"],
                               "values": [40.0, 60.0]}]  # fmt: skip
    record.runs.append(RunEntry("2026-01-01T00:00:00Z", "here", 1, 2, 1.5, 1.0, 0.9,
                                "complete", [[["python", "3"]]]))  # fmt: skip
    record.summary = Summary(4, 0, 0, float("nan"), None, [{"member": 0, "x": float("inf")}])
    record.status = "complete"
    folder.write_record(record)
    stored = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert list(stored)[-2:] == ["status", "summary"]
    assert stored["summary"]["worst_rank"] is None  # NaN: null
    assert stored["summary"]["worst_rows"] == [{"member": 0, "x": None}]
    assert stored["runs"][0]["chunks_run"] == 2
    del stored["chunks"]
    (tmp_path / "sw" / "sweep.json").write_text(json.dumps(stored))
    with pytest.raises(ConfigError, match=r"not a complete sweep record.*chunks"):
        folder.read_record()
