"""The recorder node over real DDS: every contract topic at 1 kHz without loss, clean close on
SIGINT / SIGTERM, a kill -9 bounded by the flush period (after ``repair``), no overwrite."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.repair import repair
from deva_ros.bag.writer import TYPESTORE

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from ros_flood import first_value  # noqa: E402
from ros_harness import REPO, Ros  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from deva_ros.nodes.common import to_qos  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]
FLOOD = [sys.executable, str(REPO / "test" / "ros_flood.py")]
RECORDER = [sys.executable, "-m", "deva_ros.nodes.recorder_node"]


def start_recorder(ros: Ros, bag: Path, *params: str) -> subprocess.Popen:
    cmd = [*RECORDER, "-o", str(bag), "--ros-args", "-p", "diagnostics:=false"]
    for p in params:
        cmd += ["-p", p]
    return ros.start("recorder", cmd)


def run_flood(ros: Ros, rate: float, duration: float) -> dict[str, int]:
    proc = ros.start("flood", [*FLOOD, "--rate", str(rate), "--duration", str(duration)])
    ros.spin_until(lambda: proc.poll() is not None, duration + 90, "the flood to finish",
                   lambda: ros.log_tail("recorder") + ros.log_tail("flood"))  # fmt: skip
    ros.watched.discard("flood")
    out = (ros.logs / "flood.out").read_text().strip().splitlines()
    result = json.loads(out[-1]) if out else {}
    assert "published" in result, f"flood failed: {result}{ros.log_tail('flood')}"
    return result["published"]


def assert_recorded(bag: Path, published: dict[str, int]) -> None:
    """Every reliable topic complete and in order; a best-effort one (sensor data) in order,
    and what is missing is what the recorder counted as lost or late (metadata custom_data)."""
    seqs, report = sequences(bag), recorder_report(bag)
    for topic, n in published.items():
        got = seqs.get(topic, [])
        if c.TOPICS[topic].qos.reliable:
            assert got == [float(k) for k in range(n)], f"{topic}: {len(got)} of {n} recorded"
            continue
        assert got == sorted(set(got)), f"{topic}: out of order or repeated"
        counted = report[c.full_name(topic)]
        assert len(got) + counted["lost"] + counted["late"] == n, (topic, len(got), counted)


def recorder_report(bag: Path) -> dict[str, dict[str, int]]:
    """The recorder's per-topic counts (full name -> lost, late, ...) in the bag's metadata."""
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return json.loads(info["custom_data"]["deva_ros.recorder"])["topics"]


def sequences(bag: Path) -> dict[str, list[float]]:
    """The k of every message per contract topic (relative name), in bag order."""
    seqs: dict[str, list[float]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn, _, raw in reader.messages():
            name = conn.topic.rsplit("/", 1)[-1]
            seqs.setdefault(name, []).append(
                first_value(name, reader.deserialize(raw, conn.msgtype))
            )
    return seqs


def stop(ros: Ros, sig: int) -> tuple[int, str]:
    proc = ros.procs["recorder"]
    ros.watched.discard("recorder")
    proc.send_signal(sig)
    code = proc.wait(timeout=60)
    return code, (ros.logs / "recorder.err").read_text()


def test_all_topics_at_1khz_lose_nothing_reliable_and_count_the_rest(
    ros: Ros, tmp_path: Path
) -> None:
    """Every reliable topic complete and in order; a best-effort topic (sensor data) may lose
    messages on a busy machine, but each one is counted: what is in the bag plus what the
    recorder counted as lost is what was published (metadata custom_data)."""
    bag = tmp_path / "flood_bag"
    start_recorder(ros, bag)
    published = run_flood(ros, rate=1000.0, duration=10.0)
    code, err = stop(ros, signal.SIGINT)
    assert code == 0, err
    assert "0 dropped" in err, err
    seqs = sequences(bag)
    assert set(seqs) == set(c.TOPICS)
    assert set(published.values()) == {10000}
    assert_recorded(bag, published)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # the same bag through the independent mcap reader, and the recorded QoS
    total = 0
    for path in bag.glob("*.mcap"):
        with path.open("rb") as stream:
            total += sum(1 for _ in make_reader(stream).iter_messages())
    assert total == sum(len(x) for x in seqs.values())
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
           for t in info["topics_with_message_count"]}  # fmt: skip
    assert qos["/deva/joint_states"]["reliability"] == "best_effort"
    assert qos["/deva/reference"]["durability"] == "transient_local"
    assert qos["/deva/plant_state"]["reliability"] == "reliable"


def test_reliable_contract_topics_are_subscribed_before_any_publisher(
    ros: Ros, tmp_path: Path
) -> None:
    """The state, command and setpoint topics are subscribed at start-up with the contract QoS
    (recorded as the offered QoS), before any publisher exists; a burst sent just before Ctrl-C
    is in the bag (the recorder takes what DDS holds first); a publisher that the contract QoS
    cannot match is reported."""
    bag = tmp_path / "eager_bag"
    start_recorder(ros, bag)
    eager = {c.full_name(t.name) for t in c.TOPICS.values() if t.qos.reliable}
    ros.spin_until(lambda: all("recorder" in ros.subscribers(t) for t in eager), 60,
                   "the recorder's subscriptions", lambda: ros.log_tail("recorder"))  # fmt: skip
    ros.spin_for(0.5)  # several discovery periods: the sensor topics have no publisher
    sensor = [c.full_name(t) for t in ("joint_states", "load_cell")]
    assert all("recorder" not in ros.subscribers(t) for t in sensor), "on discovery only"
    pub = ros.node.create_publisher(JointState, "plant_state", to_qos(c.STATE_QOS))
    ros.wait_matched(pub, "the recorder")
    volatile = ros.node.create_publisher(JointTrajectory, "reference", 10)  # setpoints: latched
    ros.spin_until(lambda: "incompatible" in ros.log_tail("recorder"), 10,
                   "the recorder's warning about the volatile reference publisher")  # fmt: skip
    ros.node.destroy_publisher(volatile)
    for k in range(200):  # at once, then Ctrl-C
        pub.publish(JointState(position=[float(k)]))
    code, err = stop(ros, signal.SIGINT)
    assert code == 0, err
    assert sequences(bag) == {"plant_state": [float(k) for k in range(200)]}
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (topic,) = info["topics_with_message_count"]  # topics without a message are not in the bag
    qos = topic["topic_metadata"]["offered_qos_profiles"][0]
    assert (qos["reliability"], qos["durability"], qos["depth"]) == (
        "reliable", "volatile", c.STATE_QOS.depth
    )  # fmt: skip


def test_log_times_follow_the_sim_clock(ros: Ros, tmp_path: Path) -> None:
    """The bag's log times follow the node clock: /clock's with ``use_sim_time`` set at
    start-up, the system clock after a run-time switch off, /clock's again after a switch on."""
    bag = tmp_path / "sim_time_bag"
    start_recorder(ros, bag, "use_sim_time:=true")
    clock = ros.node.create_publisher(Clock, "/clock", 10)
    pub = ros.node.create_publisher(JointState, "plant_state", to_qos(c.STATE_QOS))
    ros.wait_matched(pub, "the recorder")
    ros.wait_matched(clock, "the recorder's clock")
    now = Clock(clock=Time(sec=123, nanosec=456))  # the clock stands still at 123.000000456 s
    ticks = ros.node.create_timer(0.05, lambda: clock.publish(now))  # (best effort, depth 1)
    ros.spin_for(0.5)
    pub.publish(JointState(position=[0.0]))
    ros.spin_for(0.3)
    set_sim_time(ros, False)
    before = time.time_ns()
    pub.publish(JointState(position=[1.0]))
    ros.spin_for(0.3)
    after = time.time_ns()
    now.clock = Time(sec=200)  # still ticking
    set_sim_time(ros, True)
    ros.spin_for(0.3)
    pub.publish(JointState(position=[2.0]))
    ros.spin_for(0.3)
    ticks.cancel()
    code, err = stop(ros, signal.SIGINT)
    assert code == 0, err
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:  # (in log-time order)
        log_time = {first_value("plant_state", reader.deserialize(raw, conn.msgtype)): t
                    for conn, t, raw in reader.messages()}  # fmt: skip
    assert log_time[0.0] == 123 * 10**9 + 456
    assert before <= log_time[1.0] <= after
    assert log_time[2.0] == 200 * 10**9


