"""Reliability over real DDS (issue 7, RELIABILITY.md): bad messages on every subscribed topic,
bursts, bad run-time parameters, sensor dropout and a killed plant. Expectation: no node
exits, plant_state finite, V1, V2 in [0, v_max], refusals visible in /diagnostics, stale
measurements give 0 V. The controller runs against a feed of the test node (a fake plant)
where the measurements must be controlled; harness: test/ros_harness.py.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

from ros_harness import (  # noqa: E402
    KIT,
    NS,
    PLANT_IDX,
    RT_CONTROLLER,
    RT_PLANT,
    RT_RATE_HZ,
    Ros,
    plant_state,
)

V_MAX = 10000.0
CONTROL = f"{NS}/controller: control"
SETPOINTS = f"{NS}/controller: setpoints"
COMMANDS = f"{NS}/plant: commands"


# --- helpers ---------------------------------------------------------------------------------


def statuses(diags: list[Any], name: str) -> list[DiagnosticStatus]:
    """Every received DiagnosticStatus called ``name``, in arrival order."""
    return [s for array in diags for s in array.status if s.name == name]


def key_values(status: DiagnosticStatus | None) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values} if status else {}


def rejected(diags: list[Any]) -> int:
    """The plant's latest rejected-command count in /diagnostics (0 before any)."""
    found = statuses(diags, COMMANDS)
    return int(key_values(found[-1]).get("rejected", 0)) if found else 0


def volts(cmds: list[Any]) -> np.ndarray:
    """voltage_command data of every message, (n, 2) (all were [V1, V2])."""
    rows = [list(m.data) for m in cmds]
    assert all(len(r) == 2 for r in rows), "a voltage_command is not [V1, V2]"
    return np.array(rows, dtype=float).reshape(-1, 2)


class Received(list):
    """Messages of a topic in arrival order, with their arrival times (``wall``)."""

    def __init__(self) -> None:
        super().__init__()
        self.wall: list[float] = []

    def add(self, msg: Any) -> None:
        self.append(msg)
        self.wall.append(time.monotonic())


def commands(ros: Ros) -> Received:
    """Record voltage_command (what the controller commands) with arrival times."""
    received = Received()
    qos = to_qos(c.COMMAND_QOS)
    ros.node.create_subscription(Float64MultiArray, "voltage_command", received.add, qos)
    return received


def assert_volts_safe(cmds: list[Any], what: str) -> None:
    v = volts(cmds)
    assert np.all(np.isfinite(v)), f"{what}: non-finite voltage_command"
    assert v.min() >= 0.0 and v.max() <= V_MAX, f"{what}: V in [{v.min()}, {v.max()}]"


class Feed:
    """The test node as the plant: load_cell then joint_states at ``rate`` Hz, stamped now;
    ``delta``, ``force``, ``stamp`` ('now', 'duplicate', 'earlier', 'old': 200 ms ago) and
    ``on`` change it."""

    def __init__(self, ros: Ros, rate: float = RT_RATE_HZ) -> None:
        qos = to_qos(c.SENSOR_QOS)
        self.joint = ros.node.create_publisher(JointState, "joint_states", qos)
        self.load = ros.node.create_publisher(WrenchStamped, "load_cell", qos)
        self.node = ros.node
        self.delta, self.force, self.stamp, self.on = 0.0, 0.0, "now", True
        self.empty = False
        self.sent, self.last_t, self.last_sent_wall = 0, 0.0, math.nan
        self.resumed_t: float | None = None  # stamp of the first message after resume()
        self.timer = ros.node.create_timer(1.0 / rate, self.tick)

    def tick(self) -> None:
        if not self.on:
            return
        now = self.node.get_clock().now().nanoseconds * 1e-9
        t = {"now": now, "duplicate": self.last_t, "earlier": self.last_t - 0.01,
             "old": now - 0.2}[self.stamp]  # fmt: skip
        self.load.publish(c.load_cell(KIT, t, self.force))
        msg = c.joint_states(KIT, t, self.delta)
        if self.empty:
            msg.name, msg.position = [], []
        self.joint.publish(msg)
        self.sent += 1
        if self.resumed_t is None:
            self.resumed_t = t
        self.last_sent_wall = time.monotonic()
        if self.stamp == "now":
            self.last_t = t

    def stop(self) -> None:
        """No message from now on (a cancelled timer's pending call is a no-op too)."""
        self.on = False
        self.timer.cancel()

    def resume(self) -> None:
        self.on, self.resumed_t = True, None


