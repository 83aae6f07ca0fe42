"""Reliability under load (issue 7): the 1 kHz loop with the recorder on and a CPU hog on the
second core. Missed periods are measured and reported; what must hold is that the bag loses
nothing: the recorder dropped none, and every plant_state message a second reliable subscriber
(this test) received from the recorder's first on is in the bag. (Both subscribe before the
plant starts; which of them DDS matches with the plant's publisher first is not ours to decide,
so the messages before the recorder's first are reported, and only bounded: 3 s.)"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import TYPESTORE

rclpy = pytest.importorskip("rclpy")

from ros_harness import Ros, plant_state  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]
HOG = "import os; os.sched_setaffinity(0, {os.cpu_count() - 1})\nwhile True: pass"
SECONDS = 10.0
PLANT_STATE = c.full_name("plant_state")
MATCH_LIMIT = 3000  # periods the recorder may match the plant after this test (seen: <= 1497)


def bag_stamps(bag: Path, topic: str) -> list[int]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [x for x in reader.connections if x.topic == topic]
        return [
            round(c.stamp_seconds(reader.deserialize(raw, conn.msgtype)) * 1e9)
            for conn, _, raw in reader.messages(connections=conns)
        ]


def test_loop_with_recorder_and_cpu_hog_loses_nothing(ros: Ros, tmp_path: Path) -> None:
    bag = tmp_path / "load_bag"
    ros.start("hog", [sys.executable, "-c", HOG])
    ros.start("recorder", [sys.executable, "-m", "deva_ros.nodes.recorder_node", "-o", str(bag)])
    ros.spin_until(lambda: "recorder" in ros.subscribers(PLANT_STATE), 60,
                   "the recorder's subscription", lambda: ros.log_tail("recorder"))  # fmt: skip
    ps = plant_state(ros)
    ros.start_node("plant", {"sensor_rate_hz": 1000.0})
    ros.start_node("controller", {"control_rate_hz": 1000.0})
    ros.spin_until(lambda: len(ps) > 100, 60, "the loop to run", lambda: ros.log_tail("plant"))
    ros.spin_for(SECONDS)
    ros.stop(["plant", "controller"])
    ros.spin_for(1.0)
    proc = ros.procs["recorder"]
    ros.watched.discard("recorder")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0, ros.log_tail("recorder")
    summary = (ros.logs / "recorder.err").read_text()
    assert " 0 dropped" in summary, summary
    recorded = set(bag_stamps(bag, PLANT_STATE))
    assert recorded, f"no plant_state in the bag; {summary}"
    seen = {round(t * 1e9) for t in ps.t}
    before = {s for s in seen if s < min(recorded)}
    assert len(before) <= MATCH_LIMIT, f"the recorder matched {len(before)} periods late"
    missing = sorted(seen - before - recorded)
    assert not missing, f"{len(missing)} of {len(seen)} plant_state messages not in the bag"
    # end to end: what the plant published is in the bag or counted by the recorder as
    # published before it matched (its 'late' in the bag's metadata)
    plant_said = (ros.logs / "plant.err").read_text()
    published = int(plant_said.split("plant: ", 1)[1].split(" periods published")[0])
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counted = json.loads(info["custom_data"]["deva_ros.recorder"])["topics"][PLANT_STATE]
    assert counted["lost"] == 0 and len(recorded) + counted["late"] == published, (
        len(recorded), counted, published)  # fmt: skip
    assert counted["late"] >= len(before)
    t = np.array(sorted(recorded)) * 1e-9
    intervals = np.diff(t)
    missed = float(np.sum(np.maximum(np.round(intervals / 1e-3) - 1, 0)))
    print(f"load: {len(recorded)} plant_state in the bag over {t[-1] - t[0]:.1f} s, "
          f"{missed:.0f} periods missed ({100 * missed / (len(recorded) + missed):.1f} %), "
          f"longest interval {1e3 * intervals.max():.1f} ms; {len(before)} received before "
          "the recorder's first")  # fmt: skip
