"""The offline simulator's files: the rosbag2 (MCAP) bag, the CSV and the PNG (``sim`` CLI).

The bag is read twice, independently: with rosbags' AnyReader and with the ``mcap`` +
``mcap-ros2-support`` readers; both must agree with the CSV, which must agree with the run.
"""

from __future__ import annotations

import csv
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader

from deva_ros import contract
from deva_ros.bag.writer import KIT, ContractBagWriter
from deva_ros.cli import sim
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.closed_loop import ClosedLoopResult, run_closed_loop
from deva_ros.sim.output import write_bag, write_columns_csv

Columns = dict[str, NDArray[np.float64]]
PERIOD_NS = 1_000_000  # 1 kHz control rate
FIG8_PERIODS = 1000  # fig8 with duration = 1 s
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# A scenario whose signals all move within a short run (so value checks are not 0 == 0).
CUSTOM_YAML = """\
kind: closed_loop
description: "test: sine reference, force step, varying impedance"
duration: 0.6
delta_d:
  sine_amplitude: 0.001
  sine_frequency_hz: 2.0
S_d:
  offset: 40.0
  sine_amplitude: 5.0
  sine_frequency_hz: 1.0
b:
  offset: 12.0
external_force:
  step_times: [0.2]
  step_values: [0.04]
"""
CUSTOM_PERIODS = 600


class Output(NamedTuple):
    """One ``sim`` invocation: its exit status, folder, name and run."""

    rc: int
    out: Path
    name: str
    scenario: ClosedLoopScenario


def _read_csv(path: Path) -> Columns:
    """The CSV as named float columns."""
    with path.open(newline="", encoding="utf-8") as stream:
        rows = list(csv.reader(stream))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


def _scenario(source: str, overrides: dict[str, Any]) -> ClosedLoopScenario:
    """The closed-loop scenario the CLI ran (for its profiles and period)."""
    scenario = load_scenario(source, overrides)
    assert isinstance(scenario, ClosedLoopScenario)
    return scenario


@pytest.fixture(scope="module")
def fig8_out(tmp_path_factory: pytest.TempPathFactory) -> Output:
    """``sim --scenario fig8 --out DIR --set duration=1`` (fig8's first event is at 5 s:
    1 s holds the supplies' start-up, as 2 s did)."""
    out = tmp_path_factory.mktemp("fig8") / "out"
    rc = sim.main(["--scenario", "fig8", "--out", str(out), "--set", "duration=1"])
    return Output(rc, out, "fig8", _scenario("fig8", {"duration": 1.0}))


@pytest.fixture(scope="module")
def custom_out(tmp_path_factory: pytest.TempPathFactory) -> Output:
    """``sim --scenario PATH.yaml`` for a scenario file outside config/ (with a --set)."""
    folder = tmp_path_factory.mktemp("custom")
    path = folder / "wobble.yaml"
    path.write_text(CUSTOM_YAML, encoding="utf-8")
    out = folder / "out"
    rc = sim.main(["--scenario", str(path), "--out", str(out), "--set", "b.offset=15"])
    return Output(rc, out, "wobble", _scenario(str(path), {"b.offset": 15}))


@pytest.fixture(scope="module", params=["fig8", "custom"])
def output(request: pytest.FixtureRequest) -> Output:
    """Each run in turn: the shipped fig8 and the custom scenario file."""
    fixture = "fig8_out" if request.param == "fig8" else "custom_out"
    result: Output = request.getfixturevalue(fixture)
    assert result.rc == 0
    return result


def _periods(o: Output) -> int:
    """Number of simulated control periods."""
    return round(o.scenario.duration / o.scenario.controller.period)


# --- files ---------------------------------------------------------------------------------


