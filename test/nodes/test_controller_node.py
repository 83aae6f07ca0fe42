"""ControllerNode in process (the in-process node tier): built with ``parameter_overrides`` and
spun on one executor with a test node that plays the plant (joint_states, load_cell) and the
reference node (reference, impedance) and reads voltage_command, controller_state and
/diagnostics.

Each measurement is sent and its command awaited before the next (bounded waits), so the
node's commands are compared, bit for bit, with the ROS-free ``Controller`` fed the same
measurements, references and impedances: the node is the thin adapter it is meant to be.
Stale checks use a long stale_timeout except where staleness is the subject."""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

import inprocess  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from inprocess import KIT, Tier, check_covered, latched, reliable  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.control.controller import Controller, Impedance, Reference  # noqa: E402
from deva_ros.control.params import ControllerParams  # noqa: E402
from deva_ros.control.trajectory import Trajectory, TrajectoryPoint  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402
from deva_ros.nodes.controller_node import ControllerNode  # noqa: E402
from deva_ros.physics.plant import Measurement  # noqa: E402

T = 1e-3  # s, the control period (one measurement per period)
QUIET = {"stale_timeout": 30.0}  # s: no stale reaction while a test takes its time


class Loop:
    """A controller and the test node as its plant and reference node."""

    def __init__(self, tier: Tier, **params: object) -> None:
        self.tier = tier
        self.node: ControllerNode = tier.add(ControllerNode, **{**QUIET, **params})
        self.commands = tier.collect(Float64MultiArray, "voltage_command", reliable())
        self.states = tier.collect(JointState, "controller_state", to_qos(c.STATE_QOS))
        node = tier.node
        self.joint = node.create_publisher(JointState, "joint_states", reliable(10))
        self.load = node.create_publisher(WrenchStamped, "load_cell", reliable(10))
        self.reference = node.create_publisher(JointTrajectory, "reference", latched())
        self.impedance = node.create_publisher(Float64MultiArray, "impedance", latched())
        self.t0 = round(node.get_clock().now().nanoseconds * 1e-9, 3)  # s, the first stamp

    def start(self, via_service: bool = False) -> None:
        for label in ("configure", "activate"):
            ok = self.tier.change_state(self.node, label) if via_service else self.node.change(
                label)  # fmt: skip
            assert ok, label
        for pub in (self.joint, self.load, self.reference, self.impedance):
            self.tier.wait_matched(pub)
        self.tier.spin_until(lambda: self.node.pub_cmd.get_subscription_count()
                             and self.node.pub_state.get_subscription_count(),
                             "the test node's readers matched")  # fmt: skip

    def received(self, topic: str) -> int:
        return self.node.intake[topic].received

    def send(self, pub: Any, topic: str, msg: Any) -> None:
        """Publish ``msg`` and spin until the controller took it in."""
        n = self.received(topic)
        pub.publish(msg)
        self.tier.spin_until(lambda: self.received(topic) > n, f"{topic} taken in")

    def measure(self, k: int, delta: float, force: float) -> tuple[float, float]:
        """Period k (stamped t0 + k T): load_cell, then joint_states; the command it gave."""
        t = self.t0 + k * T
        self.send(self.load, "load_cell", c.load_cell(KIT, t, force))
        n = len(self.commands)
        self.joint.publish(c.joint_states(KIT, t, delta))
        self.tier.spin_until(lambda: len(self.commands) > n, f"the command of period {k}")
        return self.command()

    def command(self) -> tuple[float, float]:
        v1, v2 = self.commands[-1].data
        return float(v1), float(v2)

    def state(self) -> dict[str, float]:
        return c.vector_values(self.states[-1], c.CONTROLLER_STATE_NAMES)


class Oracle:
    """The ROS-free controller (the default parameters with ``changes``), fed what the node
    is fed."""

    def __init__(self, **changes: Any) -> None:
        self.params = dataclasses.replace(ControllerParams(), **changes)
        self.ctl = Controller(self.params)
        self.t0 = 0.0

    def step(
        self,
        t: float,
        delta: float,
        force: float,
        ref: Reference | None = None,
        imp: Impedance | None = None,
        enabled: bool = True,
    ) -> tuple[float, float]:
        p = self.params
        (v1, v2), _ = self.ctl.step(Measurement(t, delta, force), ref or Reference(0.0),
                                    imp or Impedance(p.S_d, p.b), enabled=enabled)  # fmt: skip
        return v1, v2

    def reconfigure(self, **changes: Any) -> None:
        self.params = dataclasses.replace(self.params, **changes)
        self.ctl.reconfigure(self.params)