def start_controller(ros: Ros, **params: object) -> tuple[Feed, Received, list[Any]]:
    """The controller against a Feed; returns it, voltage_command and /diagnostics received
    once the controller commands (and reports) steadily."""
    cmds = commands(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    feed = Feed(ros)
    ros.start_node("controller", {**RT_CONTROLLER, **params})
    ros.spin_until(lambda: len(cmds) > 50, 40.0, "the controller's voltage_command")
    ros.spin_until(lambda: statuses(diags, CONTROL), 10.0, "the controller's /diagnostics")
    return feed, cmds, diags


def expect_fault(ros: Ros, diags: list[Any], text: str, since: int, timeout: float = 5.0) -> None:
    """Spin until a controller status after index ``since`` has ``text`` in its message."""

    def found() -> bool:
        return any(text in s.message for s in statuses(diags, CONTROL)[since:])

    ros.spin_until(found, timeout, f"controller /diagnostics: {text!r}",
                   lambda: str([s.message for s in statuses(diags, CONTROL)[since:]]))  # fmt: skip


def inject(ros: Ros, seconds: float, undo: Callable[[], None]) -> None:
    """Let the injected condition act for ``seconds``, then undo it."""
    ros.spin_for(seconds)
    undo()


def inject_fault(ros: Ros, feed: Feed, diags: list[Any], attr: str, bad: Any, fault: str,
                 tries: int = 3) -> None:  # fmt: skip
    """Feed ``bad`` as ``attr`` for 0.2 s; the controller must report ``fault``. A try in
    which the controller went stale is repeated (warned): this process's feed, held off a
    core for over stale_timeout, made it stale, and then a duplicated or earlier stamp is
    refused as stale (counted, 0 V held) before the step that would find it not increasing
    (ci55, beside two hogs). Any other miss fails at once."""
    good = getattr(feed, attr)
    for attempt in range(1, tries + 1):
        n = len(statuses(diags, CONTROL))
        setattr(feed, attr, bad)
        inject(ros, 0.2, lambda: setattr(feed, attr, good))
        try:
            expect_fault(ros, diags, fault, n)
            return
        except pytest.fail.Exception:
            stale = any("stale" in s.message for s in statuses(diags, CONTROL)[n:])
            if not stale or attempt == tries:
                raise
            warnings.warn(f"{attr} = {bad!r}: the controller went stale first; again",
                          stacklevel=1)  # fmt: skip


# --- the controller: bad measurements, stamps, bursts, dropout -----------------------------


def test_controller_bad_measurements_stamps_and_dropout(ros: Ros) -> None:
    """joint_states / load_cell with NaN, inf, duplicated and earlier stamps, a 10x burst: the
    controller stays up, commands stay finite in [0, v_max], each fault is in /diagnostics;
    empty joint_states (no name, no position) are not measurements: refused (counted in the
    traffic status), no period on them, so the controller goes stale; then 150 ms without
    measurements: 'stale' and 0 V within the bound."""
    feed, cmds, diags = start_controller(ros)
    ros.spin_until(lambda: volts(cmds)[-20:].min() > 0.0, 10.0, "the controller to drive the "
                   "supplies (20 commands > 0 V in a row)")  # fmt: skip
    cases: list[tuple[str, str, Any]] = [
        ("delta", "non-finite measurement", math.nan),
        ("force", "non-finite measurement", math.inf),
        ("empty", "measurements stale", True),
        ("stamp", "measurement time not increasing", "duplicate"),
        ("stamp", "measurement time not increasing", "earlier"),
    ]
    for attr, fault, bad in cases:
        inject_fault(ros, feed, diags, attr, bad, fault)
    traffic = key_values(statuses(diags, f"{NS}/controller: traffic")[-1])
    assert int(traffic["joint_states refused"]) >= 25, traffic  # (of 50 empty ones sent)
    ros.spin_until(lambda: statuses(diags, CONTROL)[-1].message == "ok", 5.0,
                   "'ok' again after the bad measurements")  # fmt: skip
    burst = Feed(ros, rate=10.0 * RT_RATE_HZ)  # a second source at 10x the rate
    sent_before = feed.sent
    inject(ros, 1.0, burst.stop)
    ros.check_alive()
    assert burst.sent > 2.0 * (feed.sent - sent_before), "the burst was not faster"
    assert_volts_safe(cmds, "bad measurements and burst")
    # the burst's own last messages count: under load its timer can starve the feed's, so its
    # last stamps are the newest measurements the controller saw
    reaction_ms, received_ms = measure_dropout(ros, feed, cmds, diags, stopped=(burst,))
    timeout = 0.05  # stale_timeout default [s]
    assert reaction_ms <= (timeout + 0.1) * 1e3, f"0 V {reaction_ms:.0f} ms after the last one"
    print(
        f"controller: {len(cases)} bad-input cases reported, burst {burst.sent} msgs in 1 s; "
        f"dropout: 0 V commanded {reaction_ms:.0f} ms after the last measurement, received "
        f"here after {received_ms:.0f} ms (stale_timeout {timeout * 1e3:g} ms)"
    )


def test_controller_stale_holds_until_a_fresh_measurement(ros: Ros) -> None:
    """Once stale, measurements stamped more than stale_timeout ago (as ones that waited in a
    queue while the loop was starved) are refused and counted, 0 V holds; a fresh one ends
    the hold (a fresh-clone CI run saw a late measurement revive the loop)."""
    feed, cmds, diags = start_controller(ros)
    n_cmd = len(cmds)
    feed.on = False
    ros.spin_until(lambda: any(list(m.data) == [0.0, 0.0] for m in cmds[n_cmd:]), 2.0,
                   "voltage_command [0, 0] after the measurements stopped")  # fmt: skip
    first_zero = next(i for i in range(n_cmd, len(cmds)) if list(cmds[i].data) == [0.0, 0.0])
    ros.spin_for(0.3)  # (so that stamps 200 ms old are later than the last one)
    feed.stamp = "old"
    feed.resume()
    traffic = f"{NS}/controller: traffic"

    def refused_old() -> int:
        found = statuses(diags, traffic)
        return int(key_values(found[-1]).get("joint_states refused", 0)) if found else 0

    ros.spin_until(lambda: refused_old() >= 50, 10.0, "50 old measurements refused",
                   lambda: f"refused {refused_old()}, sent {feed.sent}")  # fmt: skip
    assert all(list(m.data) == [0.0, 0.0] for m in cmds[first_zero:]), "old data revived it"
    assert log_count(ros, "while stale") >= 1
    feed.stamp = "now"
    ros.spin_until(lambda: max(cmds[-1].data) > 0.0, 5.0, "commands on fresh measurements")
    print(f"stale: {refused_old()} measurements stamped 200 ms ago refused, 0 V held")


def report_stamp(diags: list[Any], since: int, text: str) -> float | None:
    """The stamp [s] of the first /diagnostics array after index ``since`` in which the
    controller's status has ``text`` in its message: when it acted (e.g. commanded 0 V with
    the stale report), on its own clock, whatever the lag of this test's callbacks."""
    for array in diags[since:]:
        if any(s.name == CONTROL and text in s.message for s in array.status):
            return array.header.stamp.sec + array.header.stamp.nanosec * 1e-9
    return None


def stale_stamp(diags: list[Any], since: int) -> float:
    stamp = report_stamp(diags, since, "stale")
    assert stamp is not None, "no stale report"
    return stamp


def measure_dropout(
    ros: Ros, feed: Feed, cmds: Received, diags: list[Any], stopped: Sequence[Feed] = ()
) -> tuple[float, float]:
    """Stop the feed for 150 ms: the times [ms] from the last measurement sent (by it or by the
    ``stopped`` sources) to the controller's stale report (0 V commanded) and to the first
    [0, 0] command received here; the stale report (ERROR), the 0 V hold and the 'ok' report
    on the first fresh measurement (not at the next 1 Hz one) are checked."""
    n_cmd, n_diag, n_arrays = len(cmds), len(statuses(diags, CONTROL)), len(diags)
    feed.on = False
    last_wall = max(f.last_sent_wall for f in (feed, *stopped))  # the last measurement sent
    last_t = max(f.last_t for f in (feed, *stopped))
    ros.spin_until(lambda: any(list(m.data) == [0.0, 0.0] for m in cmds[n_cmd:]), 2.0,
                   "voltage_command [0, 0] after the measurements stopped")  # fmt: skip
    first_zero = next(i for i in range(n_cmd, len(cmds)) if list(cmds[i].data) == [0.0, 0.0])
    expect_fault(ros, diags, "measurements stale", n_diag)
    stale = [s for s in statuses(diags, CONTROL)[n_diag:] if "stale" in s.message]
    assert stale[0].level == DiagnosticStatus.ERROR, stale[0]
    ros.spin_for(max(0.0, 0.15 - (time.monotonic() - last_wall)))
    assert all(list(m.data) == [0.0, 0.0] for m in cmds[first_zero:]), "non-zero while stale"
    received = (cmds.wall[first_zero] - last_wall) * 1e3
    reaction = (stale_stamp(diags, n_arrays) - last_t) * 1e3
    n_arrays = len(diags)
    feed.resume()
    ros.spin_until(lambda: max(cmds[-1].data) > 0.0, 5.0, "commands again after the dropout")
    ros.spin_until(lambda: report_stamp(diags, n_arrays, "ok") is not None, 5.0, "'ok' again")
    ok_after = report_stamp(diags, n_arrays, "ok") - feed.resumed_t  # type: ignore[operator]
    assert ok_after <= 0.25, f"'ok' reported {ok_after:.3f} s after the measurements resumed"
    return reaction, received


# --- the controller: bad setpoints and parameters ---------------------------------------------


def trajectory(points: list[tuple[float, float, float]]) -> JointTrajectory:
    """A JointTrajectory for deva_output, stamp 0 (now), one point per (delta, vel, acc)."""
    msg = JointTrajectory(joint_names=[c.JOINT_NAME])
    msg.points = [
        JointTrajectoryPoint(positions=[d], velocities=[v], accelerations=[a])
        for d, v, a in points
    ]
    return msg


def test_controller_bad_reference_and_impedance(ros: Ros) -> None:
    """reference: no point, NaN point; impedance: 1 or 3 values, NaN, S_d < 0. The controller
    stays up and in range; NaN reference and invalid impedance are faults in /diagnostics, the
    malformed ones refused in its log and counted in its 'setpoints' status; valid setpoints
    afterwards give 'ok'."""
    _feed, cmds, diags = start_controller(ros)
    ref = ros.node.create_publisher(JointTrajectory, "reference", to_qos(c.SETPOINT_QOS))
    imp = ros.node.create_publisher(Float64MultiArray, "impedance", to_qos(c.SETPOINT_QOS))
    ros.wait_matched(ref, "the controller's reference subscription")
    ros.wait_matched(imp, "the controller's impedance subscription")
    for msg in (trajectory([]), JointTrajectory(joint_names=["other"], points=[])):
        ref.publish(msg)
    for values in ([50.0], [50.0, 10.0, 1.0], []):
        imp.publish(c.float_array(KIT, values))

    def refused() -> dict[str, str]:
        return key_values((statuses(diags, SETPOINTS) or [None])[-1])

    # (depth-1 setpoint queues may keep only the last of each: at least one of each arrives)
    ros.spin_until(lambda: refused().get("reference", "0") != "0" and
                   refused().get("impedance", "0") != "0", 5.0,
                   "the refusals in /diagnostics", lambda: str(refused()))  # fmt: skip
    assert 1 <= int(refused()["reference"]) <= 2 and 1 <= int(refused()["impedance"]) <= 3
    status = statuses(diags, SETPOINTS)[-1]
    assert status.level == DiagnosticStatus.WARN and "refused" in status.message, status
    assert log_count(ros, "refused") >= 1
    held = len(cmds)
    ros.spin_until(lambda: len(cmds) > held + 20 and statuses(diags, CONTROL)[-1].message == "ok",
                   5.0, "commands and 'ok' after the malformed setpoints")  # fmt: skip
    faults = [
        (lambda: ref.publish(trajectory([(math.nan, 0.0, 0.0)])), "non-finite reference",
         lambda: ref.publish(trajectory([(0.0, 0.0, 0.0)]))),
        (lambda: imp.publish(c.float_array(KIT, [math.nan, 10.0])), "impedance refused",
         lambda: imp.publish(c.float_array(KIT, [50.0, 10.0]))),
        (lambda: imp.publish(c.float_array(KIT, [-5.0, 10.0])), "impedance refused",
         lambda: imp.publish(c.float_array(KIT, [50.0, 10.0]))),
    ]  # fmt: skip
    for send, fault, restore in faults:
        n = len(statuses(diags, CONTROL))
        send()
        expect_fault(ros, diags, fault, n)
        restore()
        ros.spin_until(lambda: statuses(diags, CONTROL)[-1].message == "ok", 5.0,
                       f"'ok' after a valid setpoint following {fault!r}")  # fmt: skip
    ros.check_alive()
    assert_volts_safe(cmds, "bad setpoints")
    print(f"setpoints: {len(cmds)} commands in range; log refusals {log_count(ros, 'refused')}")


def log_count(ros: Ros, word: str, name: str = "controller") -> int:
    """Lines of a node's stderr log that contain ``word``."""
    path = ros.logs / f"{name}.err"
    return sum(word in line for line in path.read_text(errors="replace").splitlines())


def set_params(ros: Ros, node: str, params: list[Parameter]) -> list[Any]:
    request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in params])
    return list(ros.call(SetParameters, f"{NS}/{node}/set_parameters", request).results)


