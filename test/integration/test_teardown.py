"""Nothing hangs over DDS: a recorder whose node destruction never returns (the simulated Fast
DDS teardown deadlock) ends within its shutdown step's bound (deva_ros.nodes.teardown) with
its bag closed before; the watchdog itself: test/nodes/test_teardown_watchdog.py."""

from __future__ import annotations

import signal
import sys
import textwrap
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import TYPESTORE
from deva_ros.nodes.teardown import STEP_LIMIT


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_recorder_whose_node_destruction_hangs_exits_with_its_bag_closed(
    ros: object, tmp_path: Path
) -> None:
    from ros_harness import Ros

    assert isinstance(ros, Ros)
    bag = tmp_path / "bag"
    topic = c.full_name("plant_state")
    ros.start("recorder", [sys.executable, "-c", textwrap.dedent(f"""
        import sys, threading
        from rclpy.node import Node

        def blocking_destroy(self, *entity):  # the simulated Fast DDS deadlock
            threading.Event().wait()

        Node.destroy_node = Node.destroy_subscription = blocking_destroy
        from deva_ros.nodes import recorder_node
        sys.exit(recorder_node.main(["recorder", "-o", {str(bag)!r}]))
    """)])  # fmt: skip
    from sensor_msgs.msg import JointState

    from deva_ros.nodes.common import to_qos

    pub = ros.node.create_publisher(JointState, "plant_state", to_qos(c.STATE_QOS))
    ros.spin_until(lambda: "recorder" in ros.subscribers(topic) and
                   pub.get_subscription_count() > 0, 60, "the recorder's subscription",
                   lambda: ros.log_tail("recorder"))  # fmt: skip
    names = c.PLANT_STATE_NAMES
    for k in range(50):
        pub.publish(c.named_vector(c.RclpyKit(), k * 1e-3, names, [float(k)] * len(names)))
    ros.spin_for(0.5)
    proc = ros.procs["recorder"]
    ros.watched.discard("recorder")
    proc.send_signal(signal.SIGINT)
    status = proc.wait(timeout=STEP_LIMIT + 40.0)
    err = (ros.logs / "recorder.err").read_text()
    assert status == 0, err
    assert "shutdown step 'destroy node' did not return within" in err, err
    assert "messages written" in err.split("did not return")[0], err  # the summary first
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [x for x in reader.connections if x.topic == topic]
        values = [reader.deserialize(raw, x.msgtype).position[0]
                  for x, _, raw in reader.messages(connections=conns)]  # fmt: skip
    assert values == [float(k) for k in range(50)]
