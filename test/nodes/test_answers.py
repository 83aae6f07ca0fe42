"""The nodes send again a service answer the middleware could not send (rclpy's warning
"failed to send response (timeout)": rmw_fastrtps had not matched the client's answer reader
within 100 ms), and count it; the failure is played by rclpy's Service.send_response warning
as rclpy does for its first tries."""

from __future__ import annotations

import warnings
from typing import Any

import pytest
from inprocess import Tier
from lifecycle_msgs.srv import GetState
from rclpy.service import Service

from deva_ros import contract as c
from deva_ros.nodes import answers
from deva_ros.nodes.plant_node import PlantNode
from deva_ros.nodes.reference_node import ReferenceNode


def _failing(monkeypatch: pytest.MonkeyPatch, suffix: str, times: int) -> list[str]:
    """Service.send_response, for services named '...SUFFIX', warns as rclpy does when rmw
    gives up (and sends nothing) the first ``times`` calls; the names of the calls so far."""
    calls: list[str] = []
    real = Service.send_response

    def send_response(self: Service, response: Any, header: Any) -> None:
        if self.srv_name.endswith(suffix):
            calls.append(self.srv_name)
            if len(calls) <= times:
                warnings.warn("failed to send response (timeout): client will not receive "
                              "response", RuntimeWarning, stacklevel=1)  # fmt: skip
                return
        real(self, response, header)

    monkeypatch.setattr(Service, "send_response", send_response)
    return calls


def test_an_answer_rmw_could_not_send_is_sent_again_and_counted(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """get_state's answer fails twice: the client still gets it (from the resend timer, 0.1 s
    apart), answers_resent 1 in the plant's lifecycle status; the other services answer
    at once, unwrapped calls untouched."""
    calls = _failing(monkeypatch, "/plant/get_state", 2)
    plant = tier.add(PlantNode)
    answer = tier.call(GetState, f"{c.NAMESPACE}/plant/get_state", GetState.Request())
    assert answer.current_state.label == "unconfigured"
    assert len(calls) == 3 and plant.answers.resent == 1 and plant.answers.lost == 0
    assert tier.change_state(plant, "configure")
    status = tier.report(plant, ": lifecycle")
    assert status["answers_resent"] == "1" and status["answers_lost"] == "0", status
    assert all(getattr(s, answers.WRAPPED, False) for s in plant.services)  # (~/reset too)


def test_an_answer_that_cannot_be_sent_is_given_up_and_counted(
    tier: Tier, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A client that never matches: RESEND_TRIES tries, then the answer is given up, counted
    (answers_lost) and the node goes on answering others; the reference node's parameter
    services are wrapped as well."""
    monkeypatch.setattr(answers, "RESEND_TRIES", 3)
    calls = _failing(monkeypatch, "/plant/get_state", 1000)
    plant = tier.add(PlantNode)
    client = tier.node.create_client(GetState, f"{c.NAMESPACE}/plant/get_state")
    tier.spin_until(client.service_is_ready, "get_state")
    future = client.call_async(GetState.Request())
    tier.spin_until(lambda: plant.answers.lost == 1, "the answer given up")
    assert len(calls) == 3 and not future.done() and plant.answers.resent == 0
    assert tier.change_state(plant, "configure")  # (another service answers)
    reference = tier.add(ReferenceNode)
    assert any(s.srv_name.endswith("set_parameters") for s in reference.services)
    assert all(getattr(s, answers.WRAPPED, False) for s in reference.services)