def test_fig8_writes_bag_csv_and_png(fig8_out: Output) -> None:
    """Exit 0; DIR/fig8_bag (MCAP + metadata.yaml), DIR/fig8.csv, DIR/fig8.png (a real PNG)."""
    assert fig8_out.rc == 0
    bag = fig8_out.out / "fig8_bag"
    assert sorted(p.name for p in bag.iterdir()) == ["fig8_bag_0.mcap", "metadata.yaml"]
    with (bag / "fig8_bag_0.mcap").open("rb") as stream:
        assert stream.read(8) == b"\x89MCAP0\r\n"
    assert (fig8_out.out / "fig8.csv").stat().st_size > 0
    png = (fig8_out.out / "fig8.png").read_bytes()
    assert png[:8] == PNG_MAGIC
    assert png[12:16] == b"IHDR"
    width, height = struct.unpack(">II", png[16:24])
    assert width >= 300 and height >= 200
    assert png[-8:-4] == b"IEND"


def test_scenario_path_outputs_are_named_after_the_file(custom_out: Output) -> None:
    """A YAML path works; files take the file's stem; the --set reached the run."""
    assert custom_out.rc == 0
    assert (custom_out.out / "wobble_bag" / "metadata.yaml").is_file()
    assert (custom_out.out / "wobble.png").read_bytes()[:8] == PNG_MAGIC
    c = _read_csv(custom_out.out / "wobble.csv")
    assert len(c["t"]) == CUSTOM_PERIODS
    assert np.all(c["b_command"] == 15.0)  # --set b.offset=15 over the file's 12
    np.testing.assert_allclose(
        c["S_d_command"], 40.0 + 5.0 * np.sin(2.0 * np.pi * c["t"]), rtol=0, atol=1e-12
    )
    assert np.ptp(c["delta_d"]) > 1.9e-3 and np.ptp(c["plant_F_int"]) > 0.03


def test_csv_has_one_row_per_period_and_the_run_columns(fig8_out: Output) -> None:
    """Rows: one per control period at t = k T; values: exactly the simulated columns."""
    c = _read_csv(fig8_out.out / "fig8.csv")
    for name in ("t", "delta_d", "plant_delta", "controller_S_c"):
        assert name in c
    assert len(c["t"]) == FIG8_PERIODS
    np.testing.assert_allclose(c["t"], np.arange(FIG8_PERIODS) * 1e-3, rtol=0, atol=1e-12)
    run = run_closed_loop(fig8_out.scenario).columns
    assert list(c) == list(run)
    for name, values in run.items():
        np.testing.assert_array_equal(c[name], values, err_msg=name)
    assert np.ptp(c["plant_V1"]) > 1000.0  # the supply's start-up (0 V to ~4 kV) is in it


# --- the bag -------------------------------------------------------------------------------


def _bag(o: Output) -> Path:
    """The run's bag folder."""
    return o.out / f"{o.name}_bag"


def _expected_topics() -> dict[str, str]:
    """Full topic name -> message type, from the contract."""
    return {contract.full_name(n): t.msgtype for n, t in contract.TOPICS.items()}


