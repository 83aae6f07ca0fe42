"""Managed (lifecycle) plant and controller over real DDS: every transition is driven through
the lifecycle_msgs services from this test process (the nodes run in processes of their own),
and the voltages are checked against what each state promises (README "Lifecycle"):
unconfigured and inactive-before-the-first-activate publish nothing but /diagnostics; active
supplies follow the commands; deactivate ramps both supplies to 0 V at the ramp rate, refuses
commands, keeps publishing; an exception takes error processing to 0 V, unconfigured."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_harness import (  # noqa: E402
    KIT,
    NS,
    PLANT_IDX,
    RT_CONTROLLER,
    RT_PLANT,
    Ros,
    Series,
    TransitionEvents,
    available_transitions,
    change_state,
    lifecycle_state,
    plant_state,
    ros_value,
    transition_events,
)
from std_msgs.msg import Float64MultiArray  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.analysis.events import diagnostic_events  # noqa: E402
from deva_ros.bag.reader import read_bag  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]
V1, V2 = PLANT_IDX["V1"], PLANT_IDX["V2"]
WATCHDOG, RAMP = 0.05, 1.0e4  # s, V/s (1e4: enough samples on a 2 kV ramp at 250 Hz)
MANAGED = {"autostart": False}
PLANT = {**RT_PLANT, **MANAGED, "supply.watchdog_timeout": WATCHDOG,
         "supply.watchdog_ramp_rate": RAMP}  # fmt: skip
CONTROLLER = {**RT_CONTROLLER, **MANAGED}
EXIT_LIMIT = 15.0  # s for a node to exit after its shutdown transition (teardown bounded)


def _statuses(diags: list[DiagnosticArray], suffix: str) -> list[dict[str, str]]:
    """The values (plus 'message') of every status named '...SUFFIX', in order."""
    return [{"message": s.message, **{kv.key: kv.value for kv in s.values}}
            for d in diags for s in d.status if s.name.endswith(suffix)]  # fmt: skip


def _no_publisher_for(ros: Ros, topics: list[str], seconds: float) -> None:
    """For ``seconds``: no process publishes any of ``topics`` (nothing can be published)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ros.spin_for(0.1)
        found = {t: ros.node.count_publishers(t) for t in topics}
        assert not any(found.values()), f"publishers while unconfigured: {found}"


def _ramp_to_zero(ps: Series, t0: float, what: str) -> str:
    """Both supplies reach 0 V within WATCHDOG + V0 / RAMP (+ 0.3 s) of ROS time t0, in the
    plant's stamps, on a ramp at RAMP (2 %); a summary."""
    t, rows = ps.since(t0)
    v = rows[:, [V1, V2]]
    zero = np.flatnonzero((v == 0.0).all(axis=1))
    assert len(zero), f"{what}: never 0 V; last V {v[-1] if len(v) else None}"
    v0 = float(v[0].max())
    bound = WATCHDOG + v0 / RAMP
    took = t[zero[0]] - t0
    assert took <= bound + 0.3, f"{what}: 0 V {took:.3f} s (plant time) after, > {bound:.3f} s"
    for j in range(2):
        col = v[: zero[0] + 1, j]
        mid = (col < 0.8 * col[0]) & (col > 0.2 * col[0])
        trace = ", ".join(
            f"{(tt - t0) * 1e3:.0f} ms {x:.0f} V" for tt, x in zip(t, col, strict=False)
        )
        assert mid.sum() >= 3, f"{what}: too few samples on the ramp of V{j + 1}: {trace}"
        slope = -np.polyfit(t[: zero[0] + 1][mid], col[mid], 1)[0]
        assert slope == pytest.approx(RAMP, rel=0.02), f"V{j + 1} ramps at {slope:g}: {trace}"
    return f"{v0:.0f} V -> 0 V in {took * 1e3:.0f} ms (bound {bound * 1e3:.0f} ms)"


