"""``controller``: observer + impedance law + DOB as a ROS 2 node.

Subscribes joint_states and load_cell (raw: each message's shape is checked on its serialised
bytes before it is read, deva_ros.cdr; with start_gate only once voltage_command and
controller_state have their readers) and runs one control period on each measurement: in
real time on each joint_states with the latest load-cell force, in lockstep on each pair with
equal stamps. The plant publishes both together at the sensor rate (1 kHz by default), so the
control rate is the sensor rate, no timer of its own adds jitter, and the observer integrates
over the measured interval between stamps.
Publishes voltage_command, controller_state and /diagnostics. The reference comes on
`reference` (one point: a setpoint; several points with time_from_start: a trajectory that
is interpolated), the impedance on `impedance` [S_d, b] and as parameters S_d, b. Parameters
S_d, b, dob_gain (L), admissibility, u_min, dob_enabled change at run time, validated.
Service ~/enable (std_srvs/SetBool): disabled commands 0 V (until ~/enable true or the
parameter enabled is set; a run-time change of another parameter leaves it disabled).

Safety: measurements older than stale_timeout (real time) make it command 0 V and report;
the 0 V holds until a measurement stamped within stale_timeout of now comes in (older ones,
which waited in a queue, are refused and counted);
non-finite measurements or references and references beyond the travel limit are handled by
the controller (see deva_ros.control.controller); a joint_states without a position for
'deva_output' is not a measurement (refused, no period).

A managed node (lifecycle_msgs; deva_ros.nodes.common.ManagedNode): unconfigured, nothing but
/diagnostics is published; configure builds the controller (its compiled kernels loaded), the
publishers, the setpoint subscriptions and ~/enable, and fails (unconfigured; with autostart:
exit 2) when the stability check predicts that S_d, b diverge, unless allow_unstable;
activate subscribes the measurements (through the start gate, the first time) and computes
and publishes a command per measurement; deactivate and error processing command 0 V once
and stop (measurements are ignored, counted); shutdown stops the commands (the plant's
watchdog ramps to 0 V); cleanup, shutdown and error processing release everything.

Long because: the node's lifecycle, its measurement pairing and its staleness safety share one
state.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from deva_ros import cdr
from deva_ros import contract as c
from deva_ros.config_files import with_overrides
from deva_ros.control import margins
from deva_ros.control.controller import Controller, ControllerState, Impedance, Reference
from deva_ros.control.trajectory import Trajectory, TrajectoryPoint
from deva_ros.errors import ConfigError
from deva_ros.node_params import ControllerNodeParams
from deva_ros.nodes.common import (
    ERROR,
    OK,
    WARN,
    ManagedNode,
    Parameters,
    StartGate,
    diagnostic,
    diagnostic_array,
    run_node,
    steady_timer,
    to_qos,
    traffic_status,
)
from deva_ros.nodes.intake import RefusalLog, TopicIntake, subscribe_raw
from deva_ros.physics.plant import Measurement

KIT = c.RclpyKit()
RUNTIME = ("S_d", "b", "dob_gain", "admissibility", "u_min", "dob_enabled", "enabled")
INPUTS = ("joint_states", "load_cell", "reference", "impedance")
SETPOINTS = ("reference", "impedance")
# the measurement readers' queue: 50 ms at 1 kHz. With the contract's 5, a flood of 2.4 MB
# messages on joint_states (their fragments share the reader's history) overwrote 99-166 of the
# plant's measurements in 3 s, a period lost each (the controller at 96-97 % of its periods);
# with 50, none (100 %)
MEASUREMENT_DEPTH = 50


class ControllerNode(ManagedNode):
    """Impedance controller: ``ros2 run deva_ros controller [--ros-args --params-file ...]``."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("controller", **kwargs)
        self.cfg = Parameters(
            self, ControllerNodeParams(), mutable=lambda k: k in RUNTIME, on_change=self._on_params
        )
        self.controller: Controller | None = None  # built on configure
        self.gate: StartGate | None = None
        self.active = False  # a command per measurement
        self.enabled = self.cfg.current.enabled
        self._enabled_set = False  # the parameter change being made sets `enabled`
        self._stale = False
        self.last_state: ControllerState | None = None
        self._reset_counts()
        self.pub_diag = self.create_publisher(DiagnosticArray, c.DIAGNOSTICS_TOPIC, 10)
        self.add_on_set_parameters_callback(self._check_params)  # (runs before cfg's)
        self.create_timer(1.0, self.guarded(self._publish_diagnostics))

    @property
    def model(self) -> Controller:
        """The controller, for what runs only while it is configured (callbacks, timers)."""
        if self.controller is None:
            raise RuntimeError("the controller is not configured")
        return self.controller

    def _reset_counts(self) -> None:
        """The counts of one configuration (kept after its release for the final report)."""
        self.steps = 0
        self.ignored = 0  # measurements while inactive
        self.published = dict.fromkeys(("voltage_command", "controller_state"), 0)
        lockstep = self.cfg.current.time_mode == "lockstep"
        self.intake = {  # real time: a setpoint supersedes the last (depth 1, latched)
            topic: TopicIntake(topic, latest_only=topic in SETPOINTS and not lockstep)
            for topic in INPUTS
        }
        self.refusals = RefusalLog(self.get_logger().error)
        self._last_refusal = ""
        self._refusal_reported: float | None = None  # monotonic [s]
        self.unstable_refused = 0  # impedances refused by the stability check
        self._last_unstable = ""  # the last refusal's reason (kept in /diagnostics values)
        self._refusing = False  # the last impedance asked for was refused (status WARN)

    # --- lifecycle -------------------------------------------------------------------------

    def _configure(self) -> None:
        """The controller (its compiled kernels loaded), the publishers, the setpoint
        subscriptions, ~/enable and the stale check; the measurements come on activate. An
        S_d, b the stability check predicts divergent is refused (ConfigError: the transition
        fails, the node stays unconfigured) unless allow_unstable."""
        p: ControllerNodeParams = self.cfg.current
        if p.observer == "exact":
            raise ConfigError("observer: 'exact' needs the plant's ground truth (offline only)")
        self._margins = margins.MarginCache(p, p.supply_bandwidth_hz)  # of self.cfg.current
        start = self._margin(p, p.S_d, p.b)
        if not start.stable and not p.allow_unstable:
            raise ConfigError(f"S_d, b: refused, the loop would diverge: {start.text}")
        self.controller = Controller(p)
        for k in range(2):  # load the compiled kernels now, not in the first control periods
            self.controller.step(Measurement(k * p.period, 0.0, 0.0), Reference(0.0),
                                 Impedance(p.S_d, p.b))  # fmt: skip
        self.controller.reset()
        self.enabled = p.enabled
        self.lockstep = p.time_mode == "lockstep"
        self.trajectory = Trajectory([TrajectoryPoint(0.0, 0.0)])
        self.impedance = Impedance(p.S_d, p.b)
        self._references: dict[int, Reference] = {}  # lockstep: setpoints by stamp
        self._impedances: deque[Impedance] = deque()  # lockstep: one per period
        self._clear_measurements()
        self.last_state = None
        self._reset_counts()
        self._cmd_msg = c.voltage_command(KIT, 0.0, 0.0)
        self._state_msg: JointState | None = None  # built on the first period
        own, guarded = self.own, self.guarded
        reliable = True if self.lockstep else None
        command = to_qos(c.COMMAND_QOS, reliable=reliable)
        self.pub_cmd = own(self.create_publisher(Float64MultiArray, "voltage_command", command))
        state = to_qos(c.STATE_QOS)
        self.pub_state = own(self.create_publisher(JointState, "controller_state", state))
        setpoint = to_qos(c.SETPOINT_QOS, reliable=reliable)  # lockstep: inputs sent ahead
        for topic, msg_type, on_bytes in (
            ("reference", JointTrajectory, self._on_reference),
            ("impedance", Float64MultiArray, self._on_impedance),
        ):
            own(subscribe_raw(self, msg_type, topic, setpoint, guarded(on_bytes),
                              self.intake[topic]))  # fmt: skip
        own(self.create_service(SetBool, "~/enable", guarded(self._on_enable)))
        self._measuring = False  # the measurement subscriptions exist
        self.gate = None
        if p.start_gate:  # the measurements are subscribed once the outputs have readers
            n = p.start_subscribers
            self.gate = StartGate(self, [(self.pub_cmd, n), (self.pub_state, n - 1)])
        if not self.lockstep:
            own(self.create_timer(min(p.stale_timeout / 2.0, 0.01), guarded(self._check_stale)))
        self.get_logger().info(
            f"controller configured: {p.time_mode}, S_d = {p.S_d:g} N/m, b = {p.b:g} N s/m, "
            f"{p.admissibility}, DOB {'on' if p.dob_enabled else 'off'}"
        )

    def _clear_measurements(self) -> None:
        self._force: float | None = None  # N, latest load-cell reading
        self._joint: dict[int, float] = {}  # lockstep: stamp ns -> delta, awaiting its force
        self._load: dict[int, float] = {}  # stamp ns -> force
        self._last_measurement_ns: int | None = None
        self._stale = False

    def _activate(self) -> None:
        """A command per measurement from now on, with fresh estimates; the first time, the
        measurements are subscribed (once the outputs have their readers: start gate)."""
        self.model.reset()
        self._clear_measurements()
        self.active = True
        if self._measuring:
            return
        if self.gate is not None:
            self._gate_timer = self.own(steady_timer(self, 0.01, self.guarded(self._open_gate)))
        else:
            self._subscribe_measurements()

    def _deactivate(self) -> None:
        """0 V once, then nothing: measurements are ignored (counted) until activate."""
        self._safe_stop()
        self._publish_diagnostics()

    def _safe_stop(self) -> None:
        """An active controller commands 0 V and stops (deactivate, error processing)."""
        if self.active:
            self._publish_command(0.0, 0.0)
        self.active = False

    def _halt(self) -> None:
        """Shutdown: the commands stop, without a last one (in lockstep a command is a
        period of the plant's clock); the plant's watchdog ramps its supplies to 0 V, as
        when any controller stops."""
        self.active = False

    def _release(self) -> None:
        self.controller = None
        self._measuring = False

    def _subscribe_measurements(self) -> None:
        # measurements that arrive bunched (the plant catching up after a stall, this process
        # held off a core) are each a period, in order (the observer sees every sample), and
        # the last command, from the newest, holds; MEASUREMENT_DEPTH keeps them
        sensor = to_qos(c.SENSOR_QOS, reliable=True if self.lockstep else None,
                        depth=MEASUREMENT_DEPTH)  # fmt: skip
        for topic, msg_type, on_bytes in (
            ("joint_states", JointState, self._on_joint),
            ("load_cell", WrenchStamped, self._on_load),
        ):
            self.own(subscribe_raw(self, msg_type, topic, sensor, self.guarded(on_bytes),
                                   self.intake[topic]))  # fmt: skip
        self._measuring = True

    def _open_gate(self) -> None:
        if self.gate is not None and self.gate.open():
            self._gate_timer.cancel()
            self.destroy_owned(self._gate_timer)
            self._subscribe_measurements()

    @property
    def refused(self) -> dict[str, int]:
        """Malformed setpoint messages refused so far, per topic."""
        return {t: sum(self.intake[t].refused.values()) for t in SETPOINTS}

    # --- parameters and services -----------------------------------------------------------

    def _margin(self, p: ControllerNodeParams, S_d: float, b: float) -> margins.Margin:
        """The stability check of impedance (S_d, b) with the model p (margins.MarginCache:
        kept for the current parameters, bounded)."""
        if p is not self.cfg.current:
            return margins.MarginCache(p, p.supply_bandwidth_hz, size=2)(S_d, b)
        return self._margins(S_d, b)

    def _stable(self, p: ControllerNodeParams, S_d: float, b: float) -> str:
        """'' when impedance (S_d, b) passes the stability check (or allow_unstable), else
        the reason; a small margin is logged as a warning."""
        if not (math.isfinite(S_d) and math.isfinite(b) and min(S_d, b) >= 0.0):
            return ""  # (refused by the controller, with its own reason)
        margin = self._margin(p, S_d, b)
        if margin.small:
            self.get_logger().warning(margin.text, throttle_duration_sec=5.0)
        if margin.stable or p.allow_unstable:
            self._refusing = False
            return ""
        self.unstable_refused += 1
        self._refusing = True
        self._last_unstable = f"S_d = {S_d:g}, b = {b:g} refused: the loop would diverge: " + (
            margin.text)  # fmt: skip
        return self._last_unstable

    def _check_params(self, changes: list[Parameter]) -> SetParametersResult:
        """A parameter change is refused with the reason when the stability check predicts
        the loop with the new parameters diverges; the last valid ones stay in force."""
        updates = {p.name: p.value for p in changes if p.name in self.cfg.specs}
        self._enabled_set = "enabled" in updates  # (else ~/enable's state stays: _on_params)
        if not updates:
            return SetParametersResult(successful=True)
        try:
            candidate = with_overrides(self.cfg.current, updates)
        except ConfigError:
            return SetParametersResult(successful=True)  # (cfg refuses it, with the reason)
        if candidate == self.cfg.current:
            return SetParametersResult(successful=True)
        reason = self._stable(candidate, candidate.S_d, candidate.b)
        if reason:
            self.get_logger().error(reason)
            self._publish_diagnostics()
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_params(self, params: ControllerNodeParams) -> None:
        if self.controller is None:  # (unconfigured: the next configure takes them)
            return
        old = self.controller.params
        self._margins = margins.MarginCache(params, params.supply_bandwidth_hz)
        self.controller.reconfigure(params)
        if (params.S_d, params.b) != (old.S_d, old.b):
            self.impedance = Impedance(params.S_d, params.b)
        if self._enabled_set:  # only a change of `enabled` itself overrides ~/enable
            self.enabled = params.enabled

    def _on_enable(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        self.enabled = bool(req.data)
        if not self.enabled and self.active:
            self._publish_command(0.0, 0.0)
        res.success, res.message = True, "enabled" if self.enabled else "disabled: 0 V"
        return res

    # --- inputs ----------------------------------------------------------------------------

    def _on_reference(self, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        try:
            stamp, names, raw_points = cdr.trajectory(data)
        except cdr.ShapeError as err:
            self._refuse("reference", f"JointTrajectory of {len(data)} bytes: {err}", "shape")
            return
        try:
            points = c.trajectory_samples(stamp, names, raw_points, now)
            if self.lockstep and self.cfg.current.lockstep_sync_setpoints:
                t, delta, vel, acc = points[0]
                self._references[round(t * 1e9)] = Reference(delta, vel, acc)
                self._try_lockstep()
                return
            self.trajectory = Trajectory([TrajectoryPoint(*pt) for pt in points])
        except ValueError as err:
            self._refuse("reference", str(err).removeprefix("reference: "))

    def _on_impedance(self, data: bytes) -> None:
        try:
            values = cdr.float_array("impedance", data)
        except cdr.ShapeError as err:
            self._refuse("impedance", f"Float64MultiArray of {len(data)} bytes: {err}", "shape")
            return
        if len(values) != 2:
            self._refuse("impedance", f"need [S_d, b], got {cdr.describe_values(values)}")
            return
        impedance = Impedance(values[0], values[1])  # validated by the controller
        reason = self._stable(self.cfg.current, impedance.S_d, impedance.b)
        sync = self.lockstep and self.cfg.current.lockstep_sync_setpoints
        if reason:  # the last valid impedance stays in force (lockstep: the last queued)
            self._refuse("impedance", reason, "unstable")
            impedance = self._impedances[-1] if sync and self._impedances else self.impedance
        if sync:
            self._impedances.append(impedance)
            self._try_lockstep()
        else:
            self.impedance = impedance

    def _on_joint(self, data: bytes) -> None:
        if not self.active:
            self.ignored += 1
            return
        try:
            t, delta = cdr.joint_states(data)
        except cdr.ForeignJointError as err:
            self._refuse("joint_states", str(err))
            return
        except cdr.ShapeError as err:
            self._refuse("joint_states", f"JointState of {len(data)} bytes: {err}", "shape")
            return
        if not self.lockstep:  # real time: step on each position with the latest load cell
            if self._stale and self._too_old(t):
                return
            if self._force is not None:
                measurement = Measurement(t, delta, self._force)
                self._step(measurement, self.trajectory.sample(t), self.impedance)
            return
        ns = round(t * 1e9)
        self._joint[ns] = delta
        self._pair(ns)

    def _on_load(self, data: bytes) -> None:
        if not self.active:
            self.ignored += 1
            return
        try:
            t, self._force = cdr.wrench_stamped("load_cell", data)
        except cdr.ShapeError as err:
            self._refuse("load_cell", f"WrenchStamped of {len(data)} bytes: {err}", "shape")
            return
        if self.lockstep:
            ns = round(t * 1e9)
            self._load[ns] = self._force
            self._pair(ns)

    def _too_old(self, t: float) -> bool:
        """Stale: a measurement stamped more than stale_timeout ago (one that waited in a
        queue while the loop was starved, then came in after the 0 V) is refused, counted,
        so that only a fresh one ends the 0 V hold."""
        timeout = self.cfg.current.stale_timeout
        age = self.get_clock().now().nanoseconds * 1e-9 - t
        if age <= timeout:
            return False
        self._refuse("joint_states", f"stamped {age * 1e3:.0f} ms ago while stale "
                     f"(> {timeout * 1e3:g} ms): 0 V held", "stale")  # fmt: skip
        return True

    def _pair(self, ns: int) -> None:
        """Lockstep: step when joint_states and load_cell of one stamp are both in (reliable
        QoS: none is lost)."""
        if self.cfg.current.lockstep_sync_setpoints:
            self._try_lockstep()
        elif ns in self._joint and ns in self._load:
            measurement = Measurement(ns * 1e-9, self._joint.pop(ns), self._load.pop(ns))
            self._step(measurement, self.trajectory.sample(measurement.t), self.impedance)

    def _try_lockstep(self) -> None:
        """Lockstep with setpoints: step period k once its measurement, its reference and
        its impedance message are all in."""
        ready = sorted(set(self._joint) & set(self._load))
        if not ready or not self._impedances:
            return
        ns = ready[0]
        if ns not in self._references:
            return
        measurement = Measurement(ns * 1e-9, self._joint.pop(ns), self._load.pop(ns))
        self.impedance = self._impedances.popleft()
        self._step(measurement, self._references.pop(ns), self.impedance)

    def _refuse(self, what: str, reason: str, kind: str = "value") -> None:
        """Count a malformed input message, log it (bounded, summarised at most once per
        second) and report it (at most 10/s)."""
        self.refusals.refuse(self.intake[what], kind, reason)
        self._last_refusal = f"{what}: {reason}"[:200]
        now = time.monotonic()  # (not the ROS clock: sim time may start at 0 or jump back)
        if self._refusal_reported is None or now - self._refusal_reported >= 0.1:
            self._refusal_reported = now
            self._publish_diagnostics()

    # --- the period ------------------------------------------------------------------------

    def _step(self, measurement: Measurement, reference: Reference, impedance: Impedance) -> None:
        self._last_measurement_ns = self.get_clock().now().nanoseconds
        was_stale, self._stale = self._stale, False
        (v1, v2), state = self.model.step(measurement, reference, impedance, enabled=self.enabled)
        self._publish_command(v1, v2)
        if self._state_msg is None:
            self._state_msg = c.controller_state(KIT, state)
        else:  # refilled: building one costs ~15 us
            c.set_stamp(self._state_msg, state.t)
            self._state_msg.position = c.controller_state_values(state)
        self.pub_state.publish(self._state_msg)
        self.published["controller_state"] += 1
        self.steps += 1
        previous, self.last_state = self.last_state, state
        changed = previous is None or (previous.fault, previous.infeasible) != (
            state.fault,
            state.infeasible,
        )
        if changed or was_stale:  # on change: a fault, infeasibility, stale -> fresh again
            self._publish_diagnostics()

    def _publish_command(self, v1: float, v2: float) -> None:
        self._cmd_msg.data = (v1, v2)  # the message is refilled, not rebuilt
        self.pub_cmd.publish(self._cmd_msg)
        self.published["voltage_command"] += 1

    def _check_stale(self) -> None:
        if not self.active:
            return
        now = self.get_clock().now().nanoseconds
        last = self._last_measurement_ns
        timeout = self.cfg.current.stale_timeout
        if last is not None and not self._stale and (now - last) * 1e-9 > timeout:
            self._stale = True  # (after a gap of MAX_GAP periods the estimates restart)
            self._publish_command(0.0, 0.0)
            self.get_logger().error(f"measurements stale (> {timeout * 1e3:g} ms): 0 V commanded")
            self._publish_diagnostics()

    # --- diagnostics -----------------------------------------------------------------------

    def _publish_diagnostics(self, final: bool = False) -> None:
        s = self.last_state
        name = f"{self.get_fully_qualified_name()}: control"
        if not self.active:
            level, msg = WARN, f"{self.lifecycle_state}: no command (0 V since deactivate)"
        elif self._stale:
            level, msg = ERROR, "measurements stale: 0 V commanded"
        elif not self.enabled:
            level, msg = WARN, "disabled: 0 V commanded"
        elif s is not None and s.fault:
            level, msg = WARN, s.fault
        elif s is not None and s.infeasible:
            level, msg = WARN, "no admissible input: saturated"
        else:
            level, msg = OK, "ok"
        values: dict[str, object] = {"periods": self.steps, "enabled": self.enabled}
        if s is not None:
            values |= {
                "S_d": s.S_d,
                "S_c": f"{s.S_c:.3f}",
                "stiffness_raised": s.S_c > s.S_d * (1 + 1e-9),
                "infeasible": s.infeasible,
                "e_m": f"{s.e:.6g}" if math.isfinite(s.e) else "nan",
            }
        values["unstable_refused"] = self.unstable_refused
        if self._last_unstable:
            values["last_unstable_refused"] = self._last_unstable
            if level == OK and self._refusing:  # until a later impedance is accepted
                level, msg = WARN, self._last_unstable
        values["kind"] = "control"
        status = diagnostic(name, level, msg, values, self.get_namespace())
        self.refusals.flush()
        statuses = [self.lifecycle_status(), status, self._setpoints_status(),
                    self._traffic_status(final)]  # fmt: skip
        self.pub_diag.publish(diagnostic_array(self, statuses))

    def _setpoints_status(self) -> DiagnosticStatus:
        """Malformed reference / impedance messages refused so far (WARN once there is one)."""
        n = sum(self.refused.values())  # (the counts are in the values: a stable message)
        message = f"setpoint messages refused; last: {self._last_refusal}" if n else "ok"
        return diagnostic(f"{self.get_fully_qualified_name()}: setpoints", WARN if n else OK,
                          message, {"kind": "refused", **self.refused},
                          self.get_namespace())  # fmt: skip

    def _traffic_status(self, final: bool = False) -> DiagnosticStatus:
        """Messages published, inputs received, lost on the way (sequence numbers), refused."""
        extra: dict[str, object] = {"periods": self.steps,
                                    "measurements_ignored_inactive": self.ignored}  # fmt: skip
        if self.gate is not None and self.gate.waited is not None:
            extra["start_gate_wait_s"] = f"{self.gate.waited:.3f}"
        refused = {t: sum(x.refused.values()) for t, x in self.intake.items() if x.refused}
        return traffic_status(self, self.published, self.intake, extra=extra, final=final,
                              problems=[f"refused {refused}"] if refused else [])  # fmt: skip

    def _summary(self) -> str:
        """The exit line: periods, messages published, inputs lost and refused."""
        lost = {t: x.gaps.lost for t, x in self.intake.items() if x.gaps.lost}
        return (f"{self.steps} periods; published {self.published}; inputs lost "
                f"{lost or 0}, refused {sum(self.refused.values())} setpoints")  # fmt: skip


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``controller``."""
    return run_node(ControllerNode, "controller", args)


if __name__ == "__main__":
    sys.exit(main())
