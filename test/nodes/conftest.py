"""Fixtures of the in-process node tier (inprocess.py): ``tier``, a test's own context,
executor and test node, in ``module_domain``, the ROS domain of the tier (claimed once per
session: ``tier_domain``) with localhost-only discovery set for the module."""

from __future__ import annotations

from collections.abc import Iterator

import inprocess
import pytest


@pytest.fixture(scope="session")
def tier_domain() -> Iterator[int]:
    yield from inprocess.claimed_domain()


@pytest.fixture(scope="module")
def module_domain(tier_domain: int) -> Iterator[int]:
    yield from inprocess.module_domain(tier_domain)


@pytest.fixture
def tier(module_domain: int) -> Iterator[inprocess.Tier]:
    yield from inprocess.open_tier(module_domain)
