"""``replay``: a bag's messages come out on their (remapped) topics, in order and at pace."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import TYPESTORE

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_flood import first_value  # noqa: E402
from ros_harness import Ros  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from deva_ros.contract import message_class  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]
SECONDS = 3.0  # the length of the sim_bag fixture (conftest.py)


def bag_sequences(bag: Path) -> dict[str, list[float]]:
    seqs: dict[str, list[float]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn, _, raw in reader.messages():
            name = conn.topic.rsplit("/", 1)[-1]
            value = _value(name, reader.deserialize(raw, conn.msgtype))
            seqs.setdefault(name, []).append(value)
    return seqs


def _value(topic: str, msg: Any) -> float:
    return first_value(topic, msg) if topic != "reference" or msg.points else float("nan")


def _in_order(got: list[float], values: list[float]) -> bool:
    """Whether ``got`` is ``values`` with some left out, in order."""
    it = iter(values)
    return all(any(v == g or (v != v and g != g) for v in it) for g in got)  # (NaN == NaN)


def test_replay_at_rate_1_reproduces_counts_and_order(ros: Ros, sim_bag: Path) -> None:
    received: dict[str, list[float]] = {name: [] for name in c.TOPICS}
    wall: list[float] = []
    for name, topic in c.TOPICS.items():
        qos = QoSProfile(
            depth=5000,
            reliability=ReliabilityPolicy.RELIABLE if topic.qos.reliable
            else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.qos.transient_local
            else DurabilityPolicy.VOLATILE,
        )  # fmt: skip

        def on_msg(msg: Any, name: str = name) -> None:
            received[name].append(_value(name, msg))
            wall.append(time.monotonic())

        ros.node.create_subscription(message_class(topic.msgtype), f"/deva2/{name}", on_msg, qos)
    clocks: list[Clock] = []
    ros.node.create_subscription(Clock, "/clock", clocks.append, 100)
    proc = ros.start("replay", [sys.executable, "-m", "deva_ros.cli.replay", str(sim_bag),
                                "--remap", "/deva:=/deva2", "--clock", "100",
                                "--wait-subscribers", "1"], watch=False)  # fmt: skip
    ros.spin_until(lambda: proc.poll() is not None, 90, "replay to finish",
                   lambda: ros.log_tail("replay"))  # fmt: skip
    assert proc.returncode == 0, ros.log_tail("replay")
    expected = bag_sequences(sim_bag)
    deadline = time.monotonic() + 15.0  # what this node has not taken yet is still in DDS
    while time.monotonic() < deadline and any(
        len(received[name]) < len(values) for name, values in expected.items()
    ):
        ros.spin_for(0.1)
    said = (ros.logs / "replay.out").read_text()
    assert f"replay: {sum(map(len, expected.values()))} messages published" in said, said
    for name, values in expected.items():
        got, qos = received[name], c.TOPICS[name].qos
        if qos.reliable and not qos.transient_local:
            assert got == pytest.approx(values, nan_ok=True), (
                f"{name}: {len(got)} of {len(values)} messages, or out of order"
            )
        else:  # best effort, or a latched setpoint (depth 1: the newest supersedes): a busy
            # subscriber may miss some; what it gets is in order, the last one included
            last = got[-1] == values[-1] or (got[-1] != got[-1] and values[-1] != values[-1])
            assert len(got) >= 0.5 * len(values) and _in_order(got, values) and last, (
                f"{name}: {len(got)} of {len(values)} messages, or out of order"
            )
    # never ahead of the recorded pace: the player's own span and this node's receive times
    # (which a busy machine only spreads); how far behind is the machine's (not asserted)
    span = float(re.search(r"published in ([0-9.]+) s", said)[1])
    assert wall[-1] - wall[0] >= 0.9 * SECONDS, f"received within {wall[-1] - wall[0]:.2f} s"
    assert span >= 0.95 * SECONDS, f"played {SECONDS} s of bag in {span:.2f} s"
    stamps = [m.clock.sec + m.clock.nanosec * 1e-9 for m in clocks]
    assert stamps == sorted(stamps) and len(stamps) >= 0.9 * SECONDS * 100
    assert stamps[-1] == pytest.approx(SECONDS, abs=0.02)


def test_replay_errors_are_one_line(tmp_path: Path) -> None:
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}")
    (junk / "junk_0.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    for bag in (tmp_path / "missing", junk):
        proc = subprocess.run([sys.executable, "-m", "deva_ros.cli.replay", str(bag)],
                              capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
