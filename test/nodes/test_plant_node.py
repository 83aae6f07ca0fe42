"""PlantNode in process (the in-process node tier): built with ``parameter_overrides`` and
spun on one executor with a test node that publishes its inputs and reads its outputs.

Time is driven deterministically: in lockstep every voltage_command (valid or refused) is one
period of the model; in real time the node's monotonic clock is the test's (the ticks are
called with a clock the test advances). The supplies' expected outputs are MODEL.md §8's
first-order response with its slew limit and the watchdog's ramp, in closed form."""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

import inprocess  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from inprocess import KIT, Tier, check_covered, reliable  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, Header  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.nodes import common, plant_node  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402
from deva_ros.nodes.plant_node import PlantNode  # noqa: E402
from deva_ros.physics.params import SupplyParams  # noqa: E402

T = 1e-3  # s, the period (sensor_rate_hz 1000)
SUPPLY = SupplyParams()
DECAY = 2.0 * math.pi * SUPPLY.bandwidth_hz  # 1/s, the supply's first-order pole
BAND = SUPPLY.slew_rate / DECAY  # V: above this error the slew limit holds
RAMP = min(SUPPLY.watchdog_ramp_rate, SUPPLY.slew_rate)  # V/s, the watchdog's ramp


def rise(target: float, tau: float, v0: float = 0.0) -> float:
    """Output [V] tau [s] after a command ``target`` above the output v0 (MODEL.md §8):
    slewing at slew_rate while the error exceeds slew_rate / (2 pi f_c), then first order."""
    slewing = max(target - v0 - BAND, 0.0) / SUPPLY.slew_rate
    if tau <= slewing:
        return v0 + SUPPLY.slew_rate * tau
    error = min(target - v0, BAND)
    return target - error * math.exp(-DECAY * (tau - slewing))


def fall(v0: float, tau: float) -> float:
    """Output [V] tau [s] into the watchdog's ramp from v0."""
    return max(v0 - RAMP * tau, 0.0)


class Lockstep:
    """A lockstep plant and the test node as its controller: each :meth:`period` sends one
    voltage_command and returns the plant_state of the period it lets the plant run to."""

    def __init__(self, tier: Tier, **params: object) -> None:
        self.tier = tier
        self.node: PlantNode = tier.add(PlantNode, time_mode="lockstep", **params)
        sensor = to_qos(c.SENSOR_QOS, reliable=True)
        self.joint = tier.collect(JointState, "joint_states", sensor)  # (the start gate's
        self.load = tier.collect(WrenchStamped, "load_cell", sensor)  # readers)
        self.states = tier.collect(JointState, "plant_state", to_qos(c.STATE_QOS))
        self.cmd = tier.node.create_publisher(Float64MultiArray, "voltage_command", reliable())

    def start(self) -> None:
        assert self.node.change("configure") and self.node.change("activate")
        self.tier.wait_matched(self.cmd)
        self.tier.spin_until(lambda: self.states and self.load, "lockstep period 0")

    def period(self, *values: float) -> dict[str, float]:
        n = self.node.periods["published"]
        self.cmd.publish(c.float_array(KIT, values))
        self.tier.spin_until(lambda: len(self.states) > n and len(self.load) > n,
                             f"the period after command {values}")  # fmt: skip
        return self.row()

    def row(self, i: int = -1) -> dict[str, float]:
        """plant_state ``i`` by name, and its stamp 't'."""
        msg = self.states[i]
        return {"t": c.stamp_seconds(msg), **c.vector_values(msg, c.PLANT_STATE_NAMES)}


# --- voltage_command -------------------------------------------------------------------------


