"""The README's example of driving the actuator from another node works over DDS (that the
README shows it verbatim: test/repo/test_readme.py)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "drive_actuator.py"


@pytest.mark.integration
@pytest.mark.flaky(reruns=1)  # real time on 2 shared cores: one rerun tells load from a bug
def test_example_moves_the_output_by_force_over_stiffness(domain: int) -> None:
    """Plant and controller as processes; the example sets S_d = 40 N/m, delta_d = 2 mm and
    pushes 0.04 N: the output settles at 2 mm + F / S_d = 3 mm."""
    env = dict(os.environ)  # ROS_DOMAIN_ID: this test's own domain, localhost only
    # 500 Hz instead of 1 kHz halves the CPU the loop needs on this 2-core machine; the
    # steady state F / S_d does not depend on the rate
    rates = {"plant": "sensor_rate_hz:=500.0", "controller": "control_rate_hz:=500.0"}
    nodes = [
        subprocess.Popen([sys.executable, "-m", f"deva_ros.nodes.{name}_node", "--ros-args",
                          "-p", rate], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for name, rate in rates.items()
    ]  # fmt: skip
    try:
        ran = subprocess.run([sys.executable, str(EXAMPLE)], env=env, capture_output=True,
                             text=True, timeout=60, check=False)  # fmt: skip
    finally:
        for proc in nodes:
            proc.send_signal(signal.SIGINT)
        for proc in nodes:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    assert ran.returncode == 0, ran.stderr
    found = re.search(r"delta = (-?[\d.]+) mm", ran.stdout)
    assert found, ran.stdout
    assert float(found.group(1)) == pytest.approx(3.0, rel=0.03)