def set_sim_time(ros: Ros, on: bool) -> None:
    answer = ros.call(SetParameters, "/deva/recorder/set_parameters", SetParameters.Request(
        parameters=[Parameter("use_sim_time", value=on).to_parameter_msg()]))  # fmt: skip
    assert answer.results[0].successful, answer.results[0].reason


def test_kill_9_loses_at_most_one_second(ros: Ros, tmp_path: Path) -> None:
    bag = tmp_path / "killed_bag"
    start_recorder(ros, bag, "flush_period:=0.25")
    flood = ros.start("flood", [*FLOOD, "--rate", "1000", "--duration", "30", "--progress"])
    k_kill = -1

    def progressed() -> bool:
        nonlocal k_kill
        lines = (ros.logs / "flood.out").read_text().strip().splitlines()
        k_kill = json.loads(lines[-1]).get("k", -1) if lines else -1
        return k_kill >= 3000

    ros.spin_until(progressed, 90, "3 s of flood", lambda: ros.log_tail("flood"))
    ros.procs["recorder"].send_signal(signal.SIGKILL)
    ros.watched.discard("recorder")
    ros.procs["recorder"].wait(timeout=10)
    flood.send_signal(signal.SIGINT)
    ros.watched.discard("flood")
    with pytest.raises(Exception, match="magic"):
        sequences(bag)
    repair(bag)
    seqs = sequences(bag)
    for topic in c.TOPICS:
        got = seqs.get(topic, [])
        assert got == [float(k) for k in range(len(got))], f"{topic}: gaps or disorder"
        lost = (k_kill + 1 - len(got)) * 1e-3
        assert lost <= 1.0, f"{topic}: {lost:.3f} s lost before the kill at k = {k_kill}"