def _checks(o: Output, c: Columns) -> dict[str, Callable[[Any, int], None]]:
    """Per contract topic: a check of the k-th decoded message against the CSV row k."""

    def joint_states(msg: Any, k: int) -> None:
        assert list(msg.name) == [contract.JOINT_NAME]
        assert list(msg.position) == [c["delta_measured"][k]]

    def load_cell(msg: Any, k: int) -> None:
        assert msg.wrench.force.z == c["force_measured"][k]
        assert (msg.wrench.force.x, msg.wrench.force.y) == (0.0, 0.0)

    def reference(msg: Any, k: int) -> None:
        assert list(msg.joint_names) == [contract.JOINT_NAME]
        (point,) = msg.points
        assert list(point.positions) == [c["delta_d"][k]]
        assert list(point.velocities) == [c["delta_d_dot"][k]]
        assert list(point.accelerations) == [c["delta_d_ddot"][k]]

    def impedance(msg: Any, k: int) -> None:
        assert list(msg.data) == [c["S_d_command"][k], c["b_command"][k]]

    def voltage_command(msg: Any, k: int) -> None:
        assert list(msg.data) == [c["V1_command"][k], c["V2_command"][k]]

    def named(prefix: str, names: tuple[str, ...]) -> Callable[[Any, int], None]:
        def check(msg: Any, k: int) -> None:
            assert tuple(msg.name) == names
            assert list(msg.position) == [c[f"{prefix}{n}"][k] for n in names]

        return check

    def external_force(msg: Any, k: int) -> None:
        assert msg.wrench.force.z == o.scenario.external_force.sample(c["t"][k])[0]

    return {
        "joint_states": joint_states,
        "load_cell": load_cell,
        "reference": reference,
        "impedance": impedance,
        "voltage_command": voltage_command,
        "controller_state": named("controller_", contract.CONTROLLER_STATE_NAMES),
        "plant_state": named("plant_", contract.PLANT_STATE_NAMES),
        "external_force": external_force,
    }


def _stamp_ns(msg: Any) -> int | None:
    """Header stamp [ns] of a stamped message, None for unstamped ones."""
    header = getattr(msg, "header", None)
    return None if header is None else header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _check_stream(
    o: Output, messages: Iterator[tuple[str, str, int, Any]]
) -> dict[str, list[int]]:
    """Check every (topic, type, log time, message); return the log times per topic."""
    c = _read_csv(o.out / f"{o.name}.csv")
    checks = _checks(o, c)
    types = _expected_topics()
    times: dict[str, list[int]] = {topic: [] for topic in types}
    for topic, msgtype, log_ns, msg in messages:
        assert msgtype == types[topic]
        k = len(times[topic])
        assert log_ns == round(c["t"][k] * 1e9)
        stamp = _stamp_ns(msg)
        assert stamp is None or stamp == log_ns, (topic, k, stamp, log_ns)
        name = topic.rsplit("/", 1)[1]
        if name in checks:
            checks[name](msg, k)
        times[topic].append(log_ns)
    return times


def _check_times(o: Output, times: dict[str, list[int]]) -> None:
    """One message per period on every topic, logged at 0, 1 ms, 2 ms, ..."""
    n = _periods(o)
    for topic, stamps in times.items():
        assert len(stamps) == n, topic
        steps = np.diff(np.array(stamps, dtype=np.int64))
        assert np.all(steps == PERIOD_NS), topic
        assert stamps[0] == 0


def test_bag_with_rosbags_anyreader(output: Output) -> None:
    """AnyReader: the contract topics and types, one message per period, values = CSV."""
    with AnyReader([_bag(output)]) as reader:
        found = {conn.topic: conn.msgtype for conn in reader.connections}
        assert found == _expected_topics()
        assert set(found) == {f"/deva/{n}" for n in contract.TOPICS}
        assert reader.message_count == len(found) * _periods(output)

        def messages() -> Iterator[tuple[str, str, int, Any]]:
            for conn, log_ns, raw in reader.messages():
                yield conn.topic, conn.msgtype, log_ns, reader.deserialize(raw, conn.msgtype)

        _check_times(output, _check_stream(output, messages()))


def test_bag_with_mcap_ros2_reader(output: Output) -> None:
    """mcap + mcap-ros2-support, without rosbags: the same topics, counts and values."""
    (path,) = _bag(output).glob("*.mcap")
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[cid].topic: count
            for cid, count in summary.statistics.channel_message_counts.items()
        }
        assert counts == dict.fromkeys(_expected_topics(), _periods(output))

        def messages() -> Iterator[tuple[str, str, int, Any]]:
            for item in reader.iter_decoded_messages():
                assert item.channel.message_encoding == "cdr"
                assert item.message.publish_time == item.message.log_time
                yield (
                    item.channel.topic,
                    item.schema.name,
                    item.message.log_time,
                    item.decoded_message,
                )

        _check_times(output, _check_stream(output, messages()))