def test_voltage_command_drives_the_supplies_at_their_slew_rate_and_bandwidth(tier: Tier) -> None:
    """[2000, 1500] V from 0 V: each period's V1, V2 are the closed-form response (slew limit
    2e6 V/s above a 637 V error, then the 500 Hz pole) to 1e-6 V; a command above v_max is
    clamped to 10 kV (accepted, not refused) and the output heads there; every command
    counted."""
    loop = Lockstep(tier)
    loop.start()
    for k in range(1, 9):
        row = loop.period(2000.0, 1500.0)
        assert row["t"] == pytest.approx(k * T, abs=1e-9)
        assert row["V1"] == pytest.approx(rise(2000.0, k * T), abs=1e-6), k
        assert row["V2"] == pytest.approx(rise(1500.0, k * T), abs=1e-6), k
    assert loop.row()["V1"] > 1999.0
    assert loop.node.model.state.command == (2000.0, 1500.0)
    start = loop.row()
    for _ in range(6):  # above v_max: clamped to it, the slew from 2000 / 1500 V towards it
        row = loop.period(12000.0, 15000.0)
        tau = row["t"] - start["t"]
        assert row["V1"] == pytest.approx(rise(SUPPLY.v_max, tau, start["V1"]), abs=1e-6)
        assert row["V2"] == pytest.approx(rise(SUPPLY.v_max, tau, start["V2"]), abs=1e-6)
    assert row["V1"] > 9000.0
    assert loop.node.model.state.command == (SUPPLY.v_max, SUPPLY.v_max)
    assert loop.node.counts == {"commands": 14, "rejected": 0, "ignored": 0, "overruns": 0}
    status = tier.report(loop.node, "plant: supply1")
    assert status["level"] == "0" and status["command_V"] == "10000.0", status
    assert loop.node.intake["voltage_command"].received == 14


def test_refused_commands_are_counted_shown_and_the_last_valid_one_held(tier: Tier) -> None:
    """NaN, a negative value, three values and 17 values (beyond the shape limit) are refused:
    counted per reason, the commands status WARN naming the last, while the supplies go on
    following the last valid [2000, 1500] V (closed form, as if no refusal came)."""
    loop = Lockstep(tier)
    loop.start()
    for _ in range(3):
        loop.period(2000.0, 1500.0)
    bad: list[Sequence[float]] = [(math.nan, 100.0), (-1.0, 100.0), (1.0, 2.0, 3.0), [5.0] * 17]
    for values in bad:
        row = loop.period(*values)
        assert row["V1"] == pytest.approx(rise(2000.0, row["t"]), abs=1e-6), values
        assert row["V2"] == pytest.approx(rise(1500.0, row["t"]), abs=1e-6), values
    assert loop.node.counts["rejected"] == 4 and loop.node.counts["commands"] == 3
    assert dict(loop.node.intake["voltage_command"].refused) == {"value": 3, "shape": 1}
    assert loop.node.model.state.command == (2000.0, 1500.0)
    tier.spin_until(lambda: [s for s in tier.statuses("plant: commands")  # on the change
                             if s["level"] == "1" and s["rejected"] == "1"],  # to WARN, at once
                    "the commands status WARN at the first refusal")  # fmt: skip
    status = tier.report(loop.node, "plant: commands")
    assert status["level"] == "1" and status["rejected"] == "4", status
    assert "17 entries, at most 16" in status["message"], status
    traffic = tier.report(loop.node, "plant: traffic")
    assert traffic["voltage_command refused"] == "4" and traffic["voltage_command received"] == "7"


def test_a_stale_command_stream_makes_the_watchdog_ramp_to_0_volts(tier: Tier) -> None:
    """The last valid command at t_c, then only refused ones (each a period in lockstep):
    the supplies hold their response until t_c + watchdog_timeout (50 ms), then ramp to 0 V at
    the watchdog ramp rate (5e4 V/s: 2 kV in 40 ms), WARN on /diagnostics; the periods without
    a fresh command are counted; the next valid command takes over again."""
    loop = Lockstep(tier)
    loop.start()
    for _ in range(10):
        loop.period(2000.0, 1500.0)
    t_c = 9 * T  # the last valid command came with the measurement of t = 9 ms
    fire = t_c + SUPPLY.watchdog_timeout
    for _ in range(100):
        row = loop.period(math.nan, math.nan)
        t = row["t"]
        for name, target in (("V1", 2000.0), ("V2", 1500.0)):
            expected = rise(target, t) if t <= fire else fall(rise(target, fire), t - fire)
            assert row[name] == pytest.approx(expected, abs=1e-6), (name, t)
    assert row["V1"] == row["V2"] == 0.0  # 2 kV ramped out 40 ms after the 50 ms
    assert loop.node.periods["without_command"] == 100
    assert loop.node.model.state.watchdog == (True, True)
    supply = tier.report(loop.node, "plant: supply1")
    assert supply["level"] == "1" and "watchdog" in supply["message"], supply
    row = loop.period(1000.0, 0.0)
    assert row["V1"] == pytest.approx(rise(1000.0, T), abs=1e-6)
    assert loop.node.model.state.watchdog == (False, False)


