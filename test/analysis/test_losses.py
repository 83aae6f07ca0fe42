"""End-to-end loss accounting of a recorded run (deva_ros.analysis.losses): each topic's
messages published (the nodes' last traffic status) against the bag and the recorder's counts
(metadata custom_data), in the report bringup prints and in analyze's table and JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from analysis_helpers import Completed, call
from rosbags.rosbag2 import StoragePlugin, Writer

from deva_ros import contract as c
from deva_ros.analysis.losses import RECORDER_REPORT, build_report, loss_report
from deva_ros.bag.writer import TYPESTORE, rosbags_qos
from deva_ros.cli import analyze, sim

KIT = c.RosbagsKit(TYPESTORE)


def _analyze(*args: str | Path) -> Completed:
    """``analyze ARGS`` in this process; it must succeed (as check=True did)."""
    result = call(analyze.main, *args)
    assert result.returncode == 0, result.stderr
    return result


def _status(name: str, values: dict[str, object]) -> Any:
    kv = TYPESTORE.types["diagnostic_msgs/msg/KeyValue"]
    return TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name=f"/deva/{name}", message="ok", hardware_id="/deva",
        values=[kv(key=k, value=str(v)) for k, v in values.items()],
    )  # fmt: skip


def write_run(
    path: Path,
    *,
    lost_in_bag: int,
    recorder: dict[str, Any] | None,
    controller: dict[str, object] | None = None,
    final: bool = True,
) -> None:
    """100 periods of plant_state and voltage_command, controller_state without its last
    ``lost_in_bag``; the nodes' final traffic statuses; the recorder's report."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
        conns: dict[str, Any] = {}

        def put(topic: str, msgtype: str, t: float, msg: Any) -> None:
            if topic not in conns:
                qos = rosbags_qos(c.STATE_QOS)
                conns[topic] = bag.add_connection(topic, msgtype, typestore=TYPESTORE,
                                                  offered_qos_profiles=[qos])  # fmt: skip
            bag.write(conns[topic], round(t * 1e9), TYPESTORE.serialize_cdr(msg, msgtype))

        names = c.PLANT_STATE_NAMES
        for k in range(100):
            t = 1e-3 * k
            put("/deva/plant_state", "sensor_msgs/msg/JointState", t,
                c.named_vector(KIT, t, names, [0.0] * len(names)))  # fmt: skip
            put("/deva/voltage_command", "std_msgs/msg/Float64MultiArray", t,
                c.voltage_command(KIT, 1.0, 2.0))  # fmt: skip
            if k < 100 - lost_in_bag:
                put("/deva/controller_state", "sensor_msgs/msg/JointState", t,
                    c.named_vector(KIT, t, c.CONTROLLER_STATE_NAMES,
                                   [0.0] * len(c.CONTROLLER_STATE_NAMES)))  # fmt: skip
        end = {"final": "true"} if final else {}
        array = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticArray"](
            header=c.named_vector(KIT, 0.1, (), ()).header,
            status=[
                _status("plant: traffic", {"kind": "traffic", "periods_published": 100,
                        "periods_missed": 0, "periods_without_command": 1,
                        "published plant_state": 100, "published joint_states": 100,
                        "published load_cell": 100, **end}),
                _status("controller: traffic", {"kind": "traffic", "published voltage_command":
                        100, "published controller_state": 100, **end, **(controller or {})}),
            ],
        )  # fmt: skip
        put(c.DIAGNOSTICS_TOPIC, c.DIAGNOSTICS_TYPE, 0.1, array)
        if recorder is not None:
            bag.set_custom_data(RECORDER_REPORT, json.dumps(recorder))


def test_counts_set_against_the_bag(tmp_path: Path) -> None:
    """Complete topics have no finding; a topic published but absent from the bag has."""
    write_run(tmp_path / "bag", lost_in_bag=0, recorder={"topics": {}})
    report = loss_report(tmp_path / "bag")
    by = {x.topic: x for x in report.topics}
    assert (by["plant_state"].published, by["plant_state"].recorded) == (100, 100)
    assert by["joint_states"].missing == 100  # published, not recorded (the bag lacks them)
    assert report.periods == {"published": 100, "missed": 0, "without_command": 1}
    topics_named = {f.split(" ", 1)[0] for f in report.findings}
    assert topics_named == {"joint_states", "load_cell"}, report.findings


