"""``rerun``: the recorded inputs through the offline controller. Unchanged, it reproduces the
recorded commands; with a stiffer S_d the commanded stiffness follows the new value."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_samples import assert_readers_decode_every_message

from deva_ros import contract as c
from deva_ros.analysis import rerun as analysis_rerun
from deva_ros.analysis.rerun import NEEDED, base_params
from deva_ros.bag.reader import read_topics
from deva_ros.bag.writer import KIT, ContractBagWriter
from deva_ros.cli.rerun import main
from deva_ros.config_files import with_overrides

SECONDS = 3.0  # the length of the sim_bag fixture (conftest.py)


def _report(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_unchanged_rerun_reproduces_the_recorded_commands(
    sim_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = _report(capsys, str(sim_bag), "--scenario", "fig8", "--out", str(tmp_path / "a"))
    assert report["compared"] == report["periods"] == round(SECONDS * 1000)
    assert report["V1_max_difference_V"] < 1e-6
    assert report["V2_max_difference_V"] < 1e-6
    assert report["V1_recorded_range_V"][1] > 1000.0  # the run did drive the films


def test_stiffer_S_d_is_what_the_rerun_commands(
    sim_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "b"
    report = _report(capsys, str(sim_bag), "--scenario", "fig8", "--set", "S_d=80",
                     "--out", str(out))  # fmt: skip
    assert report["changes"] == {"S_d": 80}
    assert report["V1_max_difference_V"] > 10.0 or report["V2_max_difference_V"] > 10.0
    state = read_topics(out / "rerun_bag")["controller_state"]
    assert np.all(state["controller_S_d"] == 80.0)
    recorded = read_topics(sim_bag)["controller_state"]
    assert np.all(recorded["controller_S_d"] == 50.0)
    assert (out / "rerun.csv").read_text().count("\n") == report["periods"] + 1


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main([str(tmp_path), "--set", "S_d=-5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "S_d" in err


# --- the compiled periods against Controller.step ----------------------------------------------

SHORT = {"duration": 2.5, "external_force.step_times": [0.4, 0.9, 1.4, 45.0],
         "delta_d.step_times": [1.8]}  # fig8's steps within 2.5 s  # fmt: skip


@pytest.fixture(scope="module", params=["fig8", "fig10"])
def moving_bag(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """A bag of fig8 (or fig10: model mismatch, DOB on) with its steps in 2.5 s: its
    scenario's name and the topics rerun reads from it (read once; read-only arrays)."""
    from deva_ros.scenarios import load_scenario
    from deva_ros.sim.closed_loop import run_closed_loop
    from deva_ros.sim.output import write_bag

    bag = tmp_path_factory.mktemp(request.param) / "bag"
    write_bag(run_closed_loop(load_scenario(request.param, SHORT)), bag)  # type: ignore[arg-type]
    topics = read_topics(bag, topics=NEEDED)
    for series in topics.values():
        for values in series.values():
            values.flags.writeable = False  # (shared: a test changing them fails)
    return request.param, topics


def _both_ways(topics: dict, params: Any, monkeypatch: pytest.MonkeyPatch) -> tuple:
    """The rerun through the compiled kernel and through Controller (kernel switched off)."""
    fast = analysis_rerun.rerun(topics, params, {})
    with monkeypatch.context() as patch:
        patch.setattr(analysis_rerun, "_compiled", lambda *_: (None, None))
        slow = analysis_rerun.rerun(topics, params, {})
    return fast, slow


@pytest.mark.parametrize(
    "changes",
    [{}, {"S_d": 80.0, "b": 20.0}, {"admissibility": "stiffness"}, {"observer": "luenberger"},
     {"dob_enabled": True, "dob_variant": "paper_eq38"}, {"dob_enabled": True}],
    ids=["unchanged", "stiffer", "stiffness_mode", "luenberger", "eq38", "dob"],
)  # fmt: skip
def test_compiled_periods_equal_the_controller(
    moving_bag: tuple, changes: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The kernel's commands and reports equal Controller.step's, bit for bit."""
    scenario, topics = moving_bag
    params = with_overrides(base_params(scenario, None), changes)
    fast, slow = _both_ways(topics, params, monkeypatch)
    assert fast.compiled and not slow.compiled
    np.testing.assert_array_equal(fast.rerun, slow.rerun)
    np.testing.assert_array_equal(fast.states, slow.states)
    assert np.ptp(fast.rerun[:, 0]) > 100.0  # (the commands do move)


def test_irregular_intervals_and_gaps_run_compiled(
    moving_bag: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Measurements 0.4 to 3.6 periods apart (a lossy real-time run: 2 of every 5 lost, the
    rest jittered) and a gap of 10 periods (the estimates restart) run compiled and equal
    Controller's."""
    scenario, topics = moving_bag
    rng = np.random.default_rng(4)
    periods = np.arange(len(topics["joint_states"]["t"]))
    keep = np.flatnonzero((periods % 5 != 1) & (periods % 5 != 2) | (periods < 3))
    jittered = {
        name: {col: values[keep] for col, values in series.items()}
        for name, series in topics.items()
    }
    jittered["joint_states"]["t"] = jittered["joint_states"]["t"] + rng.uniform(
        -3e-4, 3e-4, len(keep)
    )
    params = base_params(scenario, None)
    fast, slow = _both_ways(jittered, params, monkeypatch)
    assert fast.compiled
    np.testing.assert_array_equal(fast.rerun, slow.rerun)
    np.testing.assert_array_equal(fast.states, slow.states)
    gap = {name: {col: np.delete(v, slice(1000, 1009)) for col, v in series.items()}
           for name, series in topics.items()}  # fmt: skip
    assert np.diff(gap["joint_states"]["t"]).max() == pytest.approx(0.010)
    fast, slow = _both_ways(gap, params, monkeypatch)
    assert fast.compiled
    np.testing.assert_array_equal(fast.rerun, slow.rerun)
    np.testing.assert_array_equal(fast.states, slow.states)


def test_rerun_bag_is_the_per_message_bag(sim_bag: Path, tmp_path: Path) -> None:
    """DIR/rerun_bag written in bulk is byte for byte the bag of writing each message."""
    topics = read_topics(sim_bag, topics=NEEDED)
    result = analysis_rerun.rerun(topics, base_params("fig8", None), {"S_d": 70.0})
    analysis_rerun.write_outputs(result, topics, tmp_path / "bulk")
    with ContractBagWriter(tmp_path / "single" / "rerun_bag") as bag:
        for name, make in (("joint_states", c.joint_states), ("load_cell", c.load_cell)):
            series = topics[name]
            for tk, v in zip(series["t"], series[c.COLUMNS[name][0]], strict=True):
                bag.write(name, tk, make(KIT, tk, v))
        for k, tk in enumerate(result.t):
            bag.write("voltage_command", tk, c.voltage_command(KIT, *result.rerun[k]))
            bag.write("controller_state", tk, c.message(KIT, "controller_state", tk,
                                                        result.states[k].tolist()))  # fmt: skip
    for name in ("rerun_bag_0.mcap", "metadata.yaml"):
        bulk = (tmp_path / "bulk" / "rerun_bag" / name).read_bytes()
        assert bulk == (tmp_path / "single" / "rerun_bag" / name).read_bytes(), name
    assert_readers_decode_every_message(tmp_path / "bulk" / "rerun_bag")