def smoothstep(s: float) -> Any:
    """The cubic at rest at both ends from 0 to 2 mm over 1 s, s [s] into it: delta_d, its
    velocity and acceleration, as a pytest.approx of a Reference's fields."""
    d = 0.002
    return pytest.approx((d * (3 * s**2 - 2 * s**3), d * (6 * s - 6 * s**2), d * (6 - 12 * s)),
                         rel=1e-9, abs=1e-15)  # fmt: skip


def wire(t: float) -> float:
    """t [s] as the node reads it from a stamp (sec + nanosec 1e-9)."""
    return c.stamp_seconds(c.load_cell(KIT, t, 0.0))


def motion(k: int) -> tuple[float, float]:
    """(delta [m], load-cell force [N]) of period k: a 2 mm, 20 Hz motion under 0.02 N."""
    return 2e-3 * math.sin(2 * math.pi * 20.0 * k * T), 0.02


def run(loop: Loop, oracle: Oracle, ks: range, **step: Any) -> list[tuple[float, float]]:
    """Periods ``ks`` through node and oracle; each node command equals the oracle's."""
    out = []
    for k in ks:
        delta, force = motion(k)
        got = loop.measure(k, delta, force)
        want = oracle.step(wire(loop.t0 + k * T), delta, force, **step)
        assert got == want, f"period {k}: node {got}, offline {want}"
        out.append(got)
    return out


# --- joint_states, load_cell -----------------------------------------------------------------


def test_each_measurement_gives_the_offline_controllers_command(tier: Tier) -> None:
    """joint_states with the latest load_cell: one period each, its command equal to the
    offline Controller's to the bit, a controller_state per period; a joint_states before any
    load_cell gives none; a non-finite position is a measurement fault (the last output held,
    the fault reported); a position of another joint only, or an empty JointState, is not a
    measurement: refused as a value, no period; a malformed message is refused by shape."""
    loop = Loop(tier)
    loop.start()
    n = len(loop.commands)
    loop.send(loop.joint, "joint_states", c.joint_states(KIT, loop.t0 - T, 0.0))
    tier.settle()
    assert len(loop.commands) == n, "a command without a load-cell force"
    oracle = Oracle()
    out = run(loop, oracle, range(40))
    assert max(v for pair in out for v in pair) > 100.0  # (a real law, not 0 V)
    tier.spin_until(lambda: len(loop.states) >= 40, "40 controller_state")
    assert loop.state()["V1"] == out[-1][0] and loop.node.steps == 40
    n = len(loop.commands)
    loop.joint.publish(c.named_vector(KIT, loop.t0 + 40 * T, ("elbow",), (0.001,)))
    loop.joint.publish(c.named_vector(KIT, loop.t0 + 40 * T, (), ()))
    tier.spin_until(lambda: loop.node.intake["joint_states"].received == 43, "two foreign")
    assert dict(loop.node.intake["joint_states"].refused) == {"value": 2}
    assert len(loop.commands) == n and loop.node.steps == 40 and not loop.node.last_state.fault
    loop.joint.publish(c.joint_states(KIT, loop.t0 + 40 * T, math.nan))
    tier.spin_until(lambda: len(loop.commands) > n, "the command after a NaN position")
    assert loop.command() == oracle.step(wire(loop.t0 + 40 * T), math.nan, 0.02) == out[-1]
    assert loop.node.last_state is not None and "finite" in loop.node.last_state.fault
    loop.node._on_joint(b"\x00\x01\x00\x00\x07")  # (what the raw subscription hands over)
    loop.node._on_load(b"\x00\x01\x00\x00\x07")
    assert dict(loop.node.intake["joint_states"].refused) == {"value": 2, "shape": 1}
    assert dict(loop.node.intake["load_cell"].refused) == {"shape": 1}
    traffic = tier.report(loop.node, "controller: traffic")
    assert traffic["periods"] == "41" and traffic["published voltage_command"] == "41", traffic


