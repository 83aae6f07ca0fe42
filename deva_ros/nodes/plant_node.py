"""``plant``: the simulated actuator (films, HV supplies, load) as a ROS 2 node.

Publishes joint_states and load_cell (sensor rate, sensor-data QoS), plant_state (ground
truth) and /diagnostics; subscribes voltage_command and external_force; services ~/reset and
~/clear_fault (std_srvs/Trigger).

Real-time mode: each period (at absolute deadlines t0 + k T from the spin loop, or from an
rclpy timer: parameter realtime_schedule) integrates the plant up to the current time in fixed
physics sub-steps (never by the callback's jitter) and then publishes.
Lockstep mode: the plant is the clock. Per period it (optionally waits for external_force
stamped t_k,) publishes the measurements and /clock = t_k and waits for the next
voltage_command before integrating to t_{k+1}.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from deva_ros import contract as c
from deva_ros.nodes.common import (
    ERROR,
    OK,
    WARN,
    Parameters,
    diagnostic,
    diagnostic_array,
    run_node,
    to_qos,
)
from deva_ros.params import PlantNodeParams
from deva_ros.physics.environment import Environment
from deva_ros.physics.plant import FORCE_LIMIT, Plant

KIT = c.RclpyKit()
MAX_CATCH_UP = 0.05  # s of physics one real-time tick may integrate; beyond it time is dropped


class PlantNode(Node):
    """Simulated DE actuator: ``ros2 run deva_ros plant [--ros-args --params-file plant.yaml]``."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("plant", namespace=c.NAMESPACE, **kwargs)
        self.cfg = Parameters(
            self,
            PlantNodeParams(),
            mutable=lambda key: key.startswith("environment."),
            on_change=self._on_params,
        )
        p: PlantNodeParams = self.cfg.current
        self.plant = Plant(p)
        self.lockstep = p.time_mode == "lockstep"
        self.period = 1.0 / p.sensor_rate_hz
        self.h = 1.0 / p.physics_rate_hz
        self.counts = {"commands": 0, "rejected": 0, "overruns": 0}
        self.last_reject = ""
        self._msgs = (  # joint_states, load_cell, plant_state: refilled every period
            c.joint_states(KIT, 0.0, 0.0),
            c.load_cell(KIT, 0.0, 0.0),
            c.plant_state(KIT, self.plant.state, 0.0),
        )
        self._last_levels: tuple[int, ...] = ()
        reliable = True if self.lockstep else None  # lockstep: nothing may be lost
        self.pub_joint = self.create_publisher(
            JointState, "joint_states", to_qos(c.SENSOR_QOS, reliable=reliable)
        )
        self.pub_load = self.create_publisher(
            WrenchStamped, "load_cell", to_qos(c.SENSOR_QOS, reliable=reliable)
        )
        self.pub_state = self.create_publisher(JointState, "plant_state", to_qos(c.STATE_QOS))
        self.pub_diag = self.create_publisher(DiagnosticArray, c.DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(
            Float64MultiArray,
            "voltage_command",
            self._on_command,
            to_qos(c.COMMAND_QOS, reliable=reliable),
        )
        self.create_subscription(
            WrenchStamped,
            "external_force",
            self._on_force,
            to_qos(c.COMMAND_QOS, reliable=reliable),
        )
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/clear_fault", self._on_clear_fault)
        self.create_timer(1.0, self._publish_diagnostics)
        if self.lockstep:
            self.pub_clock = self.create_publisher(
                Clock, "/clock", to_qos(c.COMMAND_QOS, reliable=True)
            )
            self._epoch = 0.0
            self._phase = "start"  # start -> input -> command -> input ...
            self._forces: dict[int, float] = {}
            self._since = time.monotonic()
            self.create_timer(0.01, self._lockstep_watch)
        else:
            self._restart_clock()
            if p.realtime_schedule == "deadline":  # run_node's spin calls it on time
                self.paced = (self.period, self._tick)
            else:
                self.create_timer(self.period, self._tick)
        self.get_logger().info(
            f"plant up: {p.time_mode}, sensor {p.sensor_rate_hz:g} Hz, "
            f"physics {p.physics_rate_hz:g} Hz, m = {p.mass:g} kg"
        )

    # --- inputs ----------------------------------------------------------------------------

    def _on_command(self, msg: Float64MultiArray) -> None:
        values = c.voltages(msg)
        if len(values) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in values):
            self._reject(f"voltage_command {list(values)!r}: need [V1, V2], finite and >= 0")
        else:
            verdicts = self.plant.command(values[0], values[1])
            self.counts["commands"] += 1
            if any(v.rejected for v in verdicts):
                self._reject(f"voltage_command refused: {verdicts[0].value}, {verdicts[1].value}")
        if self.lockstep and self._phase == "command":
            self._lockstep_advance()

    def _reject(self, why: str) -> None:
        self.counts["rejected"] += 1
        self.last_reject = why
        self.get_logger().error(
            f"{why} (holding the last valid command)", throttle_duration_sec=1.0
        )
        self._publish_diagnostics_on_change()

    def _on_force(self, msg: WrenchStamped) -> None:
        force = c.axial_force(msg)
        if not abs(force) <= FORCE_LIMIT:
            self._reject(f"external_force {force!r}: not finite or beyond +-{FORCE_LIMIT:g} N")
            return
        if self.lockstep and self.cfg.current.lockstep_sync_inputs:
            self._forces[round(c.stamp_seconds(msg) * 1e9)] = force
            if self._phase == "input":
                self._lockstep_measure()
            return
        self.plant.set_inputs(external_force=force)

    def _on_params(self, params: PlantNodeParams) -> None:
        self.plant.environment = Environment(params.environment)

    def _on_reset(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.plant.reset()
        if not self.lockstep:
            self._restart_clock()
        res.success, res.message = True, "plant reset: at rest, supplies off"
        return res

    def _on_clear_fault(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        faults = self.plant.state.faults
        self.plant.clear_faults()
        res.success = True
        res.message = "cleared: " + "; ".join(faults) if faults else "no fault latched"
        self._publish_diagnostics_on_change()
        return res

    # --- real time -------------------------------------------------------------------------

    def _restart_clock(self) -> None:
        """Model time 0 is now: stamps are ROS time = epoch + model time."""
        self._start, self._substeps = time.monotonic(), 0
        self._epoch = self.get_clock().now().nanoseconds * 1e-9

    def _tick(self) -> None:
        due = math.floor((time.monotonic() - self._start) / self.h)
        n = due - self._substeps
        if n * self.h > MAX_CATCH_UP:
            self.counts["overruns"] += 1
            self._start += n * self.h - MAX_CATCH_UP
            n = round(MAX_CATCH_UP / self.h)
        if n <= 0:
            return  # not one physics step since the last tick: nothing new to publish
        self.plant.step(n * self.h)
        self._substeps += n
        self._publish_measurement()

    # --- lockstep --------------------------------------------------------------------------

    @property
    def _k_ns(self) -> int:
        return round(self.plant.t * 1e9)

    def _lockstep_ready(self) -> bool:
        """The controller (and recorders: ``lockstep_subscribers``) read the measurements and
        the state, and publishers of the commands (and, when synchronised, the inputs) exist."""
        p = self.cfg.current
        readers = min(
            self.pub_joint.get_subscription_count(), self.pub_load.get_subscription_count()
        )
        return (
            readers >= p.lockstep_subscribers
            and self.pub_state.get_subscription_count() >= p.lockstep_subscribers - 1
            and self.count_publishers("voltage_command") > 0
            and (not p.lockstep_sync_inputs or self.count_publishers("external_force") > 0)
        )

    def _lockstep_watch(self) -> None:
        """Start once the controller (and the input player) listen; resend a tick that may
        have been missed; complain when a period takes too long."""
        if self._phase == "start":
            if self._lockstep_ready():
                self.get_logger().info("lockstep: controller found, starting the clock")
                self._lockstep_period()
            return
        waited = time.monotonic() - self._since
        if self._phase == "input" and waited > 0.2:
            self._publish_clock()
        if waited > self.cfg.current.lockstep_timeout:
            self.get_logger().error(
                f"lockstep: waiting for {self._phase} at t = {self.plant.t:.3f} s",
                throttle_duration_sec=5.0,
            )

    def _publish_clock(self) -> None:
        ns = self._k_ns
        stamp = KIT("builtin_interfaces/msg/Time")(
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
        )
        self.pub_clock.publish(Clock(clock=stamp))

    def _lockstep_period(self) -> None:
        """Period k: the measurement as soon as its input is in (the reference sends inputs
        ahead), then /clock = t_k (nothing waits on it to step: off the critical path)."""
        ns = self._k_ns
        self._since = time.monotonic()
        if self.cfg.current.lockstep_sync_inputs:
            self._phase = "input"
            if ns in self._forces:
                self._lockstep_measure()
        else:
            self._lockstep_measure()
        self._publish_clock()

    def _lockstep_measure(self) -> None:
        ns = self._k_ns
        if self.cfg.current.lockstep_sync_inputs:
            if ns not in self._forces:
                return
            self.plant.set_inputs(external_force=self._forces.pop(ns))
            for old in [k for k in self._forces if k < ns]:
                del self._forces[old]
        self._phase = "command"
        self._publish_measurement()

    def _lockstep_advance(self) -> None:
        self.plant.step(self.period)
        self._lockstep_period()

    # --- outputs ---------------------------------------------------------------------------

    def _publish_measurement(self) -> None:
        """joint_states first (the controller steps on it), then load_cell and plant_state;
        the messages are built once and refilled (building one costs ~10 us)."""
        m = self.plant.measure()
        t = self._epoch + m.t  # ROS time in real time; the model (= sim) time in lockstep
        joint, load, state = self._msgs
        c.set_stamp(joint, t)
        joint.position[0] = m.delta
        self.pub_joint.publish(joint)
        c.set_stamp(load, t)
        load.wrench.force.z = m.force
        self.pub_load.publish(load)
        c.set_stamp(state, t)
        state.position = c.plant_state_values(self.plant.state)
        self.pub_state.publish(state)
        self._publish_diagnostics_on_change()

    def _statuses(self) -> list[DiagnosticStatus]:
        s = self.plant.state
        hw = self.get_namespace()
        out = []
        for i, supply in enumerate(self.plant.supplies, start=1):
            if supply.fault:
                level, msg = ERROR, supply.fault
            elif supply.watchdog_active:
                level, msg = WARN, "watchdog: no fresh command, output ramped to 0 V"
            else:
                level, msg = OK, "ok"
            out.append(
                diagnostic(
                    f"{self.get_fully_qualified_name()}: supply{i}",
                    level,
                    msg,
                    {
                        "voltage_V": f"{s.voltage[i - 1]:.1f}",
                        "command_V": f"{s.command[i - 1]:.1f}",
                        "field_V_per_m": f"{s.field[i - 1]:.4g}",
                    },
                    hw,
                )
            )
        level = WARN if self.counts["rejected"] else OK
        out.append(
            diagnostic(
                f"{self.get_fully_qualified_name()}: commands",
                level,
                self.last_reject or "ok",
                dict(self.counts),
                hw,
            )
        )
        return out

    def _levels(self) -> tuple[int, ...]:
        supplies = tuple(
            2 if s.fault else 1 if s.watchdog_active else 0 for s in self.plant.supplies
        )
        return (*supplies, 1 if self.counts["rejected"] else 0)

    def _publish_diagnostics(self) -> None:
        self._last_levels = self._levels()
        self.pub_diag.publish(diagnostic_array(self, self._statuses()))

    def _publish_diagnostics_on_change(self) -> None:
        if self._levels() != self._last_levels:
            self._publish_diagnostics()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``plant``."""
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
