"""Reliability under faults over real DDS (issue 7): a supply breakdown trip and its clearing,
a controller restarted under the same name, and /clock jumping in lockstep mode."""

from __future__ import annotations

import signal

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from ros_harness import (  # noqa: E402
    KIT,
    PLANT_IDX,
    RT_CONTROLLER,
    RT_PLANT,
    Ros,
    plant_state,
)
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]
V1, V2, FAULT = PLANT_IDX["V1"], PLANT_IDX["V2"], PLANT_IDX["fault"]


def test_breakdown_trip_is_reported_and_cleared(ros: Ros) -> None:
    """Breakdown field lowered to 20 MV/m (trips near 1.5 kV on the stretched film): 3 kV on
    V1 trips it: V1 to 0 V, fault in plant_state and /diagnostics ERROR; ~/clear_fault then
    lets V1 follow the command again."""
    ps = plant_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    cmd = ros.node.create_publisher(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    ros.start_node("plant", {**RT_PLANT, "supply.breakdown_field": 20e6})
    ros.wait_matched(cmd, "the plant's voltage_command subscription")
    timer = ros.node.create_timer(0.01, lambda: cmd.publish(c.voltage_command(KIT, 3000.0, 0.0)))
    ros.spin_until(lambda: ps.rows and ps.last("fault") == 1.0, 30, "a breakdown trip")
    ros.spin_for(0.3)
    _, rows = ps.window(0.1)
    assert np.all(rows[:, V1] == 0.0) and np.all(rows[:, FAULT] == 1.0)

    def tripped_reported() -> bool:
        return any(s.level == DiagnosticStatus.ERROR and "breakdown" in s.message.lower()
                   for d in diags for s in d.status)  # fmt: skip

    ros.spin_until(tripped_reported, 10, "/diagnostics ERROR about the breakdown",
                   lambda: str([s.message for d in diags[-3:] for s in d.status]))  # fmt: skip
    timer.cancel()
    cmd.publish(c.voltage_command(KIT, 1000.0, 0.0))  # below the trip level
    answer = ros.call(Trigger, "/deva/plant/clear_fault", Trigger.Request())
    assert answer.success, answer.message
    timer = ros.node.create_timer(0.01, lambda: cmd.publish(c.voltage_command(KIT, 1000.0, 0.0)))
    ros.spin_until(
        lambda: ps.last("fault") == 0.0 and abs(ps.last("V1") - 1000.0) < 1.0,
        10,
        "V1 to follow 1 kV after clear_fault",
        lambda: f"V1 {ps.last('V1'):.1f} V",
    )
    timer.cancel()


def test_controller_restarted_with_the_same_name_resumes_the_loop(ros: Ros) -> None:
    ps = plant_state(ros)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(lambda: len(ps) > 50 and ps.last("V1") > 1000.0, 60, "the loop driving V1")
    ros.watched.discard("controller")
    ros.procs["controller"].send_signal(signal.SIGKILL)
    ros.procs["controller"].wait(timeout=10)
    ros.spin_until(lambda: ps.last("V1") == 0.0, 10, "the watchdog ramp to 0 V")
    ros.start_node("controller", RT_CONTROLLER, name="controller2")  # node name: controller
    ros.spin_until(lambda: ps.last("V1") > 1000.0, 60, "the new controller to drive V1 again",
                   lambda: f"V1 {ps.last('V1'):.0f} V" + ros.log_tail("controller2"))  # fmt: skip
    ros.spin_for(1.0)
    _, rows = ps.window(0.5)
    # held (a real-time stall > stale_timeout makes a safe 0 V dip: at most a few samples)
    held = float(np.mean(rows[:, V1] > 1000.0))
    assert held >= 0.9, f"V1 > 1 kV in only {100 * held:.0f} % of the last 0.5 s after the restart"


def test_clock_jumps_in_lockstep_leave_nodes_up_and_safe(ros: Ros) -> None:
    """A stray /clock publisher jumps sim time back (0.1 s) and ahead (1000 s) while plant
    and controller run in lockstep: both stay up, the loop goes on, every state finite and
    V1, V2 within [0, v_max]."""
    lockstep = {"time_mode": "lockstep", "use_sim_time": True}
    ps = plant_state(ros)
    ros.start_node("plant", {"time_mode": "lockstep", "start_subscribers": 1})
    ros.start_node("controller", lockstep)
    ros.spin_until(lambda: ps.t and ps.t[-1] > 0.5, 60, "lockstep to pass 0.5 s")
    clock = ros.node.create_publisher(Clock, "/clock", to_qos(c.COMMAND_QOS, reliable=True))
    for t in (0.1, 1000.0, 0.1, 1000.0):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = int(t), round((t % 1) * 1e9)
        clock.publish(msg)
        ros.spin_for(0.2)
    before = ps.t[-1]
    ros.spin_until(lambda: ps.t[-1] > before + 0.5, 60, "lockstep to go on after the jumps")
    ros.check_alive()
    rows = np.array(ps.rows)
    assert np.all(np.isfinite(rows))
    assert np.all((rows[:, [V1, V2]] >= 0.0) & (rows[:, [V1, V2]] <= 10000.0))