def test_deactivate_commands_0_volts_once_and_ignores_measurements(tier: Tier) -> None:
    """Through ~/change_state: deactivate sends one 0 V command, then none (measurements
    counted as ignored, the control status WARN); activate restarts the estimates: the
    commands equal a fresh offline controller's."""
    loop = Loop(tier)
    loop.start(via_service=True)
    run(loop, Oracle(), range(10))
    assert tier.change_state(loop.node, "deactivate")
    tier.spin_until(lambda: loop.command() == (0.0, 0.0), "the 0 V command")
    n = len(loop.commands)
    for k in range(10, 15):
        delta, _ = motion(k)
        loop.send(loop.joint, "joint_states", c.joint_states(KIT, loop.t0 + k * T, delta))
    tier.spin_until(lambda: loop.node.ignored == 5, "5 joint_states ignored while inactive")
    assert len(loop.commands) == n
    status = tier.report(loop.node, "controller: control")
    assert status["level"] == "1" and status["message"].startswith("inactive"), status
    assert tier.change_state(loop.node, "activate")
    oracle = Oracle()
    run(loop, oracle, range(20, 30))


def test_lifecycle_services_report_and_refuse(tier: Tier) -> None:
    """~/get_state, ~/get_available_states, ~/get_available_transitions,
    ~/get_transition_graph, and a refused ~/change_state (inprocess)."""
    node = tier.add(ControllerNode)
    inprocess.check_lifecycle_services(tier, node)
    assert node.controller is not None  # configured by the check


# --- reference, impedance --------------------------------------------------------------------


def _trajectory(stamp: float, points: Sequence[tuple[float, float]]) -> Any:
    """A JointTrajectory stamped ``stamp`` of (time_from_start [s], delta_d [m]) points."""
    msg = c.reference(KIT, stamp, 0.0, 0.0, 0.0)
    msg.points = [JointTrajectoryPoint(
        positions=[d], velocities=[0.0], accelerations=[0.0],
        time_from_start=Duration(sec=int(s), nanosec=round((s % 1) * 1e9)))
        for s, d in points]  # fmt: skip
    return msg


def test_reference_setpoint_and_trajectory(tier: Tier) -> None:
    """A one-point reference is a setpoint from then on; a two-point trajectory (stamp + each
    time_from_start, at rest at both ends) is the cubic through them: 0 -> 2 mm over 1 s is
    d (3 s^2 - 2 s^3) with its derivatives; the commands equal the offline controller's with
    those references. A reference without a point, or for another joint, is refused, counted
    and shown in the setpoints status; the last valid one stays."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    loop.send(loop.reference, "reference", c.reference(KIT, 0.0, 0.001, 0.0, 0.0))
    run(loop, oracle, range(10), ref=Reference(0.001))
    start = loop.t0 + 9.5 * T  # a trajectory over 1 s from here: the next periods are on it
    loop.send(loop.reference, "reference", _trajectory(start, [(0.0, 0.0), (1.0, 0.002)]))
    path = Trajectory([TrajectoryPoint(wire(start), 0.0), TrajectoryPoint(wire(start) + 1.0,
                                                                          0.002)])  # fmt: skip
    for k in range(10, 20):
        ref = path.sample(wire(loop.t0 + k * T))
        assert dataclasses.astuple(ref) == smoothstep(wire(loop.t0 + k * T) - wire(start)), k
        run(loop, oracle, range(k, k + 1), ref=ref)
    before = loop.node.trajectory
    empty = c.reference(KIT, 0.0, 0.0, 0.0, 0.0)
    empty.points = []
    loop.send(loop.reference, "reference", empty)
    elbow = c.reference(KIT, 0.0, 0.001, 0.0, 0.0)
    elbow.joint_names = ["elbow"]
    loop.send(loop.reference, "reference", elbow)
    assert loop.node.trajectory is before
    assert dict(loop.node.intake["reference"].refused) == {"value": 2}
    status = tier.report(loop.node, "controller: setpoints")
    assert status["level"] == "1" and status["reference"] == "2", status
    assert "no joint named 'deva_output'" in status["message"], status


def test_impedance_message_and_its_stability_check(tier: Tier) -> None:
    """impedance [80, 20] is in force from the next period (commands = offline with it,
    controller_state S_d 80); b = 1000 N s/m (b T / m = 10: diverges) is refused by the
    stability check (counted 'unstable', control status WARN with the reason) and [80, 20]
    stays; three values are refused by shape of value."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    loop.send(loop.impedance, "impedance", c.impedance(KIT, 80.0, 20.0))
    run(loop, oracle, range(10), imp=Impedance(80.0, 20.0))
    assert loop.state()["S_d"] == 80.0 and loop.state()["b"] == 20.0
    loop.send(loop.impedance, "impedance", c.impedance(KIT, 80.0, 1000.0))
    loop.send(loop.impedance, "impedance", c.float_array(KIT, (1.0, 2.0, 3.0)))
    run(loop, oracle, range(10, 15), imp=Impedance(80.0, 20.0))
    assert dict(loop.node.intake["impedance"].refused) == {"unstable": 1, "value": 1}
    assert loop.node.unstable_refused == 1
    status = tier.report(loop.node, "controller: control")
    assert status["level"] == "1" and "b = 1000 refused: the loop would diverge" in status[
        "message"], status  # fmt: skip
    assert status["unstable_refused"] == "1"
    loop.send(loop.impedance, "impedance", c.impedance(KIT, 60.0, 15.0))
    run(loop, oracle, range(15, 20), imp=Impedance(60.0, 15.0))
    assert tier.report(loop.node, "controller: control")["level"] == "0"


