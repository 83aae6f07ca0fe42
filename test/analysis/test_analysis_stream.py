"""Streaming analysis: the metrics and the CSV do not depend on where the run is cut into
windows (derivatives and running medians see across the cuts), the retained subsample thins
out past its limit and says so, messages logged late are aligned and reported, and losses are
counted from the stamps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_samples import changed_layouts, recording, write_messages

from deva_ros.analysis.metrics import Model
from deva_ros.analysis.output import metrics_json
from deva_ros.analysis.report import analyse_bag
from deva_ros.bag import reader
from deva_ros.cli import analyze
from deva_ros.control.params import ControllerParams
from deva_ros.scenarios import load_scenario

MODEL = Model.of(ControllerParams())


@pytest.fixture(scope="module")
def fig10_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fig10 (model mismatch, DOB on: F_dist is rebuilt from derivatives), 4 s."""
    from deva_ros.sim.closed_loop import run_closed_loop
    from deva_ros.sim.output import write_bag

    steps = {"delta_d.step_times": [3.0], "external_force.step_times": [0.5, 1.5, 2.5, 45.0]}
    scenario = load_scenario("fig10", {"duration": 4.0, **steps})
    bag = tmp_path_factory.mktemp("fig10") / "fig10_bag"
    write_bag(run_closed_loop(scenario), bag)  # type: ignore[arg-type]
    return bag


@pytest.fixture(scope="module")
def recorded() -> tuple[Any, ...]:
    """What bringup's recorder writes (bag_samples.recording, seed 1: 3000 periods,
    joint_states missing 10 of them), made once (~2 s): (topic, type, log ns, bytes)."""
    return tuple(recording(seed=1))


@pytest.fixture(scope="module")
def recording_bag(recorded: tuple[Any, ...], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag of ``recorded``."""
    bag = tmp_path_factory.mktemp("recording") / "run"
    write_messages(bag, list(recorded))
    return bag


def _metrics(bag: Path, tmp: Path, **options: Any) -> tuple[dict[str, Any], bytes]:
    csv = tmp / "aligned.csv"
    analysis = analyse_bag(bag, None, MODEL, csv=csv, **options)
    return json.loads(metrics_json(analysis)), csv.read_bytes()


def test_windows_do_not_change_anything(fig10_bag: Path, tmp_path: Path) -> None:
    """Windows of 37 rows (cuts everywhere, also inside the 5-sample medians of F_dist) give
    the same metrics and the same CSV bytes as one window for the whole run."""
    whole, csv_whole = _metrics(fig10_bag, tmp_path, window=10**7)
    cut, csv_cut = _metrics(fig10_bag, tmp_path, window=37)
    assert csv_cut == csv_whole
    assert whole["dob"]["F_dist"]["rms"] > 1e-3  # (a real disturbance is rebuilt)
    assert json.dumps(cut, sort_keys=True) == json.dumps(whole, sort_keys=True) or _close(
        cut, whole
    )


def _close(a: Any, b: Any) -> bool:
    """Equal, floats to 1e-12 relative (sums over windows add in another order)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        return all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        assert len(a) == len(b)
        return all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-300)
        return True
    assert a == b
    return True


def test_retained_samples_thin_out_and_say_so(fig10_bag: Path, tmp_path: Path) -> None:
    """A limit of 1000 retained samples for 4000: every 4th is kept; the S_c percentiles
    come from those, everything else from every sample; a note says so."""
    whole, _ = _metrics(fig10_bag, tmp_path)
    thin, _ = _metrics(fig10_bag, tmp_path, kept_rows=1000)
    assert any("every 4th sample" in note for note in thin["notes"])
    assert not whole["notes"]
    assert thin["tracking"] == whole["tracking"]
    assert thin["stiffness"]["S_c"]["max"] == whole["stiffness"]["S_c"]["max"]
    assert thin["stiffness"]["S_c"]["p50"] == pytest.approx(whole["stiffness"]["S_c"]["p50"],
                                                            rel=0.05)  # fmt: skip


def test_late_messages_are_aligned_and_reported(
    recorded: tuple[Any, ...], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A load-cell message logged 3 s after its stamp (beyond the 1 s the aligner waits; rows
    up to ~1 s were released when it is read, in the last of the 4 chunks) is still counted;
    the note says how many came late."""
    monkeypatch.setattr(reader, "CHUNKS_PER_BATCH", 1)  # (a batch per 1 MiB chunk)
    messages = list(recorded)
    late = next(i for i, m in enumerate(messages) if m[0] == "/deva/load_cell")
    topic, msgtype, log_ns, raw = messages.pop(late)
    messages.append((topic, msgtype, log_ns + 3_000_000_000, raw))
    messages.sort(key=lambda m: m[2])
    write_messages(tmp_path / "late", messages)
    m, _ = _metrics(tmp_path / "late", tmp_path, window=100)
    assert any(note.startswith("load_cell: 1 messages stamped") for note in m["notes"])
    assert m["topics"]["load_cell"]["messages"] == 3000


def test_losses_and_rates_of_a_recording(recording_bag: Path, tmp_path: Path) -> None:
    """joint_states misses 10 periods of 3000 (by its stamps); the rates of a run whose
    layouts change on the way have no gap and run forwards (each batch in log order)."""
    m, _ = _metrics(recording_bag, tmp_path)
    js = m["losses"]["joint_states"]
    assert (js["received"], js["missing"], js["expected"], js["gaps"]) == (2990, 10, 3000, 1)
    assert js["nominal_period"] == pytest.approx(1e-3)
    assert m["losses"]["plant_state"]["missing"] == 0
    assert m["losses"]["reference"]["nominal_period"] == pytest.approx(0.1)
    write_messages(tmp_path / "changing", changed_layouts())
    m, _ = _metrics(tmp_path / "changing", tmp_path)
    for name in ("joint_states", "plant_state", "reference", "impedance"):
        rates, losses = m["topics"][name], m["losses"][name]
        assert (rates["gaps"], losses["missing"], losses["out_of_order"]) == (0, 0, 0), name


def test_table_shows_losses(recording_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert analyze.main([str(recording_bag)]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert line.startswith("LOSSES (missing by stamp gaps):")
    assert "joint_states 10 of 3000 (0.3 %)" in line and "plant_state 0 of 3000" in line


def test_damaged_bag_leaves_no_csv(tmp_path: Path, fig10_bag: Path) -> None:
    """A bag that fails half-way: exit 1, the CSV written so far removed."""
    import shutil

    bag = tmp_path / "bag"
    shutil.copytree(fig10_bag, bag)
    (mcap,) = bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 4096] = np.random.default_rng(0).bytes(4096)
    mcap.write_bytes(bytes(data))
    assert analyze.main([str(bag), "--out", str(tmp_path / "out")]) == 1
    assert not list((tmp_path / "out").glob("*.csv*"))