def test_metadata_records_counts_and_offered_qos(fig8_out: Output) -> None:
    """metadata.yaml: MCAP storage, per-topic counts, the contract's offered QoS profiles."""
    meta = yaml.safe_load((_bag(fig8_out) / "metadata.yaml").read_text(encoding="utf-8"))
    info = meta["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == len(contract.TOPICS) * FIG8_PERIODS
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(_expected_topics())
    qos_of: dict[str, dict[str, Any]] = {}
    for name, spec in contract.TOPICS.items():
        entry = topics[contract.full_name(name)]
        assert entry["message_count"] == FIG8_PERIODS
        assert entry["topic_metadata"]["type"] == spec.msgtype
        profiles = entry["topic_metadata"]["offered_qos_profiles"]
        if isinstance(profiles, str):  # older metadata versions hold a YAML string
            profiles = yaml.safe_load(profiles)
        (qos,) = profiles
        assert qos["reliability"] == ("reliable" if spec.qos.reliable else "best_effort")
        assert qos["durability"] == ("transient_local" if spec.qos.transient_local else "volatile")
        assert qos["depth"] == spec.qos.depth
        assert qos["history"] == "keep_last"
        qos_of[name] = qos
    assert qos_of["joint_states"]["reliability"] == "best_effort"
    assert qos_of["voltage_command"]["reliability"] == "reliable"
    assert qos_of["reference"]["durability"] == "transient_local"


def _write_bag_per_message(result: ClosedLoopResult, path: Path) -> None:
    """The reference: each period's messages built from its Period and serialised one by one."""
    c, kit = contract, KIT
    with ContractBagWriter(path) as bag:
        for p in result.periods:
            t, r = p.measurement.t, p.reference
            bag.write("joint_states", t, c.joint_states(kit, t, p.measurement.delta))
            bag.write("load_cell", t, c.load_cell(kit, t, p.measurement.force))
            bag.write("reference", t, c.reference(kit, t, r.delta, r.velocity, r.acceleration))
            bag.write("impedance", t, c.impedance(kit, p.impedance.S_d, p.impedance.b))
            bag.write("voltage_command", t, c.voltage_command(kit, *p.command))
            bag.write("controller_state", t, c.controller_state(kit, p.controller))
            bag.write("plant_state", t, c.plant_state(kit, p.plant))
            bag.write("external_force", t, c.load_cell(kit, t, p.external_force))


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "class_path"])
def test_bulk_bag_equals_the_per_message_bag(tmp_path: Path, fused: bool) -> None:
    """The bag sim writes from the run's columns in bulk is byte for byte the bag of building
    every period's messages from its Period objects (the fused and the class path)."""
    scenario = load_scenario(
        "fig8",
        {
            "duration": 1.5,
            "delta_d.step_times": [1.3],
            "external_force.step_times": [0.4, 0.9, 1.2, 45.0],
        },
    )
    assert isinstance(scenario, ClosedLoopScenario)
    result = run_closed_loop(scenario, fused_loop=fused)
    write_bag(result, tmp_path / "bulk" / "bag")
    _write_bag_per_message(result, tmp_path / "single" / "bag")
    for name in ("bag_0.mcap", "metadata.yaml"):
        bulk = (tmp_path / "bulk" / "bag" / name).read_bytes()
        assert bulk == (tmp_path / "single" / "bag" / name).read_bytes(), name


# --- the command line: overrides, refusals ---------------------------------------------------