# --- lifecycle: inactive is the safe state ---------------------------------------------------


def test_deactivate_ramps_to_0_volts_ignores_commands_and_activate_resumes(tier: Tier) -> None:
    """Through ~/change_state: deactivate ramps both supplies to 0 V at once at the ramp rate
    (no watchdog delay), commands are ignored (counted, the periods go on), the supply status
    WARN naming the state; activate follows the commands again."""
    loop = Lockstep(tier)
    assert tier.change_state(loop.node, "configure")
    assert tier.change_state(loop.node, "activate")
    tier.wait_matched(loop.cmd)
    tier.spin_until(lambda: loop.states, "period 0")
    for _ in range(20):
        row = loop.period(2000.0, 1500.0)
    v1, v2, t_off = row["V1"], row["V2"], row["t"]
    assert tier.change_state(loop.node, "deactivate")
    for _ in range(60):
        row = loop.period(2000.0, 1500.0)
        assert row["V1"] == pytest.approx(fall(v1, row["t"] - t_off), abs=1e-6)
        assert row["V2"] == pytest.approx(fall(v2, row["t"] - t_off), abs=1e-6)
    assert row["V1"] == row["V2"] == 0.0 and loop.node.counts["ignored"] == 60
    supply = tier.report(loop.node, "plant: supply2")
    assert supply["level"] == "1" and supply["message"].startswith("inactive"), supply
    assert tier.statuses("plant: lifecycle")[-1]["state"] == "inactive"
    assert tier.change_state(loop.node, "activate")
    t_on = loop.row()["t"]
    row = loop.period(2000.0, 1500.0)
    assert row["V1"] == pytest.approx(rise(2000.0, row["t"] - t_on), abs=1e-6)


def test_lifecycle_services_report_and_refuse(tier: Tier) -> None:
    """~/get_state, ~/get_available_states, ~/get_available_transitions,
    ~/get_transition_graph, and a refused ~/change_state (inprocess)."""
    node = tier.add(PlantNode, time_mode="lockstep")
    inprocess.check_lifecycle_services(tier, node)
    assert node.plant is not None  # configured by the check


# --- external_force --------------------------------------------------------------------------


def test_external_force_is_the_load_and_a_bad_one_is_refused(tier: Tier) -> None:
    """external_force 0.04 N is part of F_int from the next period on (plant_state and the
    load cell read it); NaN and 2e4 N (beyond +-1e4 N) are refused, counted, the last valid
    force held; a truncated message is refused by shape."""
    loop = Lockstep(tier)
    push = tier.node.create_publisher(WrenchStamped, "external_force", reliable())
    loop.start()
    tier.wait_matched(push)
    assert loop.period(0.0, 0.0)["F_int"] == 0.0
    push.publish(c.load_cell(KIT, 0.0, 0.04))
    tier.spin_until(lambda: loop.node.intake["external_force"].received == 1, "the force")
    row = loop.period(0.0, 0.0)
    assert row["F_int"] == 0.04 and c.axial_force(loop.load[-1]) == 0.04
    for bad in (math.nan, 2.0e4):
        push.publish(c.load_cell(KIT, 0.0, bad))
    tier.spin_until(lambda: loop.node.intake["external_force"].received == 3, "bad forces")
    for _ in range(5):
        row = loop.period(0.0, 0.0)
    assert row["F_int"] == 0.04 and row["delta"] > 0.0  # pushed delta positive
    assert dict(loop.node.intake["external_force"].refused) == {"value": 2}
    assert "beyond +-10000 N" in loop.node.last_reject
    loop.node._on_force(b"\x00\x01\x00\x00" + b"\x00" * 6)  # (what a raw callback gets)
    assert loop.node.intake["external_force"].refused["shape"] == 1