def _exits_cleanly(ros: Ros, name: str) -> str:
    """The process ``name`` exits with status 0 within EXIT_LIMIT; its stderr."""
    ros.watched.discard(name)
    proc = ros.procs[name]
    deadline = time.monotonic() + EXIT_LIMIT
    while proc.poll() is None and time.monotonic() < deadline:
        ros.spin_for(0.1)
    assert proc.poll() == 0, f"{name}: status {proc.poll()} after shutdown{ros.log_tail(name)}"
    return (ros.logs / f"{name}.err").read_text()


def _commanded_plant(ros: Ros) -> tuple[Series, TransitionEvents, list[DiagnosticArray]]:
    """A managed plant commanded [2000, 1500] V at 100 Hz by this test; its plant_state,
    transition events and the /diagnostics, recorded from before it starts."""
    ps = plant_state(ros)
    events = transition_events(ros, "plant")
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    cmd = ros.node.create_publisher(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    ros.node.create_timer(0.01, lambda: cmd.publish(c.voltage_command(KIT, 2000.0, 1500.0)))
    ros.start_node("plant", PLANT)
    return ps, events, diags


def test_plant_transitions_drive_the_supplies(ros: Ros) -> None:
    """The plant through every transition, commanded [2000, 1500] V at 100 Hz throughout:
    unconfigured (autostart false) nothing is published and only configure / shutdown are
    offered; invalid transitions are refused; configure builds the publishers but time starts
    at activate; active follows the commands; deactivate ramps to 0 V at the ramp rate and
    holds 0 V while still publishing; re-activate follows again; cleanup releases the topics,
    configure + activate build a fresh model that follows; shutdown exits 0."""
    ps, events, diags = _commanded_plant(ros)
    assert lifecycle_state(ros, "plant") == "unconfigured"
    assert available_transitions(ros, "plant") == {"configure", "shutdown"}
    _no_publisher_for(ros, ["plant_state", "joint_states", "load_cell"], 1.0)
    assert not ps.rows
    ros.spin_until(events.matched, 30, "transition_event matched")

    for wrong in (Transition.TRANSITION_ACTIVATE, "deactivate", "cleanup", 99):
        assert not change_state(ros, "plant", wrong), f"{wrong} accepted while unconfigured"
    assert lifecycle_state(ros, "plant") == "unconfigured"
    ros.check_alive()

    assert change_state(ros, "plant", "configure")
    assert lifecycle_state(ros, "plant") == "inactive"
    assert available_transitions(ros, "plant") == {"activate", "cleanup", "shutdown"}
    assert not change_state(ros, "plant", "configure"), "configure accepted while inactive"
    ros.spin_for(0.5)
    assert not ps.rows, "plant_state before the first activate"

    assert change_state(ros, "plant", "activate")
    ros.spin_until(lambda: ps.rows and ps.last("V1") > 1990.0 and ps.last("V2") > 1490.0, 10,
                   "V1, V2 to follow [2000, 1500] V once active",
                   lambda: f"V1 {ps.last('V1'):.0f}, V2 {ps.last('V2'):.0f}")  # fmt: skip

    asked = ros.node.get_clock().now().nanoseconds * 1e-9
    assert change_state(ros, "plant", "deactivate")
    assert lifecycle_state(ros, "plant") == "inactive"
    ros.spin_until(lambda: ps.last("V1") == 0.0 and ps.last("V2") == 0.0, 10,
                   "V1 = V2 = 0 V after deactivate")  # fmt: skip
    # the plant's own time of the transition: the stamp of the statuses its deactivate
    # published (ROS time, as its stamps), not this test's request (service latency)
    t_off = next(
        c.stamp_seconds(d)
        for d in diags
        for s in d.status
        if s.name.endswith("plant: lifecycle") and s.message == "deactivating"
    )
    assert t_off - asked < 2.0, f"deactivate took {t_off - asked:.3f} s to reach the plant"
    summary = _ramp_to_zero(ps, t_off, "deactivate")
    n, t_zero = len(ps), ps.t[-1]
    ros.spin_for(0.6)  # commands keep coming: refused, 0 V held, measurements go on
    _, rows = ps.since(t_zero)
    assert len(ps) - n >= 0.5 * 0.6 * RT_PLANT["sensor_rate_hz"], "inactive: too few samples"
    assert np.all(rows[:, [V1, V2]] == 0.0), f"inactive, commanded: V up to {rows.max():.0f}"
    ros.spin_until(lambda: int(_statuses(diags, "plant: commands")[-1]["ignored"]) > 0, 5,
                   "the plant's commands status to count ignored commands")  # fmt: skip
    assert _statuses(diags, "plant: lifecycle")[-1]["state"] == "inactive"

    assert change_state(ros, "plant", "activate")
    ros.spin_until(lambda: ps.last("V1") > 1990.0, 10, "V1 to follow 2000 V again")

    assert change_state(ros, "plant", "deactivate") and change_state(ros, "plant", "cleanup")
    assert lifecycle_state(ros, "plant") == "unconfigured"
    _no_publisher_for(ros, ["plant_state", "joint_states", "load_cell"], 0.5)
    n = len(ps)
    assert change_state(ros, "plant", "configure") and change_state(ros, "plant", "activate")
    ros.spin_until(lambda: len(ps) > n and ps.last("V1") > 1990.0, 20,
                   "V1 to follow 2000 V after cleanup, configure, activate")  # fmt: skip
    assert change_state(ros, "plant", "shutdown")
    err = _exits_cleanly(ros, "plant")
    assert "periods published" in err, err[-500:]
    ros.spin_for(0.3)
    expected = [("unconfigured", "configuring"), ("configuring", "inactive"),
                ("inactive", "activating"), ("activating", "active"),
                ("active", "deactivating"), ("deactivating", "inactive"),
                ("inactive", "activating"), ("activating", "active"),
                ("active", "deactivating"), ("deactivating", "inactive"),
                ("inactive", "cleaningup"), ("cleaningup", "unconfigured"),
                ("unconfigured", "configuring"), ("configuring", "inactive"),
                ("inactive", "activating"), ("activating", "active"),
                ("active", "shuttingdown"), ("shuttingdown", "finalized")]  # fmt: skip
    assert events == expected
    print(f"deactivate: {summary}; {len(events)} transition events")


def _start_named(ros: Ros, kind: str, name: str, params: dict[str, object]) -> None:
    """A node of ``kind`` under the node name ``name`` (several of a kind in one domain)."""
    cmd = [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", "--ros-args",
           "-r", f"__node:={name}"]  # fmt: skip
    for key, value in params.items():
        cmd += ["-p", f"{key}:={ros_value(value)}"]
    ros.start(name, cmd)


def test_shutdown_from_unconfigured_and_inactive_ends_the_process(ros: Ros) -> None:
    """shutdown from unconfigured and from inactive, for plant and controller (from active:
    the test above): each process exits 0, its summary on stderr, finalized reported."""
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    nodes = {"plant_u": "plant", "plant_i": "plant", "controller_u": "controller",
             "controller_i": "controller"}  # fmt: skip
    for name, kind in nodes.items():
        _start_named(ros, kind, name, PLANT if kind == "plant" else CONTROLLER)
    for name in nodes:
        state = lifecycle_state(ros, name)
        assert state == "unconfigured", f"{name}: {state}{ros.log_tail(name)}"
        if name.endswith("_i"):
            assert change_state(ros, name, "configure"), name
            assert lifecycle_state(ros, name) == "inactive", name
    for name in nodes:
        assert change_state(ros, name, "shutdown"), name
    for name in nodes:
        err = _exits_cleanly(ros, name)
        assert "periods" in err and "Traceback" not in err, f"{name}: {err[-800:]}"
    ros.spin_for(0.3)
    for name in nodes:
        states = [s["state"] for s in _statuses(diags, f"{name}: lifecycle")]
        assert states and states[-1] == "finalized", f"{name}: {states}"


def test_controller_transitions_and_killed_controller(ros: Ros) -> None:
    """Plant and controller unconfigured (nothing on voltage_command), brought up as bringup
    does; deactivating the controller commands 0 V once and stops it (the plant's supplies go
    to 0 V); re-activating resumes the loop; a controller killed while active still trips the
    plant's watchdog: 0 V within watchdog_timeout + V / ramp_rate."""
    ps = plant_state(ros)
    commands = ros.messages(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    ros.start_node("plant", PLANT)
    ros.start_node("controller", CONTROLLER)
    assert lifecycle_state(ros, "controller") == "unconfigured"
    assert lifecycle_state(ros, "plant") == "unconfigured"
    _no_publisher_for(ros, ["voltage_command", "controller_state", "plant_state"], 1.0)
    for name, transition in (("plant", "configure"), ("controller", "configure"),
                             ("plant", "activate")):  # fmt: skip
        assert change_state(ros, name, transition), f"{name} {transition}"
    ros.spin_for(0.5)
    assert not commands, "voltage_command from an inactive controller"
    assert change_state(ros, "controller", "activate")

    def driving() -> bool:
        t, rows = ps.window(0.2)
        return len(t) > 20 and t[-1] - t[0] > 0.15 and rows[:, [V1, V2]].min() > 1000.0

    ros.spin_until(driving, 40, "the loop to drive V1, V2 > 1 kV for 0.2 s")
    assert change_state(ros, "controller", "deactivate")
    ros.spin_until(lambda: list(commands[-1].data) == [0.0, 0.0], 5,
                   "the deactivated controller's 0 V command")  # fmt: skip
    n = len(commands)
    ros.spin_for(0.5)
    assert len(commands) == n, f"{len(commands) - n} commands from a deactivated controller"
    ros.spin_until(lambda: ps.last("V1") == 0.0 and ps.last("V2") == 0.0, 10,
                   "the supplies to 0 V after the controller's 0 V")  # fmt: skip

    assert change_state(ros, "controller", "activate")
    ros.spin_until(driving, 40, "the loop to resume after re-activate")
    ros.watched.discard("controller")
    ros.procs["controller"].send_signal(signal.SIGKILL)
    killed = ros.node.get_clock().now().nanoseconds * 1e-9
    ros.procs["controller"].wait(timeout=10)
    ros.spin_until(lambda: ps.last("V1") == 0.0 and ps.last("V2") == 0.0, 10,
                   "the watchdog to ramp V1, V2 to 0 V")  # fmt: skip
    print("killed controller:", _ramp_to_zero(ps, killed, "after the kill"))
    assert lifecycle_state(ros, "plant") == "active"


def _set_parameters(ros: Ros, node: str, values: dict[str, object]) -> list[bool]:
    """SetParameters on the node of full name ``node``, one result per value."""
    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    )
    return [r.successful for r in ros.call(SetParameters, f"{node}/set_parameters",
                                           request).results]  # fmt: skip


# a contact wall 1 mm inside the films' travel, stiff beyond what the implicit solve handles
# (1e18 N/m: 'implicit stage did not converge' within a few ms): an exception in the tick
UNSOLVABLE = {
    "environment.wall_stiffness": 1e18,
    "environment.wall_damping": 1e18,
    "environment.wall_position": -0.001,
    "environment.contact_enabled": True,
}


def test_exception_in_a_callback_takes_the_error_path_to_0_volts(ros: Ros) -> None:
    """A managed plant driven at [2000, 1500] V whose physics step raises (a run-time
    environment the solver cannot integrate): active -> deactivating -> errorprocessing ->
    unconfigured, the last supply statuses at 0 V, the error in the lifecycle status, its
    topics gone, the process alive; configure + activate again (a fresh model, the wall off)
    resume. A standalone plant (autostart) ends with exit status 1 instead."""
    ps, events, diags = _commanded_plant(ros)
    rate = ros_value(RT_PLANT["sensor_rate_hz"])
    standalone = [sys.executable, "-m", "deva_ros.nodes.plant_node", "--ros-args",
                  "-r", "__ns:=/standalone", "-p", f"sensor_rate_hz:={rate}"]  # fmt: skip
    ros.start("standalone", standalone)
    ros.spin_until(events.matched, 30, "transition_event matched")
    assert change_state(ros, "plant", "configure") and change_state(ros, "plant", "activate")
    ros.spin_until(lambda: ps.last("V1") > 1990.0, 10, "V1 to follow 2000 V")
    assert all(_set_parameters(ros, f"{NS}/plant", UNSOLVABLE))
    ros.spin_until(lambda: ("errorprocessing", "unconfigured") in events, 20,
                   "error processing after the exception", lambda: str(events))  # fmt: skip
    assert events[-3:] == [("active", "deactivating"), ("deactivating", "errorprocessing"),
                           ("errorprocessing", "unconfigured")], events  # fmt: skip
    assert lifecycle_state(ros, "plant") == "unconfigured"
    ros.check_alive()  # a managed node waits for its manager

    def reported() -> bool:
        states = _statuses(diags, "plant: lifecycle")
        return bool(states) and states[-1]["state"] == "unconfigured"

    ros.spin_until(reported, 10, "the lifecycle status after the error")
    last = _statuses(diags, "plant: lifecycle")[-1]
    assert "SimulationError" in last["message"] and "converge" in last["message"], last
    supplies = [_statuses(diags, f"plant: supply{i}")[-1] for i in (1, 2)]
    assert [float(s["voltage_V"]) for s in supplies] == [0.0, 0.0], supplies
    _no_publisher_for(ros, ["plant_state", "joint_states"], 0.5)

    assert all(_set_parameters(ros, f"{NS}/plant", {"environment.contact_enabled": False}))
    n = len(ps)
    assert change_state(ros, "plant", "configure") and change_state(ros, "plant", "activate")
    ros.spin_until(lambda: len(ps) > n and ps.last("V1") > 1990.0, 20,
                   "V1 to follow 2000 V after configure + activate")  # fmt: skip
    assert _statuses(diags, "plant: lifecycle")[-1]["message"] == "active"

    ros.watched.discard("standalone")
    assert all(_set_parameters(ros, "/standalone/plant", UNSOLVABLE))
    proc = ros.procs["standalone"]
    deadline = time.monotonic() + EXIT_LIMIT
    while proc.poll() is None and time.monotonic() < deadline:
        ros.spin_for(0.1)
    err = (ros.logs / "standalone.err").read_text()
    assert proc.poll() == 1, f"standalone plant: status {proc.poll()}{ros.log_tail('standalone')}"
    assert "nothing manages this node: exiting" in err, err[-1500:]


def test_bringup_steps_plant_then_controller_and_records_the_transitions(
    tmp_path: Path, domain: int
) -> None:
    """bringup (lockstep, 0.3 s of fig8) starts plant and controller unconfigured and steps
    them in order: configure plant, configure controller, activate plant, activate
    controller; the bag's /diagnostics has each node's lifecycle states, which analyze lists
    as events, the plant's ending finalized."""
    ran = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.bringup", "--scenario", "fig8", "--mode",
         "lockstep", "--out", str(tmp_path), "--set", "duration=0.3"],
        env=dict(os.environ), capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stdout + ran.stderr
    step = re.compile(r"bringup: (\w+: \w+) done( \(a request or its answer was lost.*\))?$")
    steps = [m[1] for line in ran.stderr.splitlines() if (m := step.match(line))]
    assert steps == ["plant: configure", "controller: configure",
                     "plant: activate", "controller: activate"], ran.stderr  # fmt: skip
    for node in ("plant", "controller"):
        log = (tmp_path / "logs" / f"{node}.log").read_text()
        assert "unconfigured: waiting for the configure transition" in log, log[-2000:]
    rows = read_bag(tmp_path / "fig8_bag").diagnostics
    for node in ("plant", "controller"):
        states = [r.message for r in rows if r.name == f"/deva/{node}: lifecycle"]
        assert states and states[-1] == "finalized" and "active" in states, (node, states)
    found = diagnostic_events(rows, rows[0].t)
    assert found.by_kind.get("lifecycle", 0) >= 2, found