@pytest.mark.parametrize(
    ("override", "key", "file_text"),
    [
        ("controller.S_d=-1", "controller.S_d", "controller:\n  S_d: -1\n"),
        ("controller.dob_enabled=maybe", "controller.dob_enabled",
         "controller:\n  dob_enabled: maybe\n"),
    ],
)  # fmt: skip
def test_bad_override_exits_2_naming_the_key_like_the_file(
    override: str,
    key: str,
    file_text: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """--set is validated like the file: exit 2, one line naming the key, nothing written."""
    out = tmp_path / "out"
    assert sim.main(["--scenario", "fig8", "--out", str(out), "--set", override]) == 2
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("sim: error: ") and key in err
    assert not out.exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: closed_loop\n" + file_text, encoding="utf-8")
    assert sim.main(["--scenario", str(bad), "--out", str(out)]) == 2
    from_file = capsys.readouterr().err
    assert from_file.split(f"{bad}: ", 1)[1] == err.split("--set ", 1)[1]


def test_unknown_override_key_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An unknown dotted key is refused the same way (exit 2, one line naming it)."""
    assert sim.main(["--scenario", "fig8", "--out", str(tmp_path), "--set", "controller.x=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.x" in err and "unknown key" in err


def test_a_run_shorter_than_one_period_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """duration < T: nothing to run (the fused kernel refuses it too): exit 2, one line,
    nothing written (it was a traceback)."""
    argv = ["--scenario", "fig8", "--out", str(tmp_path), "--set", "duration=0.0004"]
    assert sim.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "shorter than one control period (0.001 s)" in err, err
    assert not (tmp_path / "fig8_bag").exists()


def test_existing_bag_is_not_overwritten(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An existing DIR/fig8_bag: exit 2, a clear message, the folder untouched, no CSV."""
    bag = tmp_path / "fig8_bag"
    bag.mkdir()
    (bag / "keep.txt").write_text("mine", encoding="utf-8")
    argv = ["--scenario", "fig8", "--out", str(tmp_path), "--set", "duration=0.01"]
    assert sim.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bag) in err and "already exists" in err
    assert [p.name for p in bag.iterdir()] == ["keep.txt"]
    assert (bag / "keep.txt").read_text(encoding="utf-8") == "mine"
    assert not (tmp_path / "fig8.csv").exists()


def test_csv_values_read_back_bit_for_bit(tmp_path: Path) -> None:
    """The CSV holds the shortest decimal of every value: read back, the floats are the very
    bits written, NaN and infinities included (as nan, inf, -inf)."""
    rng = np.random.default_rng(5)
    values = rng.standard_normal((3000, 4)) * 10.0 ** rng.integers(-300, 300, (3000, 4))
    values[:9, 0] = [np.nan, np.inf, -np.inf, -0.0, 5e-324, 1e-5, 1e16, 0.1, 123456789.0]
    columns = {name: values[:, j] for j, name in enumerate(("a", "b", "c", "d"))}
    write_columns_csv(columns, tmp_path / "x.csv")
    back = _read_csv(tmp_path / "x.csv")
    assert list(back) == list(columns)
    for name, written in columns.items():
        np.testing.assert_array_equal(back[name].view(np.uint64), written.view(np.uint64))
    text = (tmp_path / "x.csv").read_text(encoding="utf-8").splitlines()
    assert text[1].split(",")[0] == "nan" and text[2].split(",")[0] == "inf"
    assert text[3].split(",")[0] == "-inf"


def test_bag_only(tmp_path: Path, fig8_out: Output) -> None:
    """--no-csv --no-plots: the bag alone, the same bytes as with every output (the run of
    fig8_out)."""
    argv = ["--scenario", "fig8", "--set", "duration=1", "--out", str(tmp_path / "bag")]
    assert sim.main([*argv, "--no-csv", "--no-plots"]) == 0
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == ["fig8_bag"]
    assert sorted(p.name for p in fig8_out.out.iterdir()) == ["fig8.csv", "fig8.png", "fig8_bag"]
    for name in ("fig8_bag_0.mcap", "metadata.yaml"):
        only = (tmp_path / "bag" / "fig8_bag" / name).read_bytes()
        assert only == (fig8_out.out / "fig8_bag" / name).read_bytes()
