"""The controller node's stability check over DDS (deva_ros.control.margins in the node): a
destabilising impedance refused at run time as a parameter and on the impedance topic, and a
node that would start unstable refusing to (exit 2 with the reason) unless allowed."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from deva_ros.processes import Processes, node_env


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_controller_refuses_a_destabilising_impedance(ros: object) -> None:
    """Plant and controller over DDS (m = 0.1 kg): b = 1000 N s/m (b T / m >= 10) refused as
    a parameter (with the reason) and on the impedance topic (counted, in /diagnostics);
    b = 20 accepted; the loop keeps tracking with the last valid impedance, e = F / S_d."""
    pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter, parameter_value_to_python
    from ros_harness import (
        KIT,
        NS,
        RT_CONTROLLER,
        RT_PLANT,
        force_publisher,
        plant_state,
        wait_settled,
    )
    from std_msgs.msg import Float64MultiArray

    from deva_ros import contract as c
    from deva_ros.nodes.common import to_qos

    def set_b(value: float) -> object:
        msg = Parameter("b", Parameter.Type.DOUBLE, value).to_parameter_msg()
        request = SetParameters.Request(parameters=[msg])
        return ros.call(SetParameters, f"{NS}/controller/set_parameters", request).results[0]

    def get_b() -> float:
        request = GetParameters.Request(names=["b"])
        values = ros.call(GetParameters, f"{NS}/controller/get_parameters", request).values
        return parameter_value_to_python(values[0])

    force = [0.0]
    ps = plant_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 10)
    pub = force_publisher(ros, force)
    imp = ros.node.create_publisher(Float64MultiArray, "impedance", to_qos(c.SETPOINT_QOS))
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", {**RT_CONTROLLER, "S_d": 50.0, "b": 10.0})
    ros.wait_matched(pub, "the plant's external_force subscription")
    ros.wait_matched(imp, "the controller's impedance subscription")
    force[0] = 0.1
    wait_settled(ros, ps, 0.1, 50.0, 30.0)

    bad = set_b(1000.0)
    assert not bad.successful, "b = 1000 N s/m was accepted"
    assert "diverge" in bad.reason and "b T / m" in bad.reason, bad.reason
    assert get_b() == 10.0
    good = set_b(20.0)
    assert good.successful, good.reason
    assert get_b() == 20.0

    imp.publish(c.float_array(KIT, [50.0, 1000.0]))

    def control_status() -> tuple[object, dict[str, str]]:
        for array in reversed(diags):
            for status in array.status:
                if status.name.endswith("controller: control"):
                    return status.level, {kv.key: kv.value for kv in status.values}
        return None, {}

    def control_values() -> dict[str, str]:
        return control_status()[1]

    ros.spin_until(lambda: int(control_values().get("unstable_refused", 0)) >= 2, 15.0,
                   "/diagnostics to count the refused impedances",
                   lambda: str(control_values()))  # fmt: skip
    level, values = control_status()
    assert "b = 1000 refused: the loop would diverge" in values["last_unstable_refused"]
    assert level == DiagnosticStatus.WARN, (level, values)
    imp.publish(c.float_array(KIT, [50.0, 20.0]))  # accepted: the status clears, the count stays
    ros.spin_until(lambda: control_status()[0] == DiagnosticStatus.OK, 15.0,
                   "the control status to clear", lambda: str(control_status()))  # fmt: skip
    values = control_values()
    assert values["unstable_refused"] == "2" and "b = 1000" in values["last_unstable_refused"]
    refused_at = ps.t[-1]
    ros.spin_until(lambda: ps.t[-1] > refused_at + 1.0, 15.0, "plant_state after the refusal")
    e = wait_settled(ros, ps, 0.1, 50.0, 15.0)  # still tracking, b = 20 in force
    print(f"refused: {bad.reason!r}; e after {e * 1e3:.4f} mm (target 2)")


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_controller_refuses_to_start_unstable(domain: int, tmp_path: Path) -> None:
    """The controller node with m = 0.001 kg (b T / m = 10) exits 2 with one line giving the
    reason; with allow_unstable it starts."""
    import subprocess
    import sys

    env = node_env(domain)
    cmd = [sys.executable, "-m", "deva_ros.nodes.controller_node", "--ros-args", "-p",
           "mass:=0.001"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60, check=False)
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("controller: error:"), proc.stderr
    assert "the loop would diverge" in lines[0] and "b T / m = 10" in lines[0], lines[0]
    log = tmp_path / "allowed.log"
    active = "lifecycle: inactive -> active"  # (autostart: configured, then activated)
    nodes = Processes(tmp_path, env, joined=True)
    started = nodes.start("allowed", [*cmd, "-p", "allow_unstable:=true"])
    try:
        deadline = time.monotonic() + 40.0
        while active not in log.read_text() and time.monotonic() < deadline:
            assert started.poll() is None, log.read_text()
            time.sleep(0.1)
        assert active in log.read_text(), log.read_text()
    finally:  # (the node may have died already: the assertion above says why)
        nodes.stop(grace=30.0)