# --- ~/enable --------------------------------------------------------------------------------


def test_enable_service_disables_to_0_volts_and_back(tier: Tier) -> None:
    """~/enable false: 0 V at once (answered 'disabled: 0 V'), every period 0 V while the
    estimates keep running (offline with enabled False), control status WARN; true: the
    commands are the offline controller's again."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    run(loop, oracle, range(10))
    name = f"{loop.node.get_fully_qualified_name()}/enable"
    n = len(loop.commands)
    res = tier.call(SetBool, name, SetBool.Request(data=False))
    assert res.success and res.message == "disabled: 0 V"
    tier.spin_until(lambda: len(loop.commands) > n, "the 0 V command of ~/enable false")
    assert loop.command() == (0.0, 0.0)
    assert run(loop, oracle, range(10, 20), enabled=False) == [(0.0, 0.0)] * 10
    status = tier.report(loop.node, "controller: control")
    assert status["level"] == "1" and status["message"] == "disabled: 0 V commanded", status
    res = tier.call(SetBool, name, SetBool.Request(data=True))
    assert res.success and res.message == "enabled"
    assert min(min(pair) for pair in run(loop, oracle, range(20, 30))) > 0.0


def test_a_disabled_controller_stays_disabled_through_other_parameter_changes(
    tier: Tier,
) -> None:
    """~/enable false, then S_d changed at run time: still 0 V every period (the change of
    another parameter does not re-enable it); setting the enabled parameter true does."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    run(loop, oracle, range(5))
    name = loop.node.get_fully_qualified_name()
    assert tier.call(SetBool, f"{name}/enable", SetBool.Request(data=False)).success
    assert inprocess.set_parameters(tier, name, {"S_d": 60.0}) == [""]
    oracle.reconfigure(S_d=60.0)
    assert run(loop, oracle, range(5, 10), enabled=False) == [(0.0, 0.0)] * 5
    assert inprocess.set_parameters(tier, name, {"enabled": True}) == [""]
    assert min(min(pair) for pair in run(loop, oracle, range(10, 15))) > 0.0


# --- stale measurements ----------------------------------------------------------------------


