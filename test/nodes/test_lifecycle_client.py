"""bringup's lifecycle client against an in-process plant: a transition whose answer is lost
(rmw_fastrtps drops an answer to a client it has not matched within 100 ms) is found done
through get_state, one whose request is lost is sent again, and either is told; a refused
transition still raises. The plant is a node of the client's own context, on its executor:
the losses are played by its services, the client's logic is what is tested."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import hang_guard
import pytest
from inprocess import TEARDOWN_LIMIT
from rclpy.parameter import Parameter

from deva_ros import contract as c
from deva_ros.errors import ProcessError
from deva_ros.nodes import common, lifecycle_client
from deva_ros.nodes.lifecycle_client import LifecycleClient
from deva_ros.nodes.plant_node import PlantNode

DEADLINE = 20.0  # s: a transition's bound (normally milliseconds)


@pytest.fixture
def client(module_domain: int) -> Iterator[LifecycleClient]:
    """bringup's client for 'plant' (its own context, in the tier's domain), closed bounded
    (not with its close(): that also ignores SIGINT, for the process's end)."""
    made = LifecycleClient("test", c.NAMESPACE, ["plant"])
    try:
        yield made
    finally:
        nodes = [n for n in made.executor.get_nodes() if n is not made.node]
        steps = [made.executor.shutdown, *(n.destroy_node for n in nodes), made.node.destroy_node,
                 made.context.try_shutdown]  # fmt: skip
        for step in steps:
            with hang_guard.within(TEARDOWN_LIMIT, f"lifecycle client: {step.__qualname__}"):
                step()
        common._stop["requested"] = False


def _plant(client: LifecycleClient) -> PlantNode:
    """An unconfigured plant in the client's context, served by the client's spinning."""
    autostart = Parameter("autostart", value=False)
    plant = PlantNode(context=client.context, parameter_overrides=[autostart])
    client.executor.add_node(plant)
    return plant


def _deadline(seconds: float = DEADLINE) -> float:
    return time.monotonic() + seconds


def _alive() -> None:
    """(bringup's check that no process died: none here)"""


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
    client: LifecycleClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """configure's answer dropped: change() finds 'inactive' through get_state after
    ANSWER_LOST and says the answer was lost (bring_up logs it); activate is answered;
    a second activate is refused and raises, answered or not."""
    monkeypatch.setattr(lifecycle_client, "ANSWER_LOST", 0.5)
    plant = _plant(client)
    dropped = _drop_answers(plant._service_change_state, 1)
    deadline = _deadline()
    started = time.monotonic()
    assert client.change("plant", "configure", deadline, _alive) is False
    assert time.monotonic() - started >= 0.5, "get_state asked before ANSWER_LOST"
    assert [d.success for d in dropped] == [True] and plant.lifecycle_state == "inactive"
    assert client.change("plant", "activate", deadline, _alive) is True
    assert plant.lifecycle_state == "active"
    with pytest.raises(ProcessError, match="refused or failed the activate"):
        client.change("plant", "activate", deadline, _alive)


def test_a_lost_answer_of_get_state_is_asked_again(
    client: LifecycleClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """get_state's first two answers dropped: it is asked again each ANSWER_LOST until one
    comes. A refused transition whose answer is lost (activate while unconfigured) leaves the
    node out of the goal state: the client waits for the answer and gives up at its deadline,
    not taking the loss for a success."""
    monkeypatch.setattr(lifecycle_client, "ANSWER_LOST", 0.3)
    plant = _plant(client)
    dropped = _drop_answers(plant._service_get_state, 2)
    assert client.state("plant", _deadline(), _alive) == "unconfigured"
    assert len(dropped) == 2
    refused = _drop_answers(plant._service_change_state, 1)
    with pytest.raises(ProcessError, match=r"no plant's answer to (activate|get_state) in time"):
        client.change("plant", "activate", _deadline(2.0), _alive)
    assert [r.success for r in refused] == [False] and plant.lifecycle_state == "unconfigured"


def _lose_requests(service: Any, count: int) -> list[Any]:
    """The first ``count`` requests of ``service`` never reach the node: no callback, no
    answer (as a request sent before the server's reader matched); each one is kept."""
    lost: list[Any] = []
    callback, send = service.callback, service.send_response
    dropping = [False]

    def take(request: Any, response: Any) -> Any:
        dropping[0] = len(lost) < count
        if dropping[0]:
            lost.append(request)
            return response
        return callback(request, response)

    def answer(response: Any, header: Any) -> None:
        if not dropping[0]:
            send(response, header)

    service.callback, service.send_response = take, answer
    return lost


def test_a_lost_request_is_sent_again_once_get_state_shows_the_start_state(
    client: LifecycleClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """configure's first request lost: after ANSWER_LOST get_state says 'unconfigured', so
    the request goes again, is answered and carried out; change() says not every exchange
    got through (bring_up's line tells it); the next transition is clean."""
    monkeypatch.setattr(lifecycle_client, "ANSWER_LOST", 0.3)
    plant = _plant(client)
    lost = _lose_requests(plant._service_change_state, 1)
    deadline = _deadline()
    lines: list[str] = []
    assert client.change("plant", "configure", deadline, _alive) is False
    assert len(lost) == 1 and plant.lifecycle_state == "inactive"
    assert client.change("plant", "cleanup", deadline, _alive) is True
    lost = _lose_requests(plant._service_change_state, 1)
    monkeypatch.setattr(lifecycle_client, "BRING_UP", (("plant", "configure"),))
    client.bring_up(deadline, _alive, lines.append)
    assert lines == ["plant: configure done (a request or its answer was lost; get_state: "
                     "inactive)"], lines  # fmt: skip
