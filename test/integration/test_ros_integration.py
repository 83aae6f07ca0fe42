"""Multi-process ROS 2 integration tests: the plant, controller and reference nodes (and
``bringup``) as separate processes over real DDS, observed by a test node (harness:
test/ros_harness.py). Timing assertions are tolerant (a loaded 2-core machine delays and drops
real-time periods); physics ones strict.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.cli.bringup import node_params  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402
from deva_ros.scenarios import ClosedLoopScenario, load_scenario  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

from ros_harness import (  # noqa: E402
    CONTROLLER_IDX,
    KIT,
    NS,
    PLANT_IDX,
    REPO,
    RT_CONTROLLER,
    RT_PLANT,
    Ros,
    compare_to_offline,
    controller_state,
    force_publisher,
    plant_state,
    wait_settled,
    write_scenario,
)

# --- 1. lockstep exactness ------------------------------------------------------------------

LOCKSTEP_OVERRIDES: dict[str, Any] = {
    "duration": 2.5,  # ~20 s of lockstep at ~120-230 periods/s
    "external_force.step_times": [0.5, 1.2, 1.9, 45.0],  # fig8's F_int steps, early
}


def _set_args(overrides: Mapping[str, Any]) -> list[str]:
    out = []
    for key, value in overrides.items():
        text = "[" + ",".join(repr(v) for v in value) + "]" if isinstance(value, list) else value
        out += ["--set", f"{key}={text}"]
    return out


def test_bringup_lockstep_bag_equals_offline(ros: Ros, tmp_path: Path) -> None:
    """``bringup --mode lockstep``: the bag's plant_state delta equals run_closed_loop."""
    scenario = load_scenario("fig8", LOCKSTEP_OVERRIDES)
    assert isinstance(scenario, ClosedLoopScenario)
    out = tmp_path / "out"
    ps = plant_state(ros)
    forces = ros.messages(WrenchStamped, "external_force", to_qos(c.COMMAND_QOS, reliable=True))
    cmd = [sys.executable, "-m", "deva_ros.cli.bringup", "--scenario", "fig8",
           "--mode", "lockstep", "--out", str(out), *_set_args(LOCKSTEP_OVERRIDES)]  # fmt: skip
    proc = ros.start("bringup", cmd, watch=False)
    end = scenario.duration

    def wrong_forces() -> str:
        bad = [
            (c.stamp_seconds(m), c.axial_force(m))
            for m in forces
            if c.axial_force(m) != scenario.external_force.sample(c.stamp_seconds(m))[0]
        ]
        if not bad:
            return f"{len(forces)} external_force messages as in the scenario"
        return (
            f"{len(bad)} of {len(forces)} external_force messages differ from the scenario, "
            f"first at t = {bad[0][0]:.3f} s: {bad[0][1]:g} N instead of "
            f"{scenario.external_force.sample(bad[0][0])[0]:g} N"
        )

    ros.spin_until(
        lambda: proc.poll() is not None or (ps.t and ps.t[-1] > end + 1.0),
        60.0,
        "bringup to finish",
        lambda: (
            f"plant_state up to t = {ps.t[-1] if ps.t else math.nan:.3f} s; "
            f"{wrong_forces()}{ros.log_tail('bringup')}"
        ),
    )
    if proc.poll() is None:
        pytest.fail(
            f"bringup did not stop the nodes at the scenario's end ({end:g} s): plant_state "
            f"reached t = {ps.t[-1]:.3f} s, bringup still running; {wrong_forces()}"
        )
    assert proc.returncode == 0, f"bringup exited {proc.returncode}{ros.log_tail('bringup')}"
    from deva_ros.bag.reader import read_topics

    topics = read_topics(out / "fig8_bag")
    state = topics["plant_state"]
    text = compare_to_offline(scenario, state["t"], state["plant_delta"], source="in the bag")
    for made in ("fig8.csv", "fig8.png"):
        assert (out / made).is_file(), f"bringup wrote no {made}"
    print(f"bringup lockstep: {text}; {wrong_forces()}")


