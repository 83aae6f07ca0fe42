"""``plant``: the simulated actuator (films, HV supplies, load) as a ROS 2 node.

Publishes joint_states and load_cell (sensor rate, sensor-data QoS), plant_state (ground
truth) and /diagnostics; subscribes voltage_command and external_force (raw: each message's
shape is checked on its serialised bytes before it is read, deva_ros.cdr); services ~/reset
and ~/clear_fault (std_srvs/Trigger).

Real-time mode: period k is due at t0 + k T (absolute deadlines from the spin loop, or an rclpy
timer: parameter realtime_schedule); when it runs, every period due since the last one is
integrated (fixed physics sub-steps, never the callback's jitter) and published, stamped with
its deadline, so a late tick delays periods but loses none. Only a stall beyond MAX_CATCH_UP
drops periods: counted as missed, the stamps jump over them. With start_gate the first period
waits for the readers (start_subscribers). stop_after ends the node at that model time.
Lockstep mode: the plant is the clock. Per period it (optionally waits for external_force
stamped t_k,) publishes the measurements and /clock = t_k and waits for the next
voltage_command before integrating to t_{k+1}; with acknowledging_readers it also waits
until those readers (a recorder) have received period k + 1 - lockstep_window. In both modes
period 0 waits for their ready message (reader_ack).

A managed node (lifecycle_msgs; deva_ros.nodes.common.ManagedNode): unconfigured, nothing but
/diagnostics is published; configure builds the model, publishers, subscriptions and services;
the first activate starts the model's time (the start gate, period 0) and the supplies follow
the commands; deactivate ramps both supplies to 0 V at the watchdog ramp rate and refuses
commands (counted as ignored) while time, measurements and plant_state go on: the safe state;
cleanup, shutdown and error processing cut the supplies to 0 V and release everything.

Long because: the node's lifecycle, its real-time and lockstep clocks and its diagnostics share
one state.
"""

from __future__ import annotations

import enum
import functools
import math
import sys
import time
from collections.abc import Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import Trigger

from deva_ros import cdr
from deva_ros import contract as c
from deva_ros.node_params import PlantNodeParams
from deva_ros.nodes.common import (
    ERROR,
    OK,
    WARN,
    ManagedNode,
    Pacer,
    Parameters,
    StartGate,
    diagnostic,
    diagnostic_array,
    request_stop,
    run_node,
    to_qos,
    traffic_status,
)
from deva_ros.nodes.intake import RefusalLog, TopicIntake, subscribe_raw
from deva_ros.physics.environment import Environment
from deva_ros.physics.plant import FORCE_LIMIT, Plant

KIT = c.RclpyKit()
MAX_CATCH_UP = 0.05  # s of physics one real-time tick may integrate; beyond it time is dropped
PERIOD_FIRST = 0.005  # s a period may be overdue before an input callback runs it first
# the input readers' queue. The plant acts on the newest command; older ones overwritten are
# counted as lost. With 10, a flood of 8 MB messages on voltage_command (their fragments share
# the reader's history) overwrote 12-102 of the controller's commands in 3 s; with 50, 0-8
COMMAND_DEPTH = 50
INPUTS = ("voltage_command", "external_force")
OUTPUTS = ("joint_states", "load_cell", "plant_state")  # one message each per period


class Phase(enum.Enum):
    """What a lockstep period waits for: start -> input -> command [-> ack] -> input ..."""

    START = "start"  # the controller (and the players, the acknowledging readers)
    INPUT = "input"  # external_force stamped t_k (lockstep_sync_inputs)
    COMMAND = "command"  # the voltage_command answering period k's measurement
    ACK = "ack"  # the acknowledging readers to catch up to the window
    DONE = "done"  # stop_after reached