def test_synchronised_external_force_is_applied_in_its_own_period(tier: Tier) -> None:
    """lockstep_sync_inputs: period k waits for external_force stamped t_k (none: no
    measurement) and applies it in that period; forces sent ahead are kept for theirs."""
    loop = Lockstep(tier, lockstep_sync_inputs=True)
    push = tier.node.create_publisher(WrenchStamped, "external_force", reliable())
    assert loop.node.change("configure") and loop.node.change("activate")
    tier.wait_matched(push)
    tier.wait_matched(loop.cmd)
    tier.settle(50)
    assert not loop.states, "a period measured before its force"
    for k in range(4):
        push.publish(c.load_cell(KIT, k * T, 0.01 * k))
    tier.spin_until(lambda: loop.states, "period 0 once its force is in")
    forces = [loop.row()["F_int"]] + [loop.period(0.0, 0.0)["F_int"] for _ in range(3)]
    assert forces == pytest.approx([0.0, 0.01, 0.02, 0.03], abs=1e-12)
    n = len(loop.states)
    loop.cmd.publish(c.voltage_command(KIT, 0.0, 0.0))
    tier.settle(50)
    assert len(loop.states) == n, "period 4 measured without its force"
    push.publish(c.load_cell(KIT, 4 * T, 0.05))
    tier.spin_until(lambda: len(loop.states) > n, "period 4 once its force is in")
    assert loop.row()["F_int"] == pytest.approx(0.05)


# --- reader_ack ------------------------------------------------------------------------------