def test_lockstep_nodes_equal_offline(ros: Ros, tmp_path: Path) -> None:
    """Plant, controller and reference in lockstep (the parameter files bringup writes): the
    plant's delta equals the offline closed loop at every control period to 1e-9 m."""
    scenario = load_scenario("fig8", LOCKSTEP_OVERRIDES)
    assert isinstance(scenario, ClosedLoopScenario)
    path = write_scenario(tmp_path / "fig8_short.yaml", LOCKSTEP_OVERRIDES)
    assert load_scenario(str(path)) == scenario
    files = {}
    for name, text in node_params(scenario, "lockstep").items():
        files[name] = tmp_path / f"{name}.yaml"
        files[name].write_text(text, encoding="utf-8")
    ps = plant_state(ros)
    # the plant first: it waits for the controller and the force player, and its first
    # (volatile) plant_state must not go out before this test's subscription is matched
    ros.start_node("plant", params_file=files["plant"])
    ros.spin_until(lambda: ps.sub.get_publisher_count() > 0, 30.0, "the plant's plant_state")
    ros.start_node("controller", params_file=files["controller"])
    ros.start_node("reference", {"scenario": str(path)}, params_file=files["reference"])
    last = (scenario.duration / scenario.controller.period - 1) * scenario.controller.period
    started = time.monotonic()
    ros.spin_until(
        lambda: ps.t and ps.t[-1] >= last - 1e-9,
        55.0,
        f"lockstep plant_state to reach t = {last:g} s",
        lambda: (
            f"plant_state up to t = {ps.t[-1] if ps.t else math.nan:.3f} s "
            f"({len(ps)} periods){ros.log_tail('plant', 3)}"
        ),
    )
    wall = time.monotonic() - started
    t, rows = ps.since(-1.0)
    assert np.all(np.diff(t) > 0), "lockstep plant_state stamps must increase"
    text = compare_to_offline(scenario, t, rows[:, PLANT_IDX["delta"]])
    print(f"lockstep nodes: {text}; {len(t) / wall:.0f} periods/s wall")


# --- 2. real-time fig8 ----------------------------------------------------------------------


def test_realtime_fig8_steady_error(ros: Ros, tmp_path: Path) -> None:
    """Real time, fig8 with early F_int steps: e = delta - delta_d settles at F_int / S_d."""
    steps = {"external_force.step_times": [1.0, 6.0, 45.0, 50.0]}
    values = {"external_force.step_values": [0.1, -0.05, 0.1, -0.1]}
    path = write_scenario(tmp_path / "fig8_rt.yaml", {**steps, **values})
    scenario = load_scenario(str(path))
    assert isinstance(scenario, ClosedLoopScenario)
    S_d = scenario.S_d.offset
    ps = plant_state(ros)
    cs = controller_state(ros)
    refs = ros.messages(JointTrajectory, "reference", to_qos(c.SETPOINT_QOS))
    imps = ros.messages(Float64MultiArray, "impedance", to_qos(c.SETPOINT_QOS))
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(
        lambda: len(ps) and min(ps.last("V1"), ps.last("V2")) > 1000.0,
        40.0,
        "the controller to drive the supplies (> 1 kV)",
    )
    ros.start_node("reference", {"scenario": str(path)})
    ros.spin_until(lambda: refs, 30.0, "the reference node's first reference")

    def delta_d() -> float:
        return float(refs[-1].points[0].positions[0])

    found = []
    for force in (scenario.external_force.sample(3.0)[0], scenario.external_force.sample(8.0)[0]):
        ros.spin_until(
            lambda f=force: ps.t and abs(ps.last("F_int") - f) < 1e-12,
            20.0,
            f"F_int = {force:g} N from the reference node",
            lambda: f"F_int = {ps.last('F_int'):g} N",
        )
        e = wait_settled(ros, ps, force, S_d, 4.5, delta_d=delta_d(), rtol=0.02)
        assert list(imps[-1].data) == [S_d, scenario.b.offset]
        found.append(f"F {force:+g} N: e {e * 1e3:.4f} mm (F/S_d {force / S_d * 1e3:.4f})")
    # the controller's own report: its e is the plant's (ideal sensors), with S_d of the scenario
    t, rows = ps.window(2.0)
    by_stamp = dict(zip(t, rows[:, PLANT_IDX["delta"]], strict=True))
    t_c, report = cs.window(2.0)
    pairs = [
        (report[i, CONTROLLER_IDX["e"]], by_stamp[tc] - delta_d())
        for i, tc in enumerate(t_c)
        if tc in by_stamp
    ]
    assert len(pairs) > 50, f"only {len(pairs)} controller_state stamps match plant_state"
    worst = max(abs(a - b) for a, b in pairs)
    assert worst < 1e-12, f"controller e differs from the plant's delta - delta_d by {worst:g} m"
    assert np.all(report[:, CONTROLLER_IDX["S_d"]] == S_d)
    print(
        f"realtime fig8: {'; '.join(found)}; plant_state {len(t) / (t[-1] - t[0]):.0f} Hz; "
        f"controller e = plant e on {len(pairs)} stamps"
    )


