"""Nothing hangs: a shutdown step that never returns ends the process within its bound
(deva_ros.nodes.teardown), by the Python watchdog with the intended status and the step named,
or, when the stuck call holds the GIL as rclpy's destroy calls do, by the C backstop with
every thread's stack; a recorder whose DDS teardown hangs has closed its bag before."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from deva_ros import contract as c
from deva_ros.bag.writer import TYPESTORE
from deva_ros.nodes.teardown import BACKSTOP, STEP_LIMIT

REPO = Path(__file__).resolve().parent.parent


def _python(code: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, text=True,
                          capture_output=True, timeout=timeout, check=False)  # fmt: skip


def test_a_step_stuck_in_python_ends_the_process_with_its_status_naming_the_step() -> None:
    done = _python("""
        import threading
        from deva_ros.nodes.teardown import Teardown
        teardown = Teardown("prog", status=3)
        teardown.step("quick step", lambda: print("quick step done"), 5.0)
        teardown.step("stuck step", threading.Event().wait, 0.5)
        print("after the stuck step")
    """)
    assert done.returncode == 3, done.stderr
    assert done.stdout.splitlines() == ["quick step done"]
    assert "prog: shutdown step 'stuck step' did not return within 0.5 s" in done.stderr
    assert "Timeout (" not in done.stderr  # the Python watchdog, not the backstop


def test_a_step_stuck_holding_the_gil_ends_by_the_backstop_with_the_stacks() -> None:
    done = _python("""
        import re
        from deva_ros.nodes.teardown import Teardown

        def hold_the_gil():  # exponential backtracking: the regex engine never lets go
            re.match(r"(a+)+$", "a" * 64 + "b")

        Teardown("prog", status=0).step("stuck step", hold_the_gil, 0.5)
        print("after the stuck step")
    """)
    assert done.returncode == 1, done.stderr  # faulthandler's exit
    assert done.stdout == ""
    assert f"Timeout (0:00:0{0.5 + BACKSTOP:g}" in done.stderr, done.stderr
    assert "in hold_the_gil" in done.stderr and "in step" in done.stderr, done.stderr
    assert "did not return" not in done.stderr  # no Python thread could run meanwhile


def test_the_test_bound_of_the_hang_guard_holds_after_a_teardown_step(tmp_path: Path) -> None:
    """A node's shutdown step inside the test process takes faulthandler's one timer over;
    the hang guard's bound on the test is re-armed after it and still ends a hang."""
    log = tmp_path / "hang.log"
    code = f"""
        import re, sys, time
        sys.path.insert(0, {str(REPO / "test")!r})
        import hang_guard
        from deva_ros.nodes.teardown import Teardown
        hang_guard.HANG_LOG = __import__("pathlib").Path({str(log)!r})
        hang_guard.install()
        hang_guard.arm(2.0, "the test")
        Teardown("prog", status=0).step("quick step", lambda: None, 5.0)
        print("after the step", flush=True)
        re.match(r"(a+)+$", "a" * 64 + "b")  # holds the GIL for ever
    """
    done = _python(code, timeout=30.0)
    assert done.returncode == 1, done.stderr  # faulthandler's exit, from the guard's bound
    assert done.stdout == "after the step\n"
    text = log.read_text()
    assert text.startswith("hung: the test (no progress for 2 s)"), text
    assert "most recent call first" in text, text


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