def get_param(ros: Ros, node: str, name: str) -> Any:
    request = GetParameters.Request(names=[name])
    response = ros.call(GetParameters, f"{NS}/{node}/get_parameters", request)
    return parameter_value_to_python(response.values[0])


T = Parameter.Type
BAD_PARAMS: list[tuple[str, Any, Any]] = [
    ("S_d", T.STRING, "stiff"),  # wrong type
    ("S_d", T.DOUBLE, math.nan),
    ("S_d", T.DOUBLE, -1.0),  # out of range
    ("b", T.DOUBLE, math.inf),
    ("dob_gain", T.DOUBLE, 0.0),  # must be > 0
    ("u_min", T.DOUBLE, 1e9),  # >= v_max^2
    ("admissibility", T.STRING, "bogus"),
    ("dob_enabled", T.DOUBLE, 1.0),
    ("v_max", T.DOUBLE, 20000.0),  # read-only
    ("stale_timeout", T.DOUBLE, 10.0),  # read-only
]


def test_controller_bad_runtime_parameters(ros: Ros) -> None:
    """SetParameters with wrong types, NaN / inf, out-of-range and read-only keys: each
    refused with a reason, the previous value kept, the controller still in range."""
    _feed, cmds, _ = start_controller(ros)
    before = {key: get_param(ros, "controller", key) for key, _, _ in BAD_PARAMS}
    reasons = {}
    for key, kind, value in BAD_PARAMS:
        (result,) = set_params(ros, "controller", [Parameter(key, kind, value)])
        assert not result.successful, f"{key} = {value!r} accepted"
        assert result.reason.strip(), f"{key} = {value!r} refused without a reason"
        assert get_param(ros, "controller", key) == before[key], f"{key} changed"
        reasons[f"{key}={value!r}"] = result.reason
    ok = set_params(ros, "controller", [Parameter("S_d", T.DOUBLE, 60.0)])[0]
    assert ok.successful and get_param(ros, "controller", "S_d") == 60.0
    ros.spin_for(0.3)
    ros.check_alive()
    assert_volts_safe(cmds, "bad parameters")
    print("parameters refused: " + "; ".join(f"{k}: {r}" for k, r in reasons.items()))