# --- 3. bad parameter files -----------------------------------------------------------------

BAD_FILES = {
    "plant-mass": ("plant", "/**/plant:\n  ros__parameters:\n    mass: -1.0\n", "mass"),
    "controller-films.c2": (
        "controller",
        "/**/controller:\n  ros__parameters:\n    films:\n      c2: 0.5\n",
        "c2",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_parameter_file_exits_2(domain: int, tmp_path: Path, case: str) -> None:
    """A node with a bad parameter file exits promptly, status 2, one stderr line naming the
    key, no traceback."""
    kind, text, key = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", "--ros-args",
           "--params-file", str(path)]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.run(
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=60, check=False
    )
    elapsed = time.monotonic() - start
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2, f"status {proc.returncode}, stderr:\n{proc.stderr}"
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{proc.stderr}"
    assert lines[0].startswith(f"{kind}: error:"), lines[0]
    assert key in lines[0], f"the line does not name {key!r}: {lines[0]}"
    print(f"{case}: exit 2 after {elapsed:.1f} s: {lines[0]}")


# --- 4. runtime S_d ------------------------------------------------------------------------


def _set_param(ros: Ros, node: str, param: Parameter) -> Any:
    request = SetParameters.Request(parameters=[param.to_parameter_msg()])
    return ros.call(SetParameters, f"{NS}/{node}/set_parameters", request).results[0]


def _get_param(ros: Ros, node: str, name: str) -> Any:
    response = ros.call(
        GetParameters, f"{NS}/{node}/get_parameters", GetParameters.Request(names=[name])
    )
    return parameter_value_to_python(response.values[0])


def test_runtime_S_d_update(ros: Ros) -> None:
    """S_d 50 -> 80 N/m at run time: accepted, e goes from F/50 to F/80; S_d = -5 refused
    with a reason, S_d stays 80 (parameter and physics)."""
    force = [0.0]
    ps = plant_state(ros)
    pub = force_publisher(ros, force)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", {**RT_CONTROLLER, "S_d": 50.0})
    ros.wait_matched(pub, "the plant's external_force subscription")
    wait_settled(ros, ps, 0.0, 50.0, 30.0, atol=2e-6)  # the loop runs, at rest
    force[0] = 0.1
    e50 = wait_settled(ros, ps, 0.1, 50.0, 10.0)

    result = _set_param(ros, "controller", Parameter("S_d", Parameter.Type.DOUBLE, 80.0))
    assert result.successful, f"S_d = 80 refused: {result.reason}"
    assert _get_param(ros, "controller", "S_d") == 80.0
    e80 = wait_settled(ros, ps, 0.1, 80.0, 10.0)

    bad = _set_param(ros, "controller", Parameter("S_d", Parameter.Type.DOUBLE, -5.0))
    assert not bad.successful, "S_d = -5 was accepted"
    assert bad.reason.strip(), "S_d = -5 refused without a reason"
    assert _get_param(ros, "controller", "S_d") == 80.0
    refused_at = ps.t[-1]
    ros.spin_until(lambda: ps.t[-1] > refused_at + 0.5, 10.0, "plant_state after the refusal")
    e_after = wait_settled(ros, ps, 0.1, 80.0, 5.0)
    print(
        f"runtime S_d: e {e50 * 1e3:.4f} mm at 50 N/m (target 2), {e80 * 1e3:.4f} mm at 80 "
        f"(target 1.25), {e_after * 1e3:.4f} after the refused -5 ({bad.reason!r})"
    )


# --- 5. invalid voltage commands -----------------------------------------------------------


def test_invalid_voltage_commands(ros: Ros) -> None:
    """NaN, inf, negative, too short / long commands: the plant stays finite, within
    [0, v_max], keeps running, and /diagnostics counts the rejections."""
    v_max = 10000.0
    ps = plant_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 10)
    pub = ros.node.create_publisher(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    ros.start_node("plant")
    ros.wait_matched(pub, "the plant's voltage_command subscription")
    ros.spin_until(lambda: len(ps) > 200, 30.0, "plant_state")
    bad = [[math.nan, 100.0], [-1.0, 100.0], [100.0], [math.inf, 0.0], [1.0, 2.0, 3.0], []]
    sent_at = ps.t[-1]
    pub.publish(c.float_array(KIT, [2.0 * v_max, 2.0 * v_max]))  # valid: clamped to v_max
    for values in bad:
        pub.publish(c.float_array(KIT, values))

    def commands_status() -> DiagnosticStatus | None:
        for array in reversed(diags):
            for status in array.status:
                if status.name.endswith("plant: commands"):
                    return status
        return None

    def counts(status: DiagnosticStatus | None) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values} if status else {}

    ros.spin_until(
        lambda: int(counts(commands_status()).get("rejected", 0)) >= len(bad),
        15.0,
        f"/diagnostics to report {len(bad)} rejected commands",
        lambda: f"last commands status: {counts(commands_status())}",
    )
    ros.spin_until(lambda: ps.t[-1] > sent_at + 1.0, 15.0, "plant_state 1 s after injection")
    status = commands_status()
    assert status is not None
    assert status.level == DiagnosticStatus.WARN, status
    assert "voltage_command" in status.message, status.message
    assert int(counts(status)["rejected"]) == len(bad), counts(status)
    assert int(counts(status)["commands"]) == 1, counts(status)
    t, rows = ps.since(-math.inf)
    assert np.all(np.isfinite(rows)), "non-finite plant_state"
    volts = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    assert volts.min() >= 0.0 and volts.max() <= v_max, (volts.min(), volts.max())
    after = t > sent_at
    assert volts[after].max() >= 0.95 * v_max, "the valid (clamped) command was not applied"
    assert np.all(np.diff(t) > 0)
    print(
        f"invalid commands: {counts(status)}, '{status.message}'; V in "
        f"[{volts.min():g}, {volts.max():g}] V over {len(t)} plant_state"
    )


