"""``analyze BAG``: metrics of recorded runs checked against physics (Eq 28, Fig 5) and against
the simulator's own columns; its files; clear one-line errors for bags it cannot use."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from analysis_helpers import Completed, call
from numpy.typing import NDArray
from rosbags.rosbag2 import StoragePlugin, Writer

from deva_ros import contract as c
from deva_ros.analysis import cycles
from deva_ros.bag import reader
from deva_ros.bag.writer import KIT, TYPESTORE, ContractBagWriter, rosbags_qos
from deva_ros.cli import analyze, sim
from deva_ros.scenarios import load_scenario
from deva_ros.sim.force_position import curve_metrics, run_force_position

Columns = dict[str, NDArray[np.float64]]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
F_STEPS = [1.0, 3.5, 6.0, 45.0]  # s: F_int 0.05, -0.05, 0.1 from these on (fig8's values)
FIG8 = ["--set", "duration=9.5", "--set", f"external_force.step_times={F_STEPS}",
        "--set", "delta_d.step_times=[6.0]"]  # fmt: skip
FIG10 = ["--set", "duration=5", "--set", "external_force.step_times=[1.0,3.0,4.5,45.0]",
         "--set", "delta_d.step_times=[4.0]"]  # fmt: skip


class Run(NamedTuple):
    """A simulated scenario, its bag, and what ``analyze --json --out`` made of it."""

    sim: Columns  # the simulator's CSV
    bag: Path
    out: Path
    metrics: dict[str, Any]


def _read_csv(path: Path) -> Columns:
    with path.open(newline="", encoding="utf-8") as stream:
        rows = list(csv.reader(stream))
    body = np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(rows[0])}


def run_analyze(*args: str | Path) -> Completed:
    """``analyze ARGS`` in this process (analysis_helpers.call)."""
    return call(analyze.main, *args)


def _simulate(folder: Path, scenario: str, sets: list[str], *options: str) -> Run:
    """sim (no figures: only its CSV and bag are read), then analyze ``options``."""
    out = folder / "sim"
    assert sim.main(["--scenario", scenario, "--out", str(out), *sets, "--no-plots"]) == 0
    bag = out / f"{scenario}_bag"
    result = run_analyze(
        bag, "--json", "--out", folder / "analysis", "--scenario", scenario, *options
    )
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    return Run(_read_csv(out / f"{scenario}.csv"), bag, folder / "analysis",
               json.loads(result.stdout))  # fmt: skip


@pytest.fixture(scope="module")
def fig8(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """fig8 shortened: F_int steps at 1, 3.5 and 6 s, the 8 mm reference step at 6 s."""
    return _simulate(tmp_path_factory.mktemp("fig8"), "fig8", FIG8)


@pytest.fixture(scope="module")
def fig10(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """fig10 shortened: model mismatch, DOB on (its CSV is read, not its figures)."""
    return _simulate(tmp_path_factory.mktemp("fig10"), "fig10", FIG10, "--no-plots")


def _rms(x: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(x[np.isfinite(x)] ** 2)))


# --- fig8: Eq 28 and the columns of the run ----------------------------------------------------


def test_steady_state_error_is_F_int_over_S_d_to_1_percent(fig8: Run) -> None:
    """Each F_int step gives e = F_int / S_d at rest (Eq 28), also with the stiffness raised
    after the 8 mm reference step (co-contraction keeps Eq 28 exact)."""
    ss = fig8.metrics["steady_state"]
    segments = [s for s in ss["segments"] if s["F_int"] != 0.0]
    assert [round(s["t_start"], 3) for s in segments] == F_STEPS[:3]
    scenario = load_scenario("fig8", {"external_force.step_times": F_STEPS})
    for s in segments:
        assert s["S_d"] == 50.0 and s["settled"]
        assert s["F_int"] == pytest.approx(
            scenario.external_force.sample(s["t_end"])[0], abs=1e-12
        )
        assert s["e_ss"] == pytest.approx(s["F_int"] / s["S_d"], rel=0.01)
        assert abs(s["rel_error"]) < 0.01
    assert segments[-1]["delta_d"] == 0.008 and segments[-1]["raised_fraction"] > 0.9
    assert ss["worst_rel_error"] < 0.01


def test_metrics_equal_the_simulated_columns(fig8: Run) -> None:
    """Tracking error, stiffness raise and observer error computed from the bag equal those
    of the simulator's own columns (an independent path: no bag involved)."""
    s, m = fig8.sim, fig8.metrics
    e = s["plant_delta"] - s["delta_d"]
    assert m["tracking"]["rms"] == pytest.approx(_rms(e), rel=1e-12)
    assert m["tracking"]["max_abs"] == pytest.approx(np.max(np.abs(e)), rel=1e-12)
    raised = np.mean(s["controller_S_c"] > s["S_d_command"] * (1 + 1e-6))
    assert m["stiffness"]["raised_fraction"] == pytest.approx(raised, abs=1e-12)
    assert 0.0 < raised < 1.0
    assert m["stiffness"]["S_c"]["max"] == pytest.approx(s["controller_S_c"].max(), rel=1e-12)
    err = s["controller_F_ve_hat"] - s["plant_F_ve"]
    assert m["observer"]["F_ve"]["rms"] == pytest.approx(_rms(err), rel=1e-9)
    assert m["samples"] == len(s["t"]) and m["base_topic"] == "plant_state"