def test_acknowledging_reader_holds_period_0_and_the_window(tier: Tier) -> None:
    """acknowledging_readers 1, lockstep_window 5: period 0 waits for the reader's ready
    (negative stamp); period 5 waits until it acknowledged period 0, period 6 period 1."""
    loop = Lockstep(tier, acknowledging_readers=1, lockstep_window=5)
    ack = tier.node.create_publisher(Header, c.READER_ACK_TOPIC, to_qos(c.ACK_QOS))
    assert loop.node.change("configure") and loop.node.change("activate")
    tier.wait_matched(ack)
    tier.wait_matched(loop.cmd)
    tier.settle(50)
    assert not loop.states, "period 0 before the reader was ready"

    def acked(ns: int) -> None:
        stamp = KIT("builtin_interfaces/msg/Time")(sec=ns // 10**9, nanosec=ns % 10**9)
        ack.publish(Header(stamp=stamp, frame_id="/deva/recorder"))

    acked(-(10**9))
    tier.spin_until(lambda: loop.states, "period 0 after the ready")
    for _ in range(4):
        loop.period(0.0, 0.0)
    assert loop.node.periods["published"] == 5
    loop.cmd.publish(c.voltage_command(KIT, 0.0, 0.0))
    tier.settle(50)
    assert loop.node.periods["published"] == 5, "ran more than the window ahead"
    acked(0)
    tier.spin_until(lambda: loop.node.periods["published"] == 6, "period 5 after ack of 0")
    loop.cmd.publish(c.voltage_command(KIT, 0.0, 0.0))
    tier.settle(50)
    assert loop.node.periods["published"] == 6
    acked(round(T * 1e9))
    tier.spin_until(lambda: loop.node.periods["published"] == 7, "period 6 after ack of 1")


# --- services --------------------------------------------------------------------------------


def test_clear_fault_resumes_a_tripped_supply(tier: Tier) -> None:
    """breakdown_field 20 MV/m: 2 kV on supply1 trips it (latched 0 V, ERROR, later commands
    refused as 'supply'); ~/clear_fault answers what it cleared, then 'no fault latched'; the
    next command is followed from 0 V."""
    loop = Lockstep(tier, **{"supply.breakdown_field": 20e6})
    loop.start()
    for _ in range(10):
        row = loop.period(2000.0, 0.0)
    assert row["V1"] == 0.0 and row["fault"] == 1.0
    status = tier.report(loop.node, "plant: supply1")
    assert status["level"] == "2" and "breakdown" in status["message"], status
    assert loop.node.intake["voltage_command"].refused["supply"] >= 1
    name = f"{loop.node.get_fully_qualified_name()}/clear_fault"
    res = tier.call(Trigger, name, Trigger.Request())
    assert res.success and res.message.startswith("cleared: supply1: breakdown, field"), res
    assert tier.call(Trigger, name, Trigger.Request()).message == "no fault latched"
    t0 = loop.row()["t"]
    row = loop.period(1000.0, 0.0)
    assert row["fault"] == 0.0 and row["V1"] == pytest.approx(rise(1000.0, row["t"] - t0))


def test_reset_puts_the_plant_at_rest_with_supplies_off(tier: Tier) -> None:
    """~/reset after 30 periods at [3000, 0] V (delta moved): t = 0, delta = initial_delta,
    0 V, no command held (the watchdog holds 0 V), answered with what it did."""
    loop = Lockstep(tier, initial_delta=0.001)
    loop.start()
    for _ in range(30):
        loop.period(3000.0, 0.0)
    plant = loop.node.model
    assert plant.delta != pytest.approx(0.001, abs=1e-6) and plant.supplies[0].voltage > 2900
    res = tier.call(Trigger, f"{loop.node.get_fully_qualified_name()}/reset", Trigger.Request())
    assert res.success and res.message == "plant reset: at rest, supplies off"
    s = plant.state
    assert (s.t, s.delta, s.velocity, s.voltage, s.command) == (0.0, 0.001, 0.0, (0.0, 0.0),
                                                                 (0.0, 0.0))  # fmt: skip
    assert s.watchdog == (True, True)


# --- real time -------------------------------------------------------------------------------


class FakeClock:
    """The plant's monotonic clock (plant_node.time), advanced by the test."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now


def _realtime(tier: Tier, monkeypatch: pytest.MonkeyPatch, **params: object) -> tuple[
    PlantNode, FakeClock, list[Any], Any
]:  # fmt: skip
    """A real-time plant on the test's clock, active; its tick, plant_state, command pub."""
    clock = FakeClock()
    monkeypatch.setattr(plant_node, "time", SimpleNamespace(monotonic=clock.monotonic))
    node = tier.add(PlantNode, **params)
    states = tier.collect(JointState, "plant_state", to_qos(c.STATE_QOS))
    cmd = tier.node.create_publisher(Float64MultiArray, "voltage_command", reliable())
    assert node.change("configure") and node.change("activate")
    tier.wait_matched(cmd)
    return node, clock, states, cmd


def test_realtime_publishes_every_due_period_and_drops_a_stall_beyond_50_ms(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Real time: a tick publishes every period due since the last (10 ms late: 10 periods,
    stamped epoch + k T); a 200 ms stall integrates 50 ms (MAX_CATCH_UP), drops 150 periods
    (counted missed, their stamps skipped) and the traffic status says so."""
    node, clock, states, _ = _realtime(tier, monkeypatch)
    tick = node.paced.callback
    tick()
    clock.now += 0.010
    tick()
    assert node.periods["published"] == 11 and node.model.t == pytest.approx(0.010)
    clock.now += 0.200
    tick()
    assert node.periods == {"published": 61, "missed": 150, "without_command": 0}
    assert node.counts["overruns"] == 1 and node.model.t == pytest.approx(0.060)
    tier.spin_until(lambda: len(states) == 61, "61 plant_state")
    stamps = [c.stamp_seconds(m) for m in states]
    steps = [round((b - a) / T) for a, b in itertools.pairwise(stamps)]
    assert steps == [1] * 10 + [151] + [1] * 49
    traffic = tier.report(node, "plant: traffic")
    assert traffic["periods_missed"] == "150" and traffic["periods_published"] == "61", traffic
    assert traffic["level"] == "1" and "150 periods missed" in traffic["message"], traffic


def test_realtime_an_input_message_runs_the_due_periods_first(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The period does not wait for the executor's burst of input messages (an 8 MB flood's
    are taken in one event, RELIABILITY.md): with 10 ms of periods due and the spin loop not
    running, a voltage_command's callback publishes them first, then applies the command
    (the periods before it counted without a fresh command)."""
    node, clock, states, cmd = _realtime(tier, monkeypatch)
    monkeypatch.setattr(common, "time", SimpleNamespace(monotonic=clock.monotonic))
    node.paced = common.Pacer(T, node.paced.callback)  # (its deadlines on the test's clock)
    node.paced.run_due()
    clock.now += T
    node.paced.run_due()  # periods 0 and 1 (the grid is set half a period back)
    assert node.periods["published"] == 2
    clock.now += 0.010
    cmd.publish(c.voltage_command(KIT, 2000.0, 1500.0))
    tier.spin_until(lambda: node.counts["commands"] == 1, "the command")
    assert node.periods == {"published": 12, "missed": 0, "without_command": 0}
    assert node.model.state.command == (2000.0, 1500.0)
    tier.spin_until(lambda: len(states) == 12, "12 plant_state")
    v1 = [c.vector_values(m, ["V1"])["V1"] for m in states]
    assert v1 == [0.0] * 12  # (published before the command was applied)


def test_realtime_watchdog_ramps_a_silent_command_stream_to_0_volts(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Real time: one command [2000, 1500] V, then none: every period is the closed-form
    response until watchdog_timeout, then the 5e4 V/s ramp to 0 V; each period after the
    first counted without a fresh command."""
    node, clock, states, cmd = _realtime(tier, monkeypatch)
    tick = node.paced.callback
    tick()
    cmd.publish(c.voltage_command(KIT, 2000.0, 1500.0))
    tier.spin_until(lambda: node.counts["commands"] == 1, "the command")
    for _ in range(12):
        clock.now += 0.010
        tick()
    assert node.periods["published"] == 121 and node.periods["without_command"] == 119
    tier.spin_until(lambda: len(states) == 121, "121 plant_state")
    fire = SUPPLY.watchdog_timeout
    for msg in states[1:]:
        v = c.vector_values(msg, c.PLANT_STATE_NAMES)
        t = round((c.stamp_seconds(msg) - c.stamp_seconds(states[0])) / T) * T
        for name, target in (("V1", 2000.0), ("V2", 1500.0)):
            expected = rise(target, t) if t <= fire else fall(rise(target, fire), t - fire)
            assert v[name] == pytest.approx(expected, abs=1e-6), (name, t)
    assert c.vector_values(states[-1], ["V1"])["V1"] == 0.0


def test_use_sim_time_stamps_the_periods_with_ros_time(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """use_sim_time set at run time: the plant's ROS time follows /clock (100 s), and a
    ~/reset restarts the real-time grid there: period k stamped 100 s - T / 2 + k T."""
    node, clock, states, _ = _realtime(tier, monkeypatch)
    (result,) = node.set_parameters([rclpy.parameter.Parameter("use_sim_time", value=True)])
    assert result.successful
    pub = tier.node.create_publisher(Clock, "/clock", reliable(10))
    tier.wait_matched(pub)
    pub.publish(Clock(clock=KIT("builtin_interfaces/msg/Time")(sec=100, nanosec=0)))
    tier.spin_until(lambda: node.get_clock().now().nanoseconds == 100 * 10**9, "sim time 100 s")
    res = tier.call(Trigger, f"{node.get_fully_qualified_name()}/reset", Trigger.Request())
    assert res.success
    tick = node.paced.callback
    tick()
    clock.now += 0.003
    tick()
    tier.spin_until(lambda: len(states) == 4, "4 plant_state")
    stamps = [c.stamp_seconds(m) for m in states]
    assert stamps == pytest.approx([100.0 - 0.5 * T + k * T for k in range(4)], abs=1e-9)


# --- run-time parameters ---------------------------------------------------------------------


def test_environment_parameters_change_the_load_at_run_time(tier: Tier) -> None:
    """environment.* through ~/set_parameters: a constant external_force is in F_int from the
    next period; a contact wall (position, side, stiffness, damping) pushes back with
    -k (delta - wall) - c delta' once penetrated; out-of-range values and a wrong wall_side
    are refused with the reason, the load unchanged; a model parameter is read-only."""
    loop = Lockstep(tier)
    loop.start()
    name = loop.node.get_fully_qualified_name()
    assert inprocess.set_parameters(tier, name, {"environment.external_force": 0.05}) == [""]
    loop.period(0.0, 0.0)
    assert loop.period(0.0, 0.0)["F_int"] == pytest.approx(0.05, abs=1e-12)
    for _ in range(30):
        row = loop.period(0.0, 0.0)
    assert row["delta"] > 1e-4  # pushed positive
    wall = {"environment.wall_position": 1e-4, "environment.wall_side": "positive",
            "environment.wall_stiffness": 200.0, "environment.wall_damping": 0.5,
            "environment.contact_enabled": True}  # fmt: skip
    assert inprocess.set_parameters(tier, name, wall) == [""] * 5
    for _ in range(3):
        row = loop.period(0.0, 0.0)
    penetration = row["delta"] - 1e-4
    assert penetration > 0.0
    expected = 0.05 - (200.0 * penetration + 0.5 * row["delta_dot"])
    assert row["F_int"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    refused = inprocess.set_parameters(tier, name, {"environment.wall_side": "up",
                                                   "environment.wall_stiffness": -1.0,
                                                   "mass": 0.2})  # fmt: skip
    assert "one of" in refused[0] and "wall_side" in refused[0], refused
    assert refused[1] and refused[2], refused  # (the range; read-only)
    assert loop.node.model.environment.params.wall_side == "positive"
    assert loop.node.model.environment.params.wall_stiffness == 200.0
    assert loop.node.get_parameter("mass").value == 0.1


def test_parameter_services(tier: Tier) -> None:
    """list / describe / get / get_types / set / set_atomically on the plant (inprocess)."""
    node = tier.add(PlantNode)
    inprocess.check_parameter_services(
        tier, node, runtime=("environment.wall_damping", 2.5), read_only="supply.slew_rate",
        unit="[V/s]",
    )  # fmt: skip


def test_type_description_service(tier: Tier) -> None:
    """~/get_type_description describes the types the plant uses (rclpy's service)."""
    node = tier.add(PlantNode)
    assert node.change("configure")
    inprocess.check_type_description(tier, node, "plant_state", "sensor_msgs/msg/JointState")


# --- coverage --------------------------------------------------------------------------------

ENVIRONMENT = ("external_force", "contact_enabled", "wall_position", "wall_side",
               "wall_stiffness", "wall_damping")  # fmt: skip
COVERED: dict[str, Sequence[str]] = {
    # subscriptions
    "voltage_command": (
        "test_voltage_command_drives_the_supplies_at_their_slew_rate_and_bandwidth",
        "test_refused_commands_are_counted_shown_and_the_last_valid_one_held",
        "test_a_stale_command_stream_makes_the_watchdog_ramp_to_0_volts",
        "test_realtime_watchdog_ramps_a_silent_command_stream_to_0_volts",
    ),
    "external_force": (
        "test_external_force_is_the_load_and_a_bad_one_is_refused",
        "test_synchronised_external_force_is_applied_in_its_own_period",
    ),
    "reader_ack": ("test_acknowledging_reader_holds_period_0_and_the_window",),
    # services: the node's own
    "reset": (
        "test_reset_puts_the_plant_at_rest_with_supplies_off",
        "test_use_sim_time_stamps_the_periods_with_ros_time",
    ),
    "clear_fault": ("test_clear_fault_resumes_a_tripped_supply",),
    # services: lifecycle (rclpy.lifecycle)
    "change_state": (
        "test_deactivate_ramps_to_0_volts_ignores_commands_and_activate_resumes",
        "test_lifecycle_services_report_and_refuse",
    ),
    "get_state": ("test_lifecycle_services_report_and_refuse",),
    "get_available_states": ("test_lifecycle_services_report_and_refuse",),
    "get_available_transitions": ("test_lifecycle_services_report_and_refuse",),
    "get_transition_graph": ("test_lifecycle_services_report_and_refuse",),
    # services: parameters and type descriptions (rclpy.node)
    **dict.fromkeys(inprocess.PARAMETER_SERVICES, ("test_parameter_services",)),
    "get_type_description": ("test_type_description_service",),
    # run-time parameters
    "use_sim_time": ("test_use_sim_time_stamps_the_periods_with_ros_time",),
    **dict.fromkeys(
        [f"environment.{k}" for k in ENVIRONMENT],
        ("test_environment_parameters_change_the_load_at_run_time",),
    ),
}


def test_every_subscription_service_and_runtime_parameter_is_covered(tier: Tier) -> None:
    """The plant's actual subscriptions, services and run-time parameters (from the node, in
    every configuration that adds one: lockstep with an acknowledging reader) are each in
    COVERED, and each test named there exists."""
    for params in ({}, {"time_mode": "lockstep", "acknowledging_readers": 1}):
        node = tier.add(PlantNode, **params)
        assert node.change("configure") and node.change("activate")
        check_covered(node, COVERED, sys.modules[__name__])
        tier.remove(node)