# --- 6. watchdog ---------------------------------------------------------------------------


def test_controller_killed_supplies_ramp_down(ros: Ros) -> None:
    """SIGKILL of the controller: the plant's watchdog ramps V1, V2 to 0 V within
    watchdog_timeout + V / ramp_rate (+ margin), at the ramp rate. Times are the plant's stamps
    against the kill's ROS time (this test's own receive lag does not count)."""
    timeout, ramp = 0.05, 1.0e4  # (the default 5e4 V/s gives only ~5 samples on a 1 kV ramp)
    ps = plant_state(ros)
    ros.start_node(
        "plant",
        {**RT_PLANT, "supply.watchdog_timeout": timeout, "supply.watchdog_ramp_rate": ramp},
    )
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(
        lambda: len(ps) and min(ps.last("V1"), ps.last("V2")) > 1000.0,
        40.0,
        "the controller to drive the supplies (> 1 kV)",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V",
    )

    def steady_volts() -> bool:  # both supplies up for 0.2 s (no stale-measurement 0 V)
        t, rows = ps.window(0.2)
        v = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
        return t[-1] - t[0] > 0.15 and v.min() > 1000.0

    ros.spin_until(steady_volts, 20.0, "V1, V2 > 1 kV for 0.2 s")
    ros.watched.discard("controller")
    ros.procs["controller"].kill()
    killed_wall, killed_stamp = time.monotonic(), ros.node.get_clock().now().nanoseconds * 1e-9
    n = len(ps)
    ros.spin_until(
        lambda: len(ps) > n and ps.last("V1") == 0.0 and ps.last("V2") == 0.0,
        10.0,
        "V1 = V2 = 0 V after the controller was killed",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V",
    )
    v1, v2 = PLANT_IDX["V1"], PLANT_IDX["V2"]
    i_zero = next(i for i in range(n, len(ps)) if ps.rows[i][v1] == ps.rows[i][v2] == 0.0)
    wall = ps.wall[i_zero] - killed_wall
    t, rows = ps.since(killed_stamp)  # from the first sample after the kill on
    v = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    v0 = float(v[0].max())
    bound = timeout + v0 / ramp
    model = ps.t[i_zero] - killed_stamp
    assert model <= bound + 0.3, f"0 V {model:.3f} s (plant time) after the kill, > {bound:.3f}"
    assert wall <= bound + 1.5, f"0 V {wall:.3f} s (wall) after the kill, bound {bound:.3f} s"
    slopes = []
    for j in range(2):
        col = v[:, j]
        mid = (col < 0.8 * col[0]) & (col > 0.2 * col[0])
        trace = ", ".join(
            f"{(tt - killed_stamp) * 1e3:.1f} ms {vv:.0f} V" for tt, vv in zip(t, col, strict=True)
        )
        assert mid.sum() >= 3, f"too few samples on the ramp of V{j + 1}: {trace}"
        slopes.append(-np.polyfit(t[mid], col[mid], 1)[0])
        assert slopes[-1] == pytest.approx(ramp, rel=0.02), (
            f"V{j + 1} ramps at {slopes[-1]:g} V/s, not {ramp:g}: {trace}"
        )
    print(
        f"watchdog: V0 {v0:.0f} V, 0 V after {model * 1e3:.0f} ms plant time / "
        f"{wall * 1e3:.0f} ms wall (bound {bound * 1e3:.0f} ms); ramps "
        f"{slopes[0]:.0f}, {slopes[1]:.0f} V/s"
    )