def test_sigterm_closes_a_sqlite3_bag(ros: Ros, tmp_path: Path) -> None:
    bag = tmp_path / "sql_bag"
    start_recorder(ros, bag, "storage:=sqlite3", "compression:=zstd")
    published = run_flood(ros, rate=500.0, duration=2.0)
    code, err = stop(ros, signal.SIGTERM)
    assert code == 0, err
    seqs = sequences(bag)
    assert {t: len(s) for t, s in seqs.items()} == published


def test_refuses_to_overwrite(ros: Ros, tmp_path: Path) -> None:
    bag = tmp_path / "existing"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("precious")
    proc = subprocess.run([*RECORDER, "-o", str(bag)], env=ros.env, capture_output=True,
                          text=True, timeout=60, check=False)  # fmt: skip
    assert proc.returncode == 2
    assert "refusing to overwrite" in proc.stderr and "Traceback" not in proc.stderr
    assert (bag / "metadata.yaml").read_text() == "precious"


def test_a_failing_writer_is_reported_and_the_bag_closed(domain: int, tmp_path: Path) -> None:
    """The disk fails under the writer thread: the failure and what was queued are reported,
    later messages are counted as dropped (not piled up), and the bag is still closed."""
    from deva_ros.nodes.recorder_node import RecorderNode

    rclpy.init()
    try:
        node = RecorderNode(parameter_overrides=[
            Parameter("output", value=str(tmp_path / "failing_bag")),
            Parameter("diagnostics", value=False),
        ])  # fmt: skip

        def disk_full(*_: Any) -> None:
            raise OSError(28, "No space left on device")

        node.bag.write = disk_full  # type: ignore[method-assign]
        on_message = node._subs[c.full_name("plant_state")].callback
        data = bytes(serialize_message(JointState(position=[1.0])))
        on_message(data, {"publication_sequence_number": 1})
        deadline = time.monotonic() + 10.0
        while not node.failure and time.monotonic() < deadline:
            time.sleep(0.01)
        for k in range(5):
            on_message(data, {"publication_sequence_number": k + 2})
        summary = node.finish()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert "WRITER FAILED: OSError" in summary and "No space left" in summary, summary
    counts = node.counts[c.full_name("plant_state")]
    assert (counts.received, counts.dropped, node.written) == (6, 5, 0)
    assert (tmp_path / "failing_bag" / "metadata.yaml").exists()