def test_stale_measurements_command_0_volts_until_a_fresh_one(tier: Tier) -> None:
    """stale_timeout 0.3 s: after the last measurement, 0 V is commanded once (not before
    0.3 s), control status ERROR; a measurement stamped 1 s ago is refused as stale (counted,
    0 V held); one stamped now ends the 0 V and the control status is OK again."""
    loop = Loop(tier, stale_timeout=0.3)
    loop.start()
    loop.t0 = round(tier.node.get_clock().now().nanoseconds * 1e-9, 3)  # stamps of now
    run(loop, Oracle(), range(3))
    last = loop.node._last_measurement_ns
    n = len(loop.commands)
    tier.spin_until(lambda: len(loop.commands) > n, "the stale 0 V command")
    waited = (loop.node.get_clock().now().nanoseconds - last) * 1e-9
    assert loop.command() == (0.0, 0.0) and waited >= 0.3, waited
    status = tier.report(loop.node, "controller: control")
    assert status["level"] == "2" and status["message"] == "measurements stale: 0 V commanded"
    now = loop.node.get_clock().now().nanoseconds * 1e-9
    loop.send(loop.load, "load_cell", c.load_cell(KIT, now - 1.0, 0.02))
    n = len(loop.commands)
    loop.send(loop.joint, "joint_states", c.joint_states(KIT, now - 1.0, 0.0))

    def stale() -> int:
        return loop.node.intake["joint_states"].refused["stale"]

    tier.spin_until(lambda: stale() == 1, "the old joint_states refused as stale")
    assert len(loop.commands) == n
    now = loop.node.get_clock().now().nanoseconds * 1e-9
    loop.send(loop.load, "load_cell", c.load_cell(KIT, now, 0.02))
    loop.send(loop.joint, "joint_states", c.joint_states(KIT, now, 0.0))
    tier.spin_until(lambda: len(loop.commands) > n, "the command of a fresh measurement")
    assert loop.command() != (0.0, 0.0)
    assert tier.report(loop.node, "controller: control")["level"] == "0"


# --- run-time parameters ---------------------------------------------------------------------


