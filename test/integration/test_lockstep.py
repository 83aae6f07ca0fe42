"""Lockstep over real DDS reproduces the offline simulator (plant, controller and reference as
separate processes, started and stopped by ``bringup``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deva_ros.bag.reader import read_topics
from deva_ros.scenarios import load_scenario
from deva_ros.sim.closed_loop import run_closed_loop

OVERRIDES = {  # fig8, shortened: its F_int steps and reference step inside 2.5 s
    "duration": 2.5,
    "external_force.step_times": [0.4, 0.9, 1.4, 45.0],
    "delta_d.step_times": [1.8],
}


@pytest.mark.integration
def test_lockstep_bringup_matches_sim_to_1e_9_m(tmp_path: Path, domain: int) -> None:
    sets = [arg for key, value in OVERRIDES.items() for arg in ("--set", f"{key}={value}")]
    env = dict(os.environ)  # ROS_DOMAIN_ID: this test's own domain, localhost only
    ran = subprocess.run(
        [sys.executable, "-m", "deva_ros.cli.bringup", "--scenario", "fig8", "--mode",
         "lockstep", "--out", str(tmp_path), *sets],
        env=env, capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stdout + ran.stderr
    ros = read_topics(tmp_path / "fig8_bag")["plant_state"]
    offline = run_closed_loop(load_scenario("fig8", OVERRIDES)).columns
    by_stamp = dict(zip(np.round(ros["t"] * 1e9).astype(np.int64), ros["plant_delta"],
                        strict=True))  # fmt: skip
    stamps = np.round(offline["t"] * 1e9).astype(np.int64)
    missing = [s for s in stamps if s not in by_stamp]
    assert not missing, f"{len(missing)} periods missing in the ROS bag, first {missing[:3]}"
    ros_delta = np.array([by_stamp[s] for s in stamps])
    assert np.max(np.abs(ros_delta - offline["plant_delta"])) < 1e-9
    assert np.ptp(offline["plant_delta"]) > 1e-3  # the run really moved (force and step)