def test_inputs_lost_and_reports_that_are_not_the_last_are_findings(tmp_path: Path) -> None:
    write_run(tmp_path / "bag", lost_in_bag=0, recorder={"topics": {}},
              controller={"joint_states lost": 7}, final=False)  # fmt: skip
    findings = loss_report(tmp_path / "bag").findings
    assert "the controller did not receive 7 joint_states messages (lost on the way or " \
        "overwritten in its queue: it was held off a core)" in findings  # fmt: skip
    assert any(f.startswith("controller, plant: the last counts in the bag are not the exit "
                            "report") for f in findings), findings  # fmt: skip


def test_missing_messages_are_findings_with_the_recorders_reason(tmp_path: Path) -> None:
    recorder = {"topics": {"/deva/controller_state": {"received": 97, "lost": 3, "late": 0,
                                                      "dropped": 0, "refused": 0}}}  # fmt: skip
    write_run(tmp_path / "bag", lost_in_bag=3, recorder=recorder)
    report = loss_report(tmp_path / "bag")
    state = next(x for x in report.topics if x.topic == "controller_state")
    assert (state.published, state.recorded, state.missing, state.lost) == (100, 97, 3, 3)
    found = [f for f in report.findings if f.startswith("controller_state")]
    assert found == ["controller_state (reliable): 3 of 100 published messages not in the bag "
                     "(3 lost before the recorder)"]  # fmt: skip
    analyzed = _analyze(tmp_path / "bag", "--json")
    recording = json.loads(analyzed.stdout)["recording"]
    assert recording["topics"]["controller_state"]["missing"] == 3
    assert recording["findings"] == report.findings
    table = _analyze(tmp_path / "bag").stdout
    assert "LOSSES (in the bag / published" in table and "controller_state 97/100" in table
    assert f"WARNING: {found[0]}" in table


def test_a_bag_without_counts_has_no_recording_section(tmp_path: Path) -> None:
    """A sim bag (no node ever ran): nothing to set against, no section, no finding."""
    out = tmp_path / "sim"
    assert sim.main(["--scenario", "fig8", "--out", str(out), "--set", "duration=0.2",
                     "--no-plots", "--no-csv"]) == 0  # fmt: skip
    report = loss_report(out / "fig8_bag")
    assert not report.known and report.findings == []
    analyzed = _analyze(out / "fig8_bag", "--json")
    assert json.loads(analyzed.stdout)["recording"] is None


def test_events_are_classified_by_their_kind_key_before_their_text() -> None:
    from deva_ros.analysis.events import diagnostic_events
    from deva_ros.bag.rows import DiagnosticRow

    rows = [
        DiagnosticRow(
            0.1,
            1,
            "/deva/recorder: bag",
            "3 messages lost; stale publisher",
            "/deva",
            (("kind", "recorder"),),
        ),
        DiagnosticRow(
            0.2,
            1,
            "/deva/plant: supply1",
            "watchdog: no fresh command",
            "/deva",
            (("kind", "supply"),),
        ),
        DiagnosticRow(
            0.3, 2, "/deva/plant: supply2", "field 160 MV/m", "/deva", (("kind", "supply"),)
        ),
        DiagnosticRow(0.4, 1, "/other/node", "input rejected", "/other"),  # no kind: its text
    ]
    events = diagnostic_events(rows, 0.0)
    assert [e.kind for e in events.listed] == ["recorder", "watchdog", "supply", "reject"]


def test_the_reference_nodes_missed_samples_are_a_finding_beyond_one_percent() -> None:
    def report(due: int, missed: int) -> Any:
        topics = ("reference", "impedance", "external_force")
        reference = {f"published {t}": due - missed for t in topics}
        reference |= {"samples_due": due, "samples_missed": missed, "final": "true"}
        recorded = dict.fromkeys(topics, due - missed)
        return build_report(c.NAMESPACE, recorded, {"reference": reference}, {})

    starved = report(60_000, 43_481)  # (make run beside two CPU hogs, 2026-12-18)
    assert starved.samples == {"due": 60_000, "missed": 43_481}
    assert starved.findings == ["overload: the reference missed 43481 of its 60000 samples "
                                "(72.5 %: its timer was held off a core; the controller kept "
                                "the newest setpoint)"]  # fmt: skip
    assert "reference samples: 60000 due, 43481 missed" in starved.table()
    assert starved.to_json()["samples"] == {"due": 60_000, "missed": 43_481}
    assert report(60_000, 600).findings == []  # 1 %: not called out
