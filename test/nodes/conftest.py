"""Fixtures of the in-process node tier (inprocess.py): ``tier``, a test's own context,
executor and test node, in ``module_domain``, a ROS domain of the module's own."""

from __future__ import annotations

from collections.abc import Iterator

import inprocess
import pytest


@pytest.fixture(scope="module")
def module_domain() -> Iterator[int]:
    yield from inprocess.module_domain()


@pytest.fixture
def tier(module_domain: int) -> Iterator[inprocess.Tier]:
    yield from inprocess.open_tier(module_domain)