class PlantNode(ManagedNode):
    """Simulated DE actuator: ``ros2 run deva_ros plant [--ros-args --params-file plant.yaml]``."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("plant", **kwargs)
        self.cfg = Parameters(
            self,
            PlantNodeParams(),
            mutable=lambda key: key.startswith("environment."),
            on_change=self._on_params,
        )
        self.plant: Plant | None = None  # built on configure
        self.gate: StartGate | None = None
        self.paced: Pacer | None = None
        self.running = False  # the model's time goes on (from the first activate)
        self.accepting = False  # active: commands are applied
        self._reset_counts()
        self._last_levels: tuple[int, ...] = ()
        self.pub_diag = self.create_publisher(DiagnosticArray, c.DIAGNOSTICS_TOPIC, 10)
        self.create_timer(1.0, self.guarded(self._publish_diagnostics))

    @property
    def model(self) -> Plant:
        """The plant, for what runs only while it is configured (callbacks, timers)."""
        if self.plant is None:
            raise RuntimeError("the plant is not configured")
        return self.plant

    def _reset_counts(self) -> None:
        """The counts of one configuration (kept after its release for the final report)."""
        self.counts = {"commands": 0, "rejected": 0, "ignored": 0, "overruns": 0}
        self.periods = {"published": 0, "missed": 0, "without_command": 0}
        self.intake = {topic: TopicIntake(topic) for topic in INPUTS}
        self.refusals = RefusalLog(self.get_logger().error)
        self.last_reject = ""

    # --- lifecycle -------------------------------------------------------------------------

    def _configure(self) -> None:
        """The model (its compiled kernels loaded), the publishers, subscriptions, services
        and timers; time does not run yet."""
        p: PlantNodeParams = self.cfg.current
        self.plant = Plant(p)
        # the compiled kernels loaded now, not in the first periods (each load a stall)
        self.plant.load_kernels(1.0 / p.sensor_rate_hz)
        self.lockstep = p.time_mode == "lockstep"
        self.period = 1.0 / p.sensor_rate_hz
        self._reset_counts()
        self._commanded = False  # a command since the last period was published
        self._k = -1  # real time: the last period published (its deadline: t0 + k T)
        self._periods_to_run = round(p.stop_after * p.sensor_rate_hz) if p.stop_after else 0
        self._msgs = (  # joint_states, load_cell, plant_state: refilled every period
            c.joint_states(KIT, 0.0, 0.0),
            c.load_cell(KIT, 0.0, 0.0),
            c.plant_state(KIT, self.plant.state, 0.0),
        )
        own, guarded = self.own, self.guarded
        reliable = True if self.lockstep else None  # lockstep: nothing may be lost
        sensor = to_qos(c.SENSOR_QOS, reliable=reliable)
        self.pub_joint = own(self.create_publisher(JointState, "joint_states", sensor))
        self.pub_load = own(self.create_publisher(WrenchStamped, "load_cell", sensor))
        self.pub_state = own(self.create_publisher(JointState, "plant_state", to_qos(c.STATE_QOS)))
        inputs = to_qos(c.COMMAND_QOS, reliable=reliable, depth=COMMAND_DEPTH)
        for topic, msg_type, on_bytes in (
            ("voltage_command", Float64MultiArray, self._on_command),
            ("external_force", WrenchStamped, self._on_force),
        ):
            handler = guarded(self._period_first(on_bytes))
            own(subscribe_raw(self, msg_type, topic, inputs, handler, self.intake[topic]))
        own(self.create_service(Trigger, "~/reset", guarded(self._on_reset)))
        own(self.create_service(Trigger, "~/clear_fault", guarded(self._on_clear_fault)))
        self._acked: dict[str, int] = {}  # acknowledging reader -> last period [ns]
        if p.acknowledging_readers:
            ack = to_qos(c.ACK_QOS)
            own(self.create_subscription(Header, c.READER_ACK_TOPIC, guarded(self._on_ack), ack))
        n = p.start_subscribers
        self.gate = StartGate(
            self,
            [(self.pub_joint, n), (self.pub_load, n), (self.pub_state, n - 1)],
            extra=self._inputs_published,
        ) if (self.lockstep or p.start_gate or p.acknowledging_readers) else None  # fmt: skip
        if self.lockstep:
            clock = to_qos(c.COMMAND_QOS, reliable=True)
            self.pub_clock = own(self.create_publisher(Clock, "/clock", clock))
            self._epoch = 0.0
            self._phase = Phase.START
            self._forces: dict[int, float] = {}
            self._since = time.monotonic()
            own(self.create_timer(0.01, guarded(self._lockstep_watch)))
        else:
            self._restart_clock()
            if p.realtime_schedule == "deadline":  # run_node's spin calls it on time
                self.paced = Pacer(self.period, guarded(self._tick))
            else:
                own(self.create_timer(self.period, guarded(self._tick)))
        self.get_logger().info(
            f"plant configured: {p.time_mode}, sensor {p.sensor_rate_hz:g} Hz, "
            f"physics {p.physics_rate_hz:g} Hz, m = {p.mass:g} kg"
        )

    def _activate(self) -> None:
        """Commands are applied from now on; the first activate starts the model's time."""
        if not self.running and not self.lockstep and (self.gate is None):
            self._restart_clock()  # period 0 is due now (a gate restarts it when it opens)
        self.running = True
        self.accepting = True

    def _deactivate(self) -> None:
        """The safe state: commands refused, both supplies ramp to 0 V, time goes on."""
        self.accepting = False
        for supply in self.model.supplies:
            supply.ramp_down()  # the watchdog's ramp: min(ramp rate, slew rate)
        self._publish_diagnostics()

    def _safe_stop(self) -> None:
        """Both supplies off at once (0 V, as a trip does): shutdown and error processing."""
        self.accepting = False
        for supply in self.model.supplies:
            supply.cut()

    def _release(self) -> None:
        self.running = self.accepting = False
        self.paced = None
        self.plant = None

    # --- inputs ----------------------------------------------------------------------------

    def _period_first(self, on_bytes: Callable[[bytes], None]) -> Callable[[bytes], None]:
        """``on_bytes`` after the period, if that is overdue by PERIOD_FIRST: the executor
        takes a burst of messages (a flood's 8 MB ones, 5-25 ms each to take) in one event,
        and the period must not wait for the whole burst (RELIABILITY.md, entry 30). A
        command that waited while this thread was held up for less (a busy core) is still
        applied first, as before: it came in time; the plant was late."""

        @functools.wraps(on_bytes)
        def call(data: bytes) -> None:
            if self.paced is not None:
                self.paced.run_due(grace=PERIOD_FIRST)
            on_bytes(data)

        return call

    def _on_command(self, data: bytes) -> None:
        intake = self.intake["voltage_command"]
        try:
            values = cdr.float_array("voltage_command", data)
        except cdr.ShapeError as err:
            self._reject(intake, "shape", f"Float64MultiArray of {len(data)} bytes: {err}")
        else:
            if len(values) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in values):
                self._reject(intake, "value", f"{cdr.describe_values(values)}: need [V1, V2], "
                             "finite and >= 0")  # fmt: skip
            elif not self.accepting:  # inactive: the safe state holds
                self.counts["ignored"] += 1
            else:
                verdicts = self.model.command(values[0], values[1])
                self.counts["commands"] += 1
                self._commanded = True
                if any(v.rejected for v in verdicts):
                    self._reject(intake, "supply",
                                 f"refused: {verdicts[0].value}, {verdicts[1].value}")  # fmt: skip
        if self.lockstep and self._phase is Phase.COMMAND:
            self._lockstep_advance()

    def _reject(self, intake: TopicIntake, reason: str, why: str) -> None:
        """Count and report a refused input; the last valid command or force is held."""
        self.counts["rejected"] += 1
        self.last_reject = f"{intake.topic} {why}"[:200]
        self.refusals.refuse(intake, reason, f"{why} (holding the last valid input)")
        self._publish_diagnostics_on_change()

    def _on_force(self, data: bytes) -> None:
        intake = self.intake["external_force"]
        try:
            msg = cdr.wrench_stamped("external_force", data)
        except cdr.ShapeError as err:
            self._reject(intake, "shape", f"WrenchStamped of {len(data)} bytes: {err}")
            return
        force = msg.value
        if not abs(force) <= FORCE_LIMIT:
            self._reject(intake, "value", f"{force!r} N: not finite or beyond "
                         f"+-{FORCE_LIMIT:g} N")  # fmt: skip
            return
        if self.lockstep and self.cfg.current.lockstep_sync_inputs:
            self._forces[round(msg.t * 1e9)] = force
            if self._phase is Phase.INPUT:
                self._lockstep_measure()
            return
        self.model.set_inputs(external_force=force)

    def _on_params(self, params: PlantNodeParams) -> None:
        if self.plant is not None:  # (unconfigured: the next configure takes it)
            self.plant.environment = Environment(params.environment)

    def _on_reset(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        """At rest, supplies off, model time 0; real time: the grid restarts now. Lockstep:
        /clock goes back to 0 (with lockstep_sync_inputs the next period waits for an
        external_force stamped 0: README, plant)."""
        self.model.reset()
        if not self.lockstep:
            self._restart_clock()
        res.success, res.message = True, "plant reset: at rest, supplies off"
        return res

    def _on_clear_fault(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        faults = self.model.state.faults
        self.model.clear_faults()
        res.success = True
        res.message = "cleared: " + "; ".join(faults) if faults else "no fault latched"
        self._publish_diagnostics_on_change()
        return res

    def _inputs_published(self) -> bool:
        """A voltage_command publisher exists (and an external_force one when synchronised),
        and every acknowledging reader said it is ready."""
        p = self.cfg.current
        sync = self.lockstep and p.lockstep_sync_inputs
        return (
            self.count_publishers("voltage_command") > 0
            and (not sync or self.count_publishers("external_force") > 0)
            and len(self._acked) >= p.acknowledging_readers
        )

    # --- real time -------------------------------------------------------------------------

    def _restart_clock(self) -> None:
        """Period 0 is due now, stamped ROS time = epoch + k T. The grid is set half a period
        back, so that a tick's lateness (a fraction of a period) never shifts which period
        is due: each tick publishes one period, not two and then none."""
        self._start, self._k = time.monotonic() - 0.5 * self.period, -1
        self._epoch = self.get_clock().now().nanoseconds * 1e-9 - 0.5 * self.period

    def _tick(self) -> None:
        if not self.running:
            return
        if self.gate is not None and self.gate.waited is None:
            if not self.gate.open():
                return
            self._restart_clock()
        due = math.floor((time.monotonic() - self._start) / self.period)
        behind = due - self._k
        limit = max(round(MAX_CATCH_UP / self.period), 1)
        if behind > limit:  # a stall: the periods beyond the catch-up are dropped (not
            self.counts["overruns"] += 1  # simulated; their stamps are skipped, so that
            self.periods["missed"] += behind - limit  # epoch + k T stays the deadline)
            self._k += behind - limit
        while self._k < due:
            if self._k >= 0:  # period k measures the state at t_k: t_0 is the initial one
                self.model.step(self.period)
            self._k += 1
            self._publish_measurement(self._epoch + self._k * self.period)
            if self.periods["published"] == self._periods_to_run:
                self._finish_run()
                return

    def _finish_run(self) -> None:
        self.get_logger().info(f"stop_after: model time {self.model.t:.6g} s reached, stopping")
        request_stop()

    # --- lockstep --------------------------------------------------------------------------

    @property
    def _k_ns(self) -> int:
        return round(self.model.t * 1e9)

    def _lockstep_watch(self) -> None:
        """Start once the controller (and the input player, and the acknowledging readers)
        listen; resend a tick that may have been missed; complain when a period takes long."""
        if self._phase is Phase.START:
            if self.running and self.gate is not None and self.gate.open():
                self.get_logger().info("lockstep: controller found, starting the clock")
                self._lockstep_period()
            return
        waited = time.monotonic() - self._since
        if self._phase is Phase.INPUT and waited > 0.2:
            self._publish_clock()
        if waited > self.cfg.current.lockstep_timeout:
            self.get_logger().error(
                f"lockstep: waiting for {self._phase.value} at t = {self.model.t:.3f} s",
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
            self._phase = Phase.INPUT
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
            self.model.set_inputs(external_force=self._forces.pop(ns))
            for old in [k for k in self._forces if k < ns]:
                del self._forces[old]
        self._phase = Phase.COMMAND
        self._publish_measurement(self.model.t)

    def _lockstep_advance(self) -> None:
        if self.periods["published"] == self._periods_to_run:
            self._phase = Phase.DONE
            self._finish_run()
            return
        self.model.step(self.period)
        if self._acks_behind():
            self._phase = Phase.ACK
            self._since = time.monotonic()
            return
        self._lockstep_period()

    def _acks_behind(self) -> bool:
        """Whether fewer than acknowledging_readers have acknowledged the period
        lockstep_window before the next one (period t_k + T - W T)."""
        p = self.cfg.current
        if not p.acknowledging_readers:
            return False
        needed = round((self.model.t - p.lockstep_window * self.period) * 1e9)
        if needed < 0:  # the first lockstep_window periods run ahead of any acknowledgement
            return False
        return sum(ns >= needed for ns in self._acked.values()) < p.acknowledging_readers

    def _on_ack(self, msg: Header) -> None:
        ns = msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec
        self._acked[msg.frame_id] = max(ns, self._acked.get(msg.frame_id, -1))
        if self.lockstep and self._phase is Phase.ACK and not self._acks_behind():
            self._lockstep_period()

    # --- outputs ---------------------------------------------------------------------------

    def _publish_measurement(self, t: float) -> None:
        """joint_states first (the controller steps on it), then load_cell and plant_state,
        stamped t (ROS time in real time, the model time in lockstep); the messages are
        built once and refilled (building one costs ~10 us)."""
        m = self.model.measure()
        joint, load, state = self._msgs
        c.set_stamp(joint, t)
        joint.position[0] = m.delta
        self.pub_joint.publish(joint)
        c.set_stamp(load, t)
        load.wrench.force.z = m.force
        self.pub_load.publish(load)
        c.set_stamp(state, t)
        state.position = c.plant_state_values(self.model.state)
        self.pub_state.publish(state)
        self.periods["published"] += 1
        if not self._commanded and self.counts["commands"] and self.accepting:
            self.periods["without_command"] += 1
        self._commanded = False
        self._publish_diagnostics_on_change()

    def _statuses(self, final: bool = False) -> list[DiagnosticStatus]:
        """lifecycle, supply1, supply2, commands (while configured) and traffic."""
        out = [self.lifecycle_status()]
        if self.plant is not None:
            out += self._model_statuses()
        out.append(self._traffic_status(final))
        return out

    def _model_statuses(self) -> list[DiagnosticStatus]:
        s = self.model.state
        hw = self.get_namespace()
        name = self.get_fully_qualified_name()
        out = []
        for i, supply in enumerate(self.model.supplies, start=1):
            if supply.fault:
                level, msg = ERROR, supply.fault
            elif not self.accepting:
                level, msg = WARN, f"{self.lifecycle_state}: output ramped to 0 V, commands " \
                    "refused"  # fmt: skip
            elif supply.watchdog_active:
                level, msg = WARN, "watchdog: no fresh command, output ramped to 0 V"
            else:
                level, msg = OK, "ok"
            out.append(diagnostic(f"{name}: supply{i}", level, msg, {
                "kind": "supply", "voltage_V": f"{s.voltage[i - 1]:.1f}",
                "command_V": f"{s.command[i - 1]:.1f}", "field_V_per_m": f"{s.field[i - 1]:.4g}",
            }, hw))  # fmt: skip
        level = WARN if self.counts["rejected"] else OK
        out.append(diagnostic(f"{name}: commands", level, self.last_reject or "ok",
                              {"kind": "refused", **self.counts}, hw))  # fmt: skip
        return out

    def _traffic_status(self, final: bool = False) -> DiagnosticStatus:
        """Periods published and missed, messages published, inputs received and lost."""
        missed = self.periods["missed"]
        extra: dict[str, object] = {f"periods_{k}": v for k, v in self.periods.items()}
        if self.gate is not None and self.gate.waited is not None:
            extra["start_gate_wait_s"] = f"{self.gate.waited:.3f}"
        return traffic_status(
            self, dict.fromkeys(OUTPUTS, self.periods["published"]), self.intake, extra=extra,
            problems=[f"{missed} periods missed"] if missed else [], final=final,
        )  # fmt: skip

    def _levels(self) -> tuple[int, ...]:
        supplies = () if self.plant is None else tuple(
            2 if s.fault else 1 if s.watchdog_active else 0 for s in self.plant.supplies
        )  # fmt: skip
        return (*supplies, 1 if self.counts["rejected"] else 0)

    def _publish_diagnostics(self, final: bool = False) -> None:
        self._last_levels = self._levels()
        self.refusals.flush()
        self.pub_diag.publish(diagnostic_array(self, self._statuses(final)))

    def _publish_diagnostics_on_change(self) -> None:
        if self._levels() != self._last_levels:
            self._publish_diagnostics()

    def _summary(self) -> str:
        """The exit line: periods, commands, losses."""
        p = self.periods
        lost = {t: x.gaps.lost for t, x in self.intake.items() if x.gaps.lost}
        return (
            f"{p['published']} periods published, {p['missed']} missed, "
            f"{p['without_command']} without a fresh command; {self.counts['commands']} "
            f"commands, {self.counts['rejected']} refused, {self.counts['ignored']} ignored "
            f"while inactive, lost {lost or 0}"
        )


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``plant``."""
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
