"""``reference``: plays a scenario's reference, impedance and external-force profiles.

The same ``config/scenarios/*.yaml`` files that ``sim`` runs. Real time: a timer at rate_hz
publishes the samples of the scenario time (since start). Lockstep: the impedance, the
reference (stamped t_k) and the external force (stamped t_k) of period k, which a lockstep
controller and plant wait for, are published ahead: on the /clock tick t_k, those of every
period up to k + lockstep_lookahead not sent yet (the period is rate_hz's), so they wait in
the readers' queues (reliable, depth 1000) instead of costing a round trip per period.
With start_gate nothing is published before every topic has its readers (real time: the
scenario's time starts then; lockstep: the plant resends its /clock tick until then).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from deva_ros import contract as c
from deva_ros.errors import ConfigError
from deva_ros.node_params import ReferenceNodeParams
from deva_ros.nodes.answers import LostAnswers
from deva_ros.nodes.common import (
    Parameters,
    StartGate,
    diagnostic_array,
    report_at_exit,
    run_node,
    to_qos,
    traffic_status,
)
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_inputs

KIT = c.RclpyKit()


class ReferenceNode(Node):
    """Scenario player: ``ros2 run deva_ros reference --ros-args -p scenario:=fig8``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("reference", namespace=c.NAMESPACE, **kwargs)
        self.answers = LostAnswers(self)  # (its parameter services)
        self.answers.wrap()
        p: ReferenceNodeParams = Parameters(self, ReferenceNodeParams()).current
        scenario = load_scenario(p.scenario)
        if not isinstance(scenario, ClosedLoopScenario):
            raise ConfigError(f"scenario {p.scenario!r}: not a closed-loop scenario")
        self.scenario = scenario
        scenario_inputs(scenario, 0.0)  # its compiled kernels loaded now, not at the first tick
        self.params = p
        self.lockstep = p.time_mode == "lockstep"
        self.published = 0  # samples of the scenario (one message on each topic)
        self.due = 0  # real time: the timer's periods since the start (a sample each)
        setpoint = to_qos(c.SETPOINT_QOS, reliable=True if self.lockstep else None)
        self.pub_ref = self.create_publisher(JointTrajectory, "reference", setpoint)
        self.pub_imp = self.create_publisher(Float64MultiArray, "impedance", setpoint)
        self.pub_force = self.create_publisher(
            WrenchStamped, "external_force", to_qos(c.COMMAND_QOS, reliable=self.lockstep or None)
        )
        self.pub_diag = self.create_publisher(DiagnosticArray, c.DIAGNOSTICS_TOPIC, 10)
        self._last_tick = -1
        self._next_k = 0  # lockstep: the next period whose inputs are still to be sent
        whole_ns = abs(1e9 / p.rate_hz - round(1e9 / p.rate_hz)) < 1e-6
        self._lookahead = p.lockstep_lookahead if whole_ns else 0  # else stamps may not match
        n = p.start_subscribers
        pubs = [(pub, n) for pub in (self.pub_ref, self.pub_imp, self.pub_force)
                if pub is not self.pub_force or p.play_external_force]  # fmt: skip
        self.gate = StartGate(self, pubs) if p.start_gate else None
        if self.lockstep:  # (a tick that comes before the gate opens is resent by the plant)
            self.create_subscription(
                Clock, "/clock", self._on_clock, to_qos(c.COMMAND_QOS, reliable=True)
            )
        else:
            self._start: float | None = None if p.start_gate else time.monotonic()
            self.create_timer(1.0 / p.rate_hz, self._tick)
        self.get_logger().info(f"playing {p.scenario} ({scenario.duration:g} s, {p.time_mode})")

    def _grid_ns(self, k: int) -> int:
        """Stamp [ns] of period k (as the plant's: rounded to the ns)."""
        return round(k / self.params.rate_hz * 1e9)

    def _on_clock(self, msg: Clock) -> None:
        ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if ns == self._last_tick:  # a resent tick is not published twice
            return
        if self.gate is not None and not self.gate.open():
            return
        self._last_tick = ns
        k = round(ns * 1e-9 * self.params.rate_hz)
        if not self._lookahead or self._grid_ns(k) != ns:  # off the grid: this tick only
            self._publish(ns * 1e-9)
            return
        for j in range(max(self._next_k, k), k + self._lookahead + 1):
            self._publish(self._grid_ns(j) * 1e-9)
        self._next_k = max(self._next_k, k + self._lookahead + 1)

    def _tick(self) -> None:
        if self._start is None:
            if self.gate is None or not self.gate.open():
                return
            self._start = time.monotonic()
        now = self.get_clock().now().nanoseconds * 1e-9  # stamps in ROS time, as the plant's
        elapsed = time.monotonic() - self._start
        # rclpy skips the periods a late timer missed: each is a sample not sent
        self.due = math.floor(elapsed * self.params.rate_hz) + 1  # (monotonic: never less)
        self._publish(elapsed, now)

    @property
    def missed(self) -> int:
        """Real time: the timer's periods without a sample (the node held off a core)."""
        return max(self.due - self.published, 0)

    def _publish(self, t: float, stamp: float | None = None) -> None:
        """The scenario's inputs of scenario time t [s] (held at their last values after the
        end), stamped ``stamp`` (default t: in lockstep, sim time is scenario time)."""
        stamp = t if stamp is None else stamp
        reference, impedance, force, _ = scenario_inputs(self.scenario, t)
        self.pub_imp.publish(c.impedance(KIT, impedance.S_d, impedance.b))
        self.pub_ref.publish(
            c.reference(KIT, stamp, reference.delta, reference.velocity, reference.acceleration)
        )
        if self.params.play_external_force:
            self.pub_force.publish(c.load_cell(KIT, stamp, force))
        self.published += 1

    def finish(self) -> str:
        """At exit: a /diagnostics with the counts (for recorders and bringup); the summary."""
        topics = ["reference", "impedance"] + ["external_force"] * self.params.play_external_force
        missed = self.missed
        status = traffic_status(
            self, dict.fromkeys(topics, self.published), {}, final=True,
            extra={"samples_due": self.due, "samples_missed": missed},
            problems=[f"{missed} of {self.due} samples missed"] if missed else [],
        )  # fmt: skip
        array = diagnostic_array(self, [status])
        report_at_exit([self.pub_ref, self.pub_imp, self.pub_force], self.pub_diag,
                       lambda: self.pub_diag.publish(array))  # fmt: skip
        text = f"published {self.published} samples on {', '.join(topics)}"
        if missed:
            text += f"; WARNING: {missed} of its {self.due} timer periods missed (held off a core)"
        return text


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``reference``."""
    return run_node(ReferenceNode, "reference", args)


if __name__ == "__main__":
    sys.exit(main())