# --- 7. external force --------------------------------------------------------------------


def test_external_force_moves_output(ros: Ros) -> None:
    """external_force F from a test node: load_cell force.z = F and delta moves by F / S_d."""
    S_d = 50.0
    force = [0.0]
    ps = plant_state(ros)
    loads = ros.messages(WrenchStamped, "load_cell", to_qos(c.SENSOR_QOS))
    pub = force_publisher(ros, force)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", {**RT_CONTROLLER, "S_d": S_d})
    ros.wait_matched(pub, "the plant's external_force subscription")
    delta0 = wait_settled(ros, ps, 0.0, S_d, 30.0, atol=2e-6)  # at rest, F = 0
    found = []
    for f in (0.1, -0.06):
        force[0] = f
        ros.spin_until(
            lambda f=f: loads and c.axial_force(loads[-1]) == f,
            10.0,
            f"load_cell force.z = {f:g} N",
            lambda: f"load_cell {c.axial_force(loads[-1]) if loads else math.nan:g} N",
        )
        e = wait_settled(ros, ps, f, S_d, 10.0, delta_d=delta0, rtol=0.02)
        found.append(f"F {f:+g} N: moved {e * 1e3:.4f} mm (F/S_d {f / S_d * 1e3:.4f})")
    print(f"external force: {'; '.join(found)}")


# --- the controller at a slow measurement rate ---------------------------------------------


def test_controller_survives_slow_measurements(ros: Ros) -> None:
    """A plant measuring at 50 Hz (sensor_rate_hz is valid from 1 Hz) for a 1 kHz
    controller: the controller keeps running (it may restart its estimate or command 0 V)."""
    ps = plant_state(ros)
    ros.start_node("plant", {"sensor_rate_hz": 50.0, "environment.external_force": 0.1})
    ros.start_node("controller")
    ros.spin_until(lambda: len(ps) > 10, 30.0, "plant_state")
    start = ps.t[-1]
    ros.spin_until(
        lambda: ps.t[-1] > start + 5.0,
        30.0,
        "5 s of the closed loop at 50 Hz measurements",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V, delta {ps.last('delta'):g}",
    )
    ros.check_alive()
    _, rows = ps.since(start)
    assert np.all(np.isfinite(rows)), "non-finite plant_state"
    faults = int(rows[:, PLANT_IDX["fault"]].sum())
    print(
        f"50 Hz measurements: controller alive; |delta| <= "
        f"{np.abs(rows[:, PLANT_IDX['delta']]).max() * 1e3:.3f} mm, {faults} samples tripped"
    )