def test_impedance_parameters_take_effect_or_are_refused_with_the_reason(tier: Tier) -> None:
    """S_d and b through ~/set_parameters: the impedance in force from the next period
    (offline with it); b = 1000 is refused with the stability check's reason, counted, the
    last valid b stays; S_d = -1 is refused by its range."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    run(loop, oracle, range(5))
    name = loop.node.get_fully_qualified_name()
    assert inprocess.set_parameters(tier, name, {"S_d": 70.0, "b": 12.0}) == ["", ""]
    oracle.reconfigure(S_d=70.0, b=12.0)  # (the node reconfigures its controller)
    run(loop, oracle, range(5, 15))
    assert loop.state()["S_d"] == 70.0 and loop.node.model.params.S_d == 70.0
    (reason,) = inprocess.set_parameters(tier, name, {"b": 1000.0})
    assert "the loop would diverge" in reason and "b T / m = 10" in reason, reason
    assert loop.node.get_parameter("b").value == 12.0 and loop.node.unstable_refused == 1
    (reason,) = inprocess.set_parameters(tier, name, {"S_d": -1.0})
    assert "S_d" in reason, reason
    run(loop, oracle, range(15, 20))


@pytest.mark.parametrize(
    ("key", "value", "bad", "why"),
    [
        ("dob_enabled", True, "yes", "type"),
        ("dob_gain", 40.0, 0.0, "dob_gain"),
        ("admissibility", "stiffness", "loose", "one of"),
        ("u_min", 4.0e6, 1.0e9, "u_min"),
    ],
)
def test_law_parameters_take_effect_at_run_time(
    tier: Tier, key: str, value: object, bad: object, why: str
) -> None:
    """dob_enabled, dob_gain (L), admissibility, u_min through ~/set_parameters: the node
    reconfigures its controller keeping the estimates, as the offline Controller.reconfigure
    does (commands equal to the bit, and they differ from the unchanged law's); an invalid
    value is refused with the reason and changes nothing."""
    loop = Loop(tier, **({"dob_enabled": True} if key == "dob_gain" else {}))
    loop.start()
    oracle = Oracle(**({"dob_enabled": True} if key == "dob_gain" else {}))
    unchanged = Oracle(**({"dob_enabled": True} if key == "dob_gain" else {}))
    run(loop, oracle, range(20))
    for k in range(20):
        unchanged.step(wire(loop.t0 + k * T), *motion(k))
    name = loop.node.get_fully_qualified_name()
    assert inprocess.set_parameters(tier, name, {key: value}) == [""]
    oracle.reconfigure(**{key: value})
    unchanged.reconfigure()
    after = run(loop, oracle, range(20, 60))
    plain = [unchanged.step(wire(loop.t0 + k * T), *motion(k)) for k in range(20, 60)]
    assert after != plain, f"{key} = {value!r} changed nothing"
    assert getattr(loop.node.model.params, key) == value
    (reason,) = inprocess.set_parameters(tier, name, {key: bad})
    assert why in reason, reason
    assert loop.node.get_parameter(key).value == value


def test_enabled_parameter_disables_like_the_service(tier: Tier) -> None:
    """enabled false through ~/set_parameters: 0 V every period (offline with enabled
    False); true: the law's commands again."""
    loop = Loop(tier)
    loop.start()
    oracle = Oracle()
    run(loop, oracle, range(5))
    name = loop.node.get_fully_qualified_name()
    assert inprocess.set_parameters(tier, name, {"enabled": False}) == [""]
    assert run(loop, oracle, range(5, 10), enabled=False) == [(0.0, 0.0)] * 5
    assert inprocess.set_parameters(tier, name, {"enabled": True}) == [""]
    assert min(min(pair) for pair in run(loop, oracle, range(10, 15))) > 0.0


def test_lockstep_on_sim_time_pairs_by_stamp_and_dates_references_by_clock(tier: Tier) -> None:
    """Lockstep on use_sim_time: ROS time is /clock (5 s); a zero-stamped two-point
    reference starts at that time (its midpoint 1 mm at 5.5 s); joint_states and load_cell of
    one stamp make one period whichever comes first, commands equal to the offline ones."""
    loop = Loop(tier, time_mode="lockstep", use_sim_time=True)
    clock = tier.node.create_publisher(Clock, "/clock", reliable(10))
    loop.start()
    tier.wait_matched(clock)
    clock.publish(Clock(clock=KIT("builtin_interfaces/msg/Time")(sec=5, nanosec=0)))
    tier.spin_until(lambda: loop.node.get_clock().now().nanoseconds == 5 * 10**9, "sim time")
    loop.send(loop.reference, "reference", _trajectory(0.0, [(0.0, 0.0), (1.0, 0.002)]))
    oracle = Oracle()
    path = Trajectory([TrajectoryPoint(5.0, 0.0), TrajectoryPoint(6.0, 0.002)])
    for k, t in enumerate((5.5, 5.5 + T, 5.5 + 2 * T)):
        delta, force = motion(k)
        first, second = (loop.joint, loop.load) if k % 2 else (loop.load, loop.joint)
        n = len(loop.commands)
        for pub in (first, second):
            msg = c.joint_states(KIT, t, delta) if pub is loop.joint else c.load_cell(
                KIT, t, force)  # fmt: skip
            pub.publish(msg)
        tier.spin_until(lambda: len(loop.commands) > n, f"the command of t = {t}")  # noqa: B023
        t_ns = round(t * 1e9) * 1e-9  # (lockstep pairs by the ns stamp and steps at it)
        ref = path.sample(t_ns)
        assert dataclasses.astuple(ref) == smoothstep(t_ns - 5.0), t
        assert loop.command() == oracle.step(t_ns, delta, force, ref=ref), t
    assert len(loop.commands) == 3


def test_lockstep_synchronised_setpoints_step_each_period_with_its_own(tier: Tier) -> None:
    """lockstep_sync_setpoints: period k steps only once its measurement pair, its reference
    (stamped t_k) and one impedance message are all in, with those; an impedance the stability
    check refuses is replaced by the last one queued."""
    loop = Loop(tier, time_mode="lockstep", lockstep_sync_setpoints=True)
    loop.start()
    oracle = Oracle()
    impedances = [(50.0, 10.0), (51.0, 10.0), (52.0, 10.0), (60.0, 1000.0)]
    for k, (S_d, b) in enumerate(impedances):
        t = 1.0 + k * T
        delta, force = motion(k)
        n = len(loop.commands)
        loop.send(loop.load, "load_cell", c.load_cell(KIT, t, force))
        loop.send(loop.joint, "joint_states", c.joint_states(KIT, t, delta))
        loop.send(loop.reference, "reference", c.reference(KIT, t, 1e-3 * k, 0.0, 0.0))
        tier.settle()
        assert len(loop.commands) == n, f"period {k} stepped without its impedance"
        loop.send(loop.impedance, "impedance", c.impedance(KIT, S_d, b))
        tier.spin_until(lambda: len(loop.commands) > n, f"the command of period {k}")  # noqa: B023
        used = Impedance(S_d, b) if b < 1000.0 else Impedance(*impedances[k - 1])
        want = oracle.step(round(t * 1e9) * 1e-9, delta, force, Reference(1e-3 * k), used)
        assert loop.command() == want, k
    assert dict(loop.node.intake["impedance"].refused) == {"unstable": 1}
    assert loop.node.impedance == Impedance(52.0, 10.0)


def test_parameter_services(tier: Tier) -> None:
    """list / describe / get / get_types / set / set_atomically on the controller."""
    node = tier.add(ControllerNode)
    inprocess.check_parameter_services(tier, node, runtime=("dob_gain", 60.0),
                                       read_only="stale_timeout", unit="[s]")  # fmt: skip


def test_type_description_service(tier: Tier) -> None:
    """~/get_type_description describes the types the controller uses (rclpy's service)."""
    node = tier.add(ControllerNode)
    assert node.change("configure")
    inprocess.check_type_description(tier, node, "controller_state", "sensor_msgs/msg/JointState")


# --- coverage --------------------------------------------------------------------------------

_LAW = ("test_law_parameters_take_effect_at_run_time",)
COVERED: dict[str, Sequence[str]] = {
    # subscriptions
    "joint_states": ("test_each_measurement_gives_the_offline_controllers_command",
                     "test_stale_measurements_command_0_volts_until_a_fresh_one",
                     "test_deactivate_commands_0_volts_once_and_ignores_measurements"),
    "load_cell": ("test_each_measurement_gives_the_offline_controllers_command",
                  "test_lockstep_on_sim_time_pairs_by_stamp_and_dates_references_by_clock"),
    "reference": ("test_reference_setpoint_and_trajectory",
                  "test_lockstep_on_sim_time_pairs_by_stamp_and_dates_references_by_clock",
                  "test_lockstep_synchronised_setpoints_step_each_period_with_its_own"),
    "impedance": ("test_impedance_message_and_its_stability_check",
                  "test_lockstep_synchronised_setpoints_step_each_period_with_its_own"),
    "/clock": ("test_lockstep_on_sim_time_pairs_by_stamp_and_dates_references_by_clock",),
    # services: the node's own
    "enable": ("test_enable_service_disables_to_0_volts_and_back",
               "test_a_disabled_controller_stays_disabled_through_other_parameter_changes"),
    # services: lifecycle (rclpy.lifecycle)
    "change_state": ("test_deactivate_commands_0_volts_once_and_ignores_measurements",
                     "test_lifecycle_services_report_and_refuse"),
    **dict.fromkeys(("get_state", "get_available_states", "get_available_transitions",
                     "get_transition_graph"), ("test_lifecycle_services_report_and_refuse",)),
    # services: parameters and type descriptions (rclpy.node)
    **dict.fromkeys(inprocess.PARAMETER_SERVICES, ("test_parameter_services",)),
    "get_type_description": ("test_type_description_service",),
    # run-time parameters
    "S_d": ("test_impedance_parameters_take_effect_or_are_refused_with_the_reason",),
    "b": ("test_impedance_parameters_take_effect_or_are_refused_with_the_reason",),
    **dict.fromkeys(("dob_enabled", "dob_gain", "admissibility", "u_min"), _LAW),
    "enabled": ("test_enabled_parameter_disables_like_the_service",),
    "use_sim_time": ("test_lockstep_on_sim_time_pairs_by_stamp_and_dates_references_by_clock",),
}  # fmt: skip


def test_every_subscription_service_and_runtime_parameter_is_covered(tier: Tier) -> None:
    """The controller's actual subscriptions, services and run-time parameters (from the
    node, active, in real time and in lockstep on sim time) are each in COVERED, and each
    test named there exists."""
    for params in ({}, {"time_mode": "lockstep", "use_sim_time": True}):
        node = tier.add(ControllerNode, **params)
        assert node.change("configure") and node.change("activate")
        check_covered(node, COVERED, sys.modules[__name__])
        tier.remove(node)