def test_raised_stiffness_puts_one_input_at_u_min(fig8: Run) -> None:
    """Co-contraction raises S_c exactly when an input would fall below u_min (MODEL.md §5):
    the time at u_min equals the time raised (to a sample or two at the switching)."""
    m = fig8.metrics
    raised, at_min = m["stiffness"]["raised_fraction"], m["voltages"]["either_at_u_min_fraction"]
    assert at_min == pytest.approx(raised, abs=3 / m["samples"])
    v = m["voltages"]
    assert v["V2"]["min"] == pytest.approx(1.0, rel=1e-6)  # u_min = (1 V)^2
    assert v["V1"]["max"] <= v["v_max"] and v["V1"]["at_v_max_fraction"] == 0.0


def test_dob_error_is_small_without_mismatch(fig8: Run) -> None:
    """Exact model, DOB off: the reconstructed F_dist (MODEL.md §6) is ~0, so is F_dist_hat."""
    dob = fig8.metrics["dob"]
    assert dob["active"] is False
    assert dob["F_dist"]["rms"] < 1e-3  # N, against forces of ~1 N in the run


def test_dob_reference_matches_the_simulators_F_dist(fig10: Run) -> None:
    """fig10: F_dist rebuilt from the bag (momentum balance) agrees with the simulator's
    F_dist to a few % of its size; the DOB tracks it (its error is below F_dist itself)."""
    rebuilt = _read_csv(fig10.out / "fig10_bag.csv")["F_dist"]
    truth = fig10.sim["F_dist"]
    assert _rms(rebuilt - truth) < 0.05 * _rms(truth)
    dob = fig10.metrics["dob"]
    assert dob["active"] is True
    assert dob["F_dist"]["rms"] == pytest.approx(_rms(truth), rel=0.05)
    assert dob["error"]["rms"] < 0.5 * dob["F_dist"]["rms"]


def test_rates_gaps_and_no_loops(fig8: Run) -> None:
    """One message per 1 ms period on every topic, no gap; no periodic motion in fig8."""
    topics = fig8.metrics["topics"]
    assert set(topics) == set(c.TOPICS)
    for rate in topics.values():
        assert rate["messages"] == len(fig8.sim["t"])
        assert rate["rate_hz"] == pytest.approx(1000.0, rel=1e-9)
        assert rate["gaps"] == 0 and rate["missing_estimate"] == 0
    assert fig8.metrics["hysteresis"] == []
    assert fig8.metrics["faults"]["onsets"] == 0


def test_files_csv_png_json(fig8: Run) -> None:
    """--out: the aligned CSV (the run's values, one row per period), the PNG, the JSON."""
    name = fig8.bag.name
    table = _read_csv(fig8.out / f"{name}.csv")
    assert len(table["t"]) == len(fig8.sim["t"])
    for column in ("plant_delta", "delta_d", "controller_S_c", "V1_command", "force_measured"):
        np.testing.assert_array_equal(table[column], fig8.sim[column])
    assert "F_dist" in table
    png = (fig8.out / f"{name}.png").read_bytes()
    assert png[:8] == PNG_MAGIC and len(png) > 20_000
    saved = json.loads((fig8.out / f"{name}_metrics.json").read_text(encoding="utf-8"))
    assert saved == fig8.metrics
    assert not (fig8.out / f"{name}_fp.png").exists()  # no periodic motion


