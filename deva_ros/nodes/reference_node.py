"""``reference``: plays a scenario's reference, impedance and external-force profiles.

The same ``config/scenarios/*.yaml`` files that ``sim`` runs. Real time: a timer at rate_hz
publishes the samples of the scenario time (since start). Lockstep: on every /clock tick t_k
it publishes the impedance, the reference (stamped t_k) and the external force (stamped t_k)
of that period, which a lockstep controller and plant wait for.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from deva_ros import contract as c
from deva_ros.contract import RclpyKit
from deva_ros.errors import ConfigError
from deva_ros.nodes.common import Parameters, run_node, to_qos
from deva_ros.params import ReferenceNodeParams
from deva_ros.scenarios import ClosedLoopScenario, load_scenario
from deva_ros.sim.closed_loop import scenario_inputs

KIT = RclpyKit()


class ReferenceNode(Node):
    """Scenario player: ``ros2 run deva_ros reference --ros-args -p scenario:=fig8``."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("reference", namespace=c.NAMESPACE, **kwargs)
        p: ReferenceNodeParams = Parameters(self, ReferenceNodeParams()).current
        scenario = load_scenario(p.scenario)
        if not isinstance(scenario, ClosedLoopScenario):
            raise ConfigError(f"scenario {p.scenario!r}: not a closed-loop scenario")
        self.scenario = scenario
        self.params = p
        self.lockstep = p.time_mode == "lockstep"
        self.published = 0
        self.pub_ref = self.create_publisher(JointTrajectory, "reference", to_qos(c.SETPOINT_QOS))
        self.pub_imp = self.create_publisher(
            Float64MultiArray, "impedance", to_qos(c.SETPOINT_QOS)
        )
        self.pub_force = self.create_publisher(
            WrenchStamped, "external_force", to_qos(c.COMMAND_QOS, reliable=self.lockstep or None)
        )
        self._last_tick = -1
        if self.lockstep:
            self.create_subscription(
                Clock, "/clock", self._on_clock, to_qos(c.COMMAND_QOS, reliable=True)
            )
        else:
            self._start = time.monotonic()
            self.create_timer(1.0 / p.rate_hz, self._tick)
        self.get_logger().info(f"playing {p.scenario} ({scenario.duration:g} s, {p.time_mode})")

    def _on_clock(self, msg: Clock) -> None:
        ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if ns != self._last_tick:  # a resent tick is not published twice
            self._last_tick = ns
            self._publish(ns * 1e-9)

    def _tick(self) -> None:
        self._publish(time.monotonic() - self._start)

    def _publish(self, t: float) -> None:
        """The scenario's inputs of time t [s] (held at their last values after the end)."""
        reference, impedance, force, _ = scenario_inputs(self.scenario, t)
        self.pub_imp.publish(c.impedance(KIT, impedance.S_d, impedance.b))
        self.pub_ref.publish(
            c.reference(KIT, t, reference.delta, reference.velocity, reference.acceleration)
        )
        if self.params.play_external_force:
            self.pub_force.publish(c.load_cell(KIT, t, force))
        self.published += 1


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``reference``."""
    return run_node(ReferenceNode, "reference", args)


if __name__ == "__main__":
    sys.exit(main())
