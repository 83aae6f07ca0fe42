"""bringup's lifecycle client against an in-process plant over DDS (a context of its own, as
bringup's): a transition whose answer is lost (rmw_fastrtps drops an answer to a client it has
not matched within 100 ms) is found done through get_state and told as lost; a refused
transition still raises."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import hang_guard
import pytest
from inprocess import TEARDOWN_LIMIT, Tier

from deva_ros import contract as c
from deva_ros.errors import ProcessError
from deva_ros.nodes import lifecycle_client
from deva_ros.nodes.lifecycle_client import LifecycleClient
from deva_ros.nodes.plant_node import PlantNode


@pytest.fixture
def client(tier: Tier) -> Iterator[LifecycleClient]:
    """bringup's client for 'plant' (its own context, in the tier's domain), closed bounded
    (not with its close(): that also ignores SIGINT, for the process's end)."""
    made = LifecycleClient("test", c.NAMESPACE, ["plant"])
    try:
        yield made
    finally:
        for step in (made.executor.shutdown, made.node.destroy_node, made.context.try_shutdown):
            with hang_guard.within(TEARDOWN_LIMIT, f"lifecycle client: {step.__name__}"):
                step()


def _drop_answers(service: Any, count: int) -> list[Any]:
    """The first ``count`` answers of ``service`` are not sent, as rmw_fastrtps drops them;
    each dropped one is kept."""
    dropped: list[Any] = []
    send = service.send_response

    def lossy(response: Any, header: Any) -> None:
        if len(dropped) < count:
            dropped.append(response)
            return
        send(response, header)

    service.send_response = lossy
    return dropped


def test_a_lost_answer_is_found_through_get_state_and_told(
    tier: Tier, client: LifecycleClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """configure's answer dropped: change() finds 'inactive' through get_state after
    ANSWER_LOST and says the answer was lost (bring_up logs it); activate is answered;
    a second activate is refused and raises, answered or not."""
    monkeypatch.setattr(lifecycle_client, "ANSWER_LOST", 0.5)
    plant = tier.add(PlantNode)
    dropped = _drop_answers(plant._service_change_state, 1)
    deadline = time.monotonic() + 20.0

    def serve() -> None:  # (the plant is on the tier's executor: spin it while the client waits)
        tier.settle(5)

    started = time.monotonic()
    assert client.change("plant", "configure", deadline, serve) is False
    assert time.monotonic() - started >= 0.5, "get_state asked before ANSWER_LOST"
    assert [d.success for d in dropped] == [True] and plant.lifecycle_state == "inactive"
    assert client.change("plant", "activate", deadline, serve) is True
    assert plant.lifecycle_state == "active"
    with pytest.raises(ProcessError, match="refused or failed the activate"):
        client.change("plant", "activate", deadline, serve)


def test_a_lost_answer_of_get_state_is_asked_again(
    tier: Tier, client: LifecycleClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """get_state's first two answers dropped: it is asked again each ANSWER_LOST until one
    comes. A refused transition whose answer is lost (activate while unconfigured) leaves the
    node out of the goal state: the client waits for the answer and gives up at its deadline,
    not taking the loss for a success."""
    monkeypatch.setattr(lifecycle_client, "ANSWER_LOST", 0.3)
    plant = tier.add(PlantNode)
    dropped = _drop_answers(plant._service_get_state, 2)
    assert client.state("plant", time.monotonic() + 20.0, lambda: tier.settle(5)) == "unconfigured"
    assert len(dropped) == 2
    refused = _drop_answers(plant._service_change_state, 1)
    with pytest.raises(ProcessError, match="no plant's answer to activate in time"):
        client.change("plant", "activate", time.monotonic() + 2.0, lambda: tier.settle(5))
    assert [r.success for r in refused] == [False] and plant.lifecycle_state == "unconfigured"
