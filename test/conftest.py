"""The suite's settings, its hang guard, and shared fixtures: the ROS 2 domain and harness of
the multi-process tests (test/ros_harness.py, imported only by the tests that ask for them, so
the pure tests need no ROS) and the sim bag."""

from __future__ import annotations

import os

# One BLAS thread per test process (before numpy loads): the tests' matrices are small, and
# OpenBLAS's threads on 2 busy cores (2 xdist workers) made an SVD 50-100x slower (helper 23:
# test_margins 34 -> 3.8 s, test_identify 138 -> 45 s at load 5-8). Children inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import hang_guard
import pytest

BACKSTOP_MARGIN = 60.0  # s after a test's timeout: the C-level watchdog ends the run


def pytest_configure(config: pytest.Config) -> None:
    hang_guard.install()


@pytest.fixture(autouse=True)
def _hang_backstop(request: pytest.FixtureRequest) -> Iterable[None]:
    """The C-level watchdog (hang_guard) over the whole test, its fixtures' teardown included
    (autouse: set up first, torn down last): a hang that pytest-timeout cannot interrupt ends
    the run with every thread's stack in out/test-hang*.log instead of freezing it."""
    marker = request.node.get_closest_marker("timeout")
    timeout = (
        float(marker.args[0])
        if marker and marker.args
        else float(request.config.getini("timeout") or 300)
    )
    hang_guard.arm(timeout + BACKSTOP_MARGIN, request.node.nodeid)
    yield
    hang_guard.disarm()


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterable[int]:
    """A ROS domain of this test alone, also set in this process's environment (before
    rclpy.init)."""
    from ros_harness import claim_domain

    number, lock = claim_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(number))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        yield number
    finally:
        lock.close()  # releases the lock


@pytest.fixture
def ros(domain: int, tmp_path: Path) -> Iterable[Any]:
    """The harness (ros_harness.Ros) of this test's domain; stops its processes at the end."""
    from ros_harness import Ros

    harness = Ros(domain, tmp_path / "logs")
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag of a 3 s fig8 run of ``sim`` (every contract topic at 1 kHz), made once per
    session (and xdist worker) by sim's main() in this process, without its figures; tests
    read it, never change it (copy first)."""
    from deva_ros.cli import sim

    out = tmp_path_factory.mktemp("sim_fig8") / "out"
    argv = ["--scenario", "fig8", "--out", str(out), "--set", "duration=3.0", "--no-plots"]
    assert sim.main(argv) == 0
    return out / "fig8_bag"
