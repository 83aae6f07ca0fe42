"""Fixtures of the multi-process ROS 2 tests (the harness is test/ros_harness.py; it is
imported only by the tests that ask for these fixtures, so the pure tests need no ROS)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest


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