# --- the plant: bad commands, forces, bursts -----------------------------------------------

TIGHT_BURST = 5000  # commands published back to back after the paced burst
BAD_COMMANDS = [[math.nan, 100.0], [100.0, -math.inf], [-1e300, 0.0], [math.nan, math.nan],
                [1.0], [1.0, 2.0, 3.0], []]  # fmt: skip


def test_plant_bad_commands_forces_and_burst(ros: Ros) -> None:
    """voltage_command NaN / inf / negative / wrong length / empty, external_force NaN / inf:
    each rejection counted in /diagnostics; a 10x burst of valid and bad commands (1e300
    clamped): the plant stays up, plant_state finite, V1, V2 in [0, v_max]."""
    ps = plant_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    cmd = ros.node.create_publisher(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    force = ros.node.create_publisher(WrenchStamped, "external_force", to_qos(c.COMMAND_QOS))
    ros.start_node("plant", RT_PLANT)
    ros.wait_matched(cmd, "the plant's voltage_command subscription")
    ros.wait_matched(force, "the plant's external_force subscription")
    ros.spin_until(lambda: len(ps) > 50, 30.0, "plant_state")
    for values in BAD_COMMANDS:
        cmd.publish(c.float_array(KIT, values))
    for value in (math.nan, math.inf, -math.inf):
        force.publish(c.load_cell(KIT, 0.0, value))
    n_bad = len(BAD_COMMANDS) + 3
    ros.spin_until(lambda: rejected(diags) >= n_bad, 10.0, f"{n_bad} rejections reported",
                   lambda: str(key_values(statuses(diags, COMMANDS)[-1])))  # fmt: skip
    ros.spin_for(1.2)  # the periodic report: nothing more was rejected
    assert rejected(diags) == n_bad, key_values(statuses(diags, COMMANDS)[-1])
    status = statuses(diags, COMMANDS)[-1]
    assert status.level == DiagnosticStatus.WARN, status
    sent = burst_commands(ros, cmd, 10.0 * RT_RATE_HZ, 1.0)
    ros.spin_for(1.2)
    ros.check_alive()
    counts = key_values(statuses(diags, COMMANDS)[-1])
    assert n_bad < int(counts["rejected"]) <= n_bad + sent["bad"], (counts, sent)
    # every command sent reached the callback or is counted lost (overwritten in the plant's
    # 10-deep queue: it acts on the newest), by publication sequence numbers
    tight = c.float_array(KIT, [100.0, 100.0])
    for _ in range(TIGHT_BURST):  # as fast as this process can: the queue overflows
        cmd.publish(tight)
    total = len(BAD_COMMANDS) + sent["valid"] + sent["bad"] + TIGHT_BURST

    def accounted() -> int:
        found = statuses(diags, f"{NS}/plant: traffic")
        values = key_values(found[-1]) if found else {}
        return int(values.get("voltage_command received", 0)) + int(
            values.get("voltage_command lost", 0))  # fmt: skip

    ros.spin_until(lambda: accounted() >= total - 10, 60.0, "the plant to account for every "
                   "command", lambda: f"{accounted()} of {total}")  # fmt: skip
    traffic = key_values(statuses(diags, f"{NS}/plant: traffic")[-1])
    received, lost = int(traffic["voltage_command received"]), int(traffic["voltage_command lost"])
    assert abs(total - received - lost) <= 10 and traffic["voltage_command late"] == "0", (
        total, traffic)  # fmt: skip
    t, rows = ps.since(-math.inf)
    assert np.all(np.isfinite(rows)), "non-finite plant_state"
    v = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    assert v.min() >= 0.0 and v.max() <= V_MAX, (v.min(), v.max())
    assert v.max() >= 0.5 * V_MAX, "the clamped 1e300 commands of the burst were not applied"
    print(f"plant: {n_bad} rejections counted; burst {sent}: {received} received, {lost} "
          f"counted lost of {total} sent; counts {counts}; V in "
          f"[{v.min():g}, {v.max():g}] V over {len(t)} plant_state")  # fmt: skip


def burst_commands(ros: Ros, pub: Any, rate: float, seconds: float) -> dict[str, int]:
    """Publish at ``rate`` for ``seconds``: 1e300 (clamped to v_max) and every 4th a NaN."""
    sent = {"valid": 0, "bad": 0}

    def tick() -> None:
        bad = (sent["valid"] + sent["bad"]) % 4 == 3
        pub.publish(c.float_array(KIT, [math.nan, 0.0] if bad else [1e300, 1e300]))
        sent["bad" if bad else "valid"] += 1

    timer = ros.node.create_timer(1.0 / rate, tick)
    ros.spin_for(seconds)
    timer.cancel()
    return sent


# --- faults: a killed plant -------------------------------------------------------------------


def test_plant_killed_controller_stale_zero_volts(ros: Ros) -> None:
    """kill -9 of the plant: the controller reports stale measurements (ERROR) and commands
    0 V within stale_timeout (+ margin), and holds 0 V."""
    cmds = commands(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(lambda: len(cmds) > 100 and min(cmds[-1].data) > 1000.0, 40.0,
                   "the controller to drive the supplies (> 1 kV)")  # fmt: skip
    n_cmd, n_diag, n_arrays = len(cmds), len(statuses(diags, CONTROL)), len(diags)
    ros.watched.discard("plant")
    ros.procs["plant"].kill()
    killed, killed_wall = time.monotonic(), time.time()
    ros.spin_until(lambda: any(list(m.data) == [0.0, 0.0] for m in cmds[n_cmd:]), 3.0,
                   "voltage_command [0, 0] after the plant was killed")  # fmt: skip
    first = next(i for i in range(n_cmd, len(cmds)) if list(cmds[i].data) == [0.0, 0.0])
    received = cmds.wall[first] - killed
    expect_fault(ros, diags, "measurements stale", n_diag)
    reaction = stale_stamp(diags, n_arrays) - killed_wall
    ros.spin_for(0.5)
    ros.check_alive()
    assert all(list(m.data) == [0.0, 0.0] for m in cmds[first:]), "non-zero after stale"
    assert reaction <= 0.05 + 0.15, f"0 V {reaction * 1e3:.0f} ms after the kill"
    assert_volts_safe(cmds, "plant killed")
    print(f"plant killed: 0 V commanded {reaction * 1e3:.0f} ms after the kill (received here "
          f"after {received * 1e3:.0f} ms), stale reported")  # fmt: skip