def test_table_output(fig8: Run, capsys: pytest.CaptureFixture[str]) -> None:
    """Without --json: the metrics table on stdout, nothing on stderr."""
    assert analyze.main([str(fig8.bag)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    for text in ("tracking error", "F_int/S_d", "stiffness", "voltages", "observer error",
                 "disturbance observer", "FP hysteresis", "joint_states"):  # fmt: skip
        assert text in out
    assert "+0.0" in out or "-0.0" in out  # steady-state errors in %, well below 1 %


# --- fig5-type bag: hysteresis loops -----------------------------------------------------------


def _write_fp_bag(path: Path) -> list[Any]:
    """The fig5 curves one after the other, as an imposed-motion experiment records them:
    measured delta, load-cell force, voltage command; written in bulk (write_periods: the
    bytes of writing each message: test/bag/test_bag_bulk.py)."""
    curves = run_force_position(load_scenario("fig5"))
    offset, parts = 0.0, []
    for curve in curves:
        t = curve.t + offset
        v = np.ones_like(t)
        parts.append((t, curve.delta, curve.force, curve.v1 * v, curve.v2 * v))
        offset = t[-1] + (curve.t[1] - curve.t[0])
    t, delta, force, v1, v2 = map(np.concatenate, zip(*parts, strict=True))
    columns = {"delta_measured": delta, "force_measured": force, "V1_command": v1,
               "V2_command": v2}  # fmt: skip
    with ContractBagWriter(path) as bag:
        bag.write_periods(t, columns, ("joint_states", "load_cell", "voltage_command"))
    return curves


def test_fp_loop_areas_agree_with_fig5(tmp_path: Path) -> None:
    """Loop areas of the bag's last cycles equal the fig5 figures' (curve_metrics) for each
    frequency and voltage set; the Fig 5 style plot is written."""
    bag = tmp_path / "fp_bag"
    curves = _write_fp_bag(bag)
    result = run_analyze(bag, "--json", "--out", tmp_path / "out", "--no-csv")
    assert result.returncode == 0, result.stderr
    loops = json.loads(result.stdout)["hysteresis"]
    assert len(loops) == len(curves)
    fast = max(curve_metrics(curve).loop_area for curve in curves)
    for loop, curve in zip(loops, curves, strict=True):
        expected = curve_metrics(curve)
        assert (loop["V1"], loop["V2"]) == (curve.v1, curve.v2)
        assert loop["frequency_hz"] == pytest.approx(curve.frequency_hz, rel=1e-3)
        assert loop["amplitude"] == pytest.approx(curve.amplitude, rel=1e-3)
        assert loop["loop_area"] == pytest.approx(expected.loop_area, rel=1e-3, abs=1e-4 * fast)
    slow = [loop["loop_area"] for loop in loops if loop["frequency_hz"] < 0.01]
    assert all(-1e-3 < area < 0.0 for area in slow)  # c2 < 0: tiny negative (MODEL.md §7)
    assert (tmp_path / "out" / "fp_bag_fp.png").read_bytes()[:8] == PNG_MAGIC


def test_crossings_and_loop_area_of_an_ellipse() -> None:
    """F = k delta + c delta': the loop area of a sine is pi c w A^2 whatever the phase the
    record starts at; noise within the band does not add crossings."""
    rng = np.random.default_rng(1)
    a, k, damping, f = 0.01, 100.0, 2.0, 0.5
    t = np.arange(0.0, 10.0, 1e-3) + 0.37
    delta = a * np.sin(2 * np.pi * f * t) + 1e-5 * rng.standard_normal(len(t))
    force = k * delta + damping * a * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    ups = cycles.upward_crossings(delta)
    assert len(ups) == 5 and np.allclose(np.diff(t[ups]), 1 / f, atol=2e-3)
    area = cycles.closed_area(delta[ups[0] : ups[1] + 1], force[ups[0] : ups[1] + 1])
    assert area == pytest.approx(np.pi * damping * 2 * np.pi * f * a**2, rel=1e-2)


# --- decoding, namespaces, diagnostics ---------------------------------------------------------


def _write(path: Path, messages: Sequence[tuple[str, str, float, Any]]) -> None:
    """A bag of (topic, type, log time [s], message), MCAP."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                qos = rosbags_qos(c.STATE_QOS)
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[qos]
                )
            writer.write(conns[topic], round(t * 1e9), TYPESTORE.serialize_cdr(msg, msgtype))


def _state(t: float, delta: float, fault: float = 0.0, ns: str = "/deva") -> tuple:
    values = [delta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, fault]
    msg = c.named_vector(KIT, t, c.PLANT_STATE_NAMES, values)
    return (f"{ns}/plant_state", "sensor_msgs/msg/JointState", t, msg)


def _slow_decode(path: Path) -> dict[str, list[tuple[float, ...]]]:
    """Every contract message deserialised one by one (the reference decoding)."""
    from rosbags.highlevel import AnyReader

    rows: dict[str, list[tuple[float, ...]]] = {}
    with AnyReader([path]) as bag:
        for conn, log_ns, raw in bag.messages():
            name = conn.topic.rsplit("/", 1)[1]
            if conn.topic.startswith("/deva/") and name in reader.NAMES:
                msg = bag.deserialize(raw, conn.msgtype)
                row = (c.message_time(msg, log_ns), *c.message_values(name, msg))
                rows.setdefault(name, []).append(row)
    return rows


def test_vectorised_decoding_equals_deserialising(tmp_path: Path, sim_bag: Path) -> None:
    """Blocks decoded with numpy equal messages deserialised one by one, also for messages
    whose layout differs (frame ids, name order, missing or extra entries, no points); and
    for a sim bag (3 s of fig8: every topic, 4 MB in 1 MiB chunks, one batch of them)."""
    messages = []
    for k in range(300):
        t = 0.001 * k
        js = c.joint_states(KIT, t, 1e-3 * k)
        if k % 7 == 0:
            js.header.frame_id = "encoder" * (k % 3)
        if k % 11 == 0:
            js.name, js.position = ["other", c.JOINT_NAME], np.array([9.0, 2e-3 * k])
        names, values = list(c.PLANT_STATE_NAMES), [float(k + i) for i in range(12)]
        if k % 5 == 0:
            names, values = names[::-1], values[::-1]
        if k % 13 == 0:
            names, values = names[:-3], values[:-3]
        ref = c.reference(KIT, t, 1e-3, 0.0, 0.0) if k % 17 else c.reference(KIT, t, 0, 0, 0)
        if k % 17 == 0:
            ref.points = []
        messages += [
            ("/deva/joint_states", "sensor_msgs/msg/JointState", t, js),
            ("/deva/plant_state", "sensor_msgs/msg/JointState", t,
             c.named_vector(KIT, t, names, values)),
            ("/deva/reference", "trajectory_msgs/msg/JointTrajectory", t, ref),
            ("/deva/impedance", "std_msgs/msg/Float64MultiArray", t,
             c.float_array(KIT, [50.0, 10.0][: k % 3])),
        ]  # fmt: skip
    _write(tmp_path / "mixed", messages)
    for path in (tmp_path / "mixed", sim_bag):
        fast = reader.read_topics(path)
        for topic, rows in _slow_decode(path).items():
            table = np.array(rows)
            names = ("t", *reader.NAMES[topic])
            for j, name in enumerate(names):
                np.testing.assert_array_equal(fast[topic][name], table[:, j], err_msg=name)


def test_namespace_choice(tmp_path: Path) -> None:
    """Two namespaces: /deva by default, the other on request; one namespace: that one."""
    two = tmp_path / "two"
    _write(two, [_state(0.001 * k, 0.001, ns=ns) for k in range(50) for ns in ("/deva", "/b")])
    assert reader.read_bag(two).namespace == "/deva"
    data = reader.read_bag(two, "b")
    assert data.namespace == "/b" and data.namespaces == ["/b", "/deva"]
    one = tmp_path / "one"
    _write(one, [_state(0.001 * k, 0.002, ns="/arm/deva") for k in range(50)])
    data = reader.read_bag(one)
    assert data.namespace == "/arm/deva"
    assert np.all(data.topics["plant_state"]["plant_delta"] == 0.002)
    with pytest.raises(reader.BagContentError, match="no topics under /nope"):
        reader.read_bag(one, "/nope")


def _diagnostics(t: float, statuses: list[tuple[int, str, str]]) -> tuple:
    status = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"]
    msg = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticArray"](
        header=c.named_vector(KIT, t, (), ()).header,
        status=[status(level=lv, name=n, message=m, hardware_id="/deva", values=[])
                for lv, n, m in statuses],
    )  # fmt: skip
    return ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", t, msg)


def test_faults_watchdog_events_and_gaps(tmp_path: Path) -> None:
    """A supply trip in plant_state, watchdog, breakdown and refused-setpoint statuses in
    /diagnostics, and 5 lost joint_states messages are all reported, with their times."""
    messages = []
    for k in range(2000):
        t = 0.001 * k
        messages.append(_state(t, 0.0, fault=1.0 if 1200 <= k < 1500 else 0.0))
        if not 700 <= k < 705:
            messages.append(("/deva/joint_states", "sensor_msgs/msg/JointState", t,
                             c.joint_states(KIT, t, 0.0)))  # fmt: skip
    ok, supply = (0, "/deva/plant: supply1", "ok"), "/deva/plant: supply1"
    refused = (1, "/deva/controller: setpoints", "setpoint messages refused; last: impedance: "
               "need [S_d, b], got [50.0]")  # fmt: skip
    for t, status in ((0.0, ok), (0.5, (1, supply, "watchdog: no fresh command")),
                      (0.6, (1, supply, "watchdog: no fresh command")), (0.9, ok),
                      (1.2, (2, supply, "breakdown: field 160 MV/m > 150 MV/m")),
                      (1.5, refused), (1.6, refused)):  # fmt: skip
        messages.append(_diagnostics(t, [status]))
    messages.sort(key=lambda m: m[2])
    _write(tmp_path / "events", messages)
    result = run_analyze(tmp_path / "events", "--json")
    assert result.returncode == 0, result.stderr
    m = json.loads(result.stdout)
    assert m["faults"]["onsets"] == 1
    assert m["faults"]["first_onset"] == pytest.approx(1.2, abs=1e-9)
    assert m["faults"]["faulted_fraction"] == pytest.approx(300 / 2000)
    diag = m["diagnostics"]
    assert diag["by_kind"] == {"watchdog": 1, "breakdown": 1, "refused": 1}  # repeats: not events
    assert [e["t"] for e in diag["listed"]] == pytest.approx([0.5, 1.2, 1.5])
    assert [e["level"] for e in diag["listed"]] == ["WARN", "ERROR", "WARN"]
    js = m["topics"]["joint_states"]
    assert (js["messages"], js["gaps"], js["missing_estimate"]) == (1995, 1, 5)
    assert js["max_interval"] == pytest.approx(0.006)
    assert js["max_interval_at"] == pytest.approx(0.699)
    loss = m["losses"]["joint_states"]
    assert (loss["missing"], loss["expected"]) == (5, 2000)
    assert m["losses"]["plant_state"]["missing"] == 0
    assert m["tracking"] is None and m["steady_state"] is None


# --- errors --------------------------------------------------------------------------------------


def _fails(path: Path, status: int, *words: str, args: Sequence[str] = ()) -> None:
    """analyze exits with ``status``, one line on stderr naming the path and ``words``."""
    result = run_analyze(path, *args)
    assert result.returncode == status, result.stdout + result.stderr
    err = result.stderr
    assert err.count("\n") == 1 and err.startswith("analyze: error: "), err
    assert "Traceback" not in err and str(path) in err
    for word in words:
        assert word in err, err
    assert result.stdout == ""


def _copy(fig8: Run, folder: Path, change: Callable[[Path], None]) -> Path:
    bag = folder / "bag"
    shutil.copytree(fig8.bag, bag)
    change(bag)
    return bag


def test_missing_path(tmp_path: Path) -> None:
    """The one test of analyze as a fresh process (``python -m deva_ros.cli.analyze``): the
    entry point, its exit status and its one line on stderr; the others call main()."""
    path = tmp_path / "nope"
    result = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.analyze", str(path)],
        capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    err = result.stderr
    assert err.count("\n") == 1 and err.startswith("analyze: error: "), err
    assert "Traceback" not in err and str(path) in err
    assert "no such file or directory" in err, err
    assert result.stdout == ""
    _fails(path, 2, "no such file or directory")  # (the same in this process)


def test_corrupt_bag(tmp_path: Path, fig8: Run) -> None:
    """Garbage where the MCAP was (metadata intact), a garbage .mcap file, garbage files."""

    def garble(bag: Path) -> None:
        (mcap,) = bag.glob("*.mcap")
        mcap.write_bytes(os.urandom(mcap.stat().st_size))

    _fails(_copy(fig8, tmp_path, garble), 1, "not an MCAP file", "corrupt")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    _fails(junk, 1, "not an MCAP file")
    other = tmp_path / "junk.bag"
    other.write_bytes(os.urandom(4096))
    _fails(other, 1, "cannot read the bag")


def test_corrupt_chunk_in_the_middle(tmp_path: Path, fig8: Run) -> None:
    """Garbage inside the data (ends intact): a chunk fails its checks while reading."""

    def garble(bag: Path) -> None:
        (mcap,) = bag.glob("*.mcap")
        data = bytearray(mcap.read_bytes())
        middle = len(data) // 2
        data[middle : middle + 4096] = os.urandom(4096)
        mcap.write_bytes(bytes(data))

    _fails(_copy(fig8, tmp_path, garble), 1)


def test_truncated_bag_suggests_repair(tmp_path: Path, fig8: Run) -> None:
    """A recorder killed with kill -9: the MCAP cut short, no metadata.yaml; also cut short
    with metadata.yaml left: both name `repair BAG`."""

    def cut(bag: Path) -> None:
        (mcap,) = bag.glob("*.mcap")
        data = mcap.read_bytes()
        mcap.write_bytes(data[: len(data) // 2])

    def cut_and_drop_metadata(bag: Path) -> None:
        cut(bag)
        (bag / "metadata.yaml").unlink()

    killed = _copy(fig8, tmp_path / "a", cut_and_drop_metadata)
    _fails(killed, 1, "metadata.yaml", f"repair {killed}")
    cut_only = _copy(fig8, tmp_path / "b", cut)
    _fails(cut_only, 1, "truncated", f"repair {cut_only}")
    empty = tmp_path / "empty"
    empty.mkdir()
    _fails(empty, 2, "not a rosbag2 bag")


def test_bag_without_the_needed_topics(tmp_path: Path) -> None:
    """No contract topic at all; contract topics but nothing to align to; a namespace the
    bag lacks."""
    chatter = tmp_path / "chatter"
    text = TYPESTORE.types["std_msgs/msg/String"](data="hi")
    _write(chatter, [("/chatter", "std_msgs/msg/String", 0.001 * k, text) for k in range(5)])
    _fails(chatter, 2, "no deva_ros topics")
    setpoints = tmp_path / "setpoints"
    imp = c.impedance(KIT, 50.0, 10.0)
    _write(setpoints, [("/deva/impedance", "std_msgs/msg/Float64MultiArray", 0.0, imp)])
    _fails(setpoints, 2, "joint_states", "nothing to align to")
    _fails(setpoints, 2, "no topics under /other", args=["--namespace", "/other"])


def test_sqlite3_bag_and_a_bare_mcap_file(tmp_path: Path, fig8: Run) -> None:
    """The same messages read alike from sqlite3 and MCAP; an .mcap file path also works."""
    delta = 1e-4 * np.arange(200)
    for storage in ("sqlite3", "mcap"):
        with ContractBagWriter(tmp_path / storage, storage=storage) as bag:
            for k, d in enumerate(delta.tolist()):
                bag.write("joint_states", 0.001 * k, c.joint_states(KIT, 0.001 * k, d))
    for storage in ("sqlite3", "mcap"):
        series = reader.read_bag(tmp_path / storage).topics["joint_states"]
        np.testing.assert_array_equal(series["delta_measured"], delta)
        np.testing.assert_allclose(series["t"], 0.001 * np.arange(200), rtol=0, atol=1e-12)
    (mcap,) = fig8.bag.glob("*.mcap")
    whole = reader.read_bag(fig8.bag).topics
    alone = reader.read_bag(mcap).topics
    assert set(alone) == set(whole)
    np.testing.assert_array_equal(alone["plant_state"]["plant_delta"], fig8.sim["plant_delta"])


def test_csv_every(fig8: Run, tmp_path: Path) -> None:
    """--csv-every N keeps rows 0, N, 2N, ... of the aligned series."""
    assert analyze.main([str(fig8.bag), "--out", str(tmp_path), "--csv-every", "10",
                         "--no-plots", "--json"]) == 0  # fmt: skip
    table = _read_csv(tmp_path / f"{fig8.bag.name}.csv")
    np.testing.assert_array_equal(table["plant_delta"], fig8.sim["plant_delta"][::10])
    assert not (tmp_path / f"{fig8.bag.name}.png").exists()


def test_column_store_grows_past_the_announced_count() -> None:
    """Rows beyond the count a bag's index announced are kept, in order."""
    store = reader.ColumnStore(2, expected=3)
    for start in (0, 2, 7):
        t = np.arange(start, start + 5, dtype=float)
        store.append(t, np.column_stack((t, -t)), t.astype(np.int64))
    t, logs, (a, b) = store.arrays()
    expected = np.concatenate([np.arange(s, s + 5) for s in (0, 2, 7)]).astype(float)
    np.testing.assert_array_equal(t, expected)
    np.testing.assert_array_equal(a, expected)
    np.testing.assert_array_equal(b, -expected)
    np.testing.assert_array_equal(logs, expected.astype(np.int64))
