"""What a lifecycle manager does to managed nodes: step them through their transitions with the
lifecycle_msgs services (``NODE/change_state``) and watch their ``NODE/transition_event``
topics. bringup uses it to bring plant and controller up in order, and to notice a node that
went through error processing while the run goes on.

A request or its answer can be lost: rmw_fastrtps drops a service's answer when the server
has not matched the client's answer reader within 100 ms of the request (rclpy only warns,
"failed to send response (timeout)"), and a request sent as the server's reader is still
being matched can miss it (seen under load: the node never ran the transition). A
just-started process on a busy machine can meet either. So a transition without an answer
within ANSWER_LOST asks the node's state (``NODE/get_state``, itself asked again every
ANSWER_LOST): in the transition's goal state, it is done (the loss is told); still in its
start state, the request is sent again; in another, it is waited for.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from lifecycle_msgs.msg import Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from deva_ros.errors import ProcessError
from deva_ros.nodes.common import shutdown
from deva_ros.nodes.middleware import use_fastdds_profile

TRANSITIONS = {  # label -> lifecycle_msgs/Transition id (shutdown: from its state)
    "configure": Transition.TRANSITION_CONFIGURE,
    "cleanup": Transition.TRANSITION_CLEANUP,
    "activate": Transition.TRANSITION_ACTIVATE,
    "deactivate": Transition.TRANSITION_DEACTIVATE,
}
STARTS = {"configure": "unconfigured", "cleanup": "inactive", "activate": "inactive",
          "deactivate": "active"}  # fmt: skip
GOALS = {"configure": "inactive", "cleanup": "unconfigured", "activate": "active",
         "deactivate": "inactive"}  # fmt: skip
BRING_UP = (("plant", "configure"), ("controller", "configure"),
            ("plant", "activate"), ("controller", "activate"))  # fmt: skip
ANSWER_LOST = 3.0  # s without an answer: ask again (get_state), see the module's docstring


class LifecycleClient:
    """A node of its own (rclpy context ``prog``_lifecycle in ``namespace``) with change_state
    and get_state clients and a transition_event subscription per managed node."""

    def __init__(self, prog: str, namespace: str, names: Sequence[str]) -> None:
        self.prog = prog
        self.context = rclpy.Context()
        use_fastdds_profile()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(f"{prog}_lifecycle", namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.events: list[tuple[str, str, str]] = []  # (node, start state, goal state)
        self.clients = {}
        self.state_clients = {}
        for name in names:
            self.clients[name] = self.node.create_client(ChangeState, f"{name}/change_state")
            self.state_clients[name] = self.node.create_client(GetState, f"{name}/get_state")

            def record(msg: TransitionEvent, name: str = name) -> None:
                self.events.append((name, msg.start_state.label, msg.goal_state.label))

            self.node.create_subscription(TransitionEvent, f"{name}/transition_event", record, 10)

    def spin(self, seconds: float) -> None:
        """Serve the subscriptions and answers for ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.1))

    def change(
        self, name: str, transition: str, deadline: float, check: Callable[[], object]
    ) -> bool:
        """Ask ``name`` for ``transition`` and wait for its success, until ``deadline``
        (time.monotonic()); ``check()`` raises if a process died meanwhile. Whether every
        exchange got through: False when the request was sent again or get_state found the
        goal state without an answer (see the module's docstring)."""
        client = self.clients[name]
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        self._ready(client, deadline, check, f"{name}'s change_state service")
        futures = [client.call_async(request)]
        asked = time.monotonic()
        while True:
            answers = [f.result() for f in futures if f.done()]
            if any(a.success for a in answers):
                return len(futures) == 1
            if len(answers) == len(futures):
                raise ProcessError(f"{name} refused or failed the {transition} transition")
            if time.monotonic() - asked > ANSWER_LOST:
                state = self.state(name, deadline, check)
                if state == GOALS[transition]:  # (an answer may have come meanwhile)
                    return any(f.done() and f.result().success for f in futures)
                if state == STARTS[transition]:  # the request did not reach the node
                    futures.append(client.call_async(request))
                asked = time.monotonic()
                continue
            self._wait(deadline, check, f"{name}'s answer to {transition}")

    def state(self, name: str, deadline: float, check: Callable[[], object]) -> str:
        """The label of ``name``'s lifecycle state (get_state, asked again each ANSWER_LOST)."""
        client = self.state_clients[name]
        self._ready(client, deadline, check, f"{name}'s get_state service")
        futures = [client.call_async(GetState.Request())]
        asked = time.monotonic()
        while not (done := [f for f in futures if f.done()]):
            if time.monotonic() - asked > ANSWER_LOST:
                futures.append(client.call_async(GetState.Request()))
                asked = time.monotonic()
            self._wait(deadline, check, f"{name}'s answer to get_state")
        return str(done[0].result().current_state.label)

    def _ready(self, client: Any, deadline: float, check: Callable[[], object], what: str) -> None:
        while not client.service_is_ready():
            self._wait(deadline, check, what)

    def _wait(self, deadline: float, check: Callable[[], object], what: str) -> None:
        check()
        if time.monotonic() > deadline:
            raise ProcessError(f"no {what} in time")
        self.spin(0.05)

    def bring_up(
        self, deadline: float, check: Callable[[], object], log: Callable[[str], None]
    ) -> None:
        """configure plant and controller, activate the plant, then the controller; each
        success told to ``log``."""
        for name, transition in BRING_UP:
            lost = "" if self.change(name, transition, deadline, check) else \
                f" (a request or its answer was lost; get_state: {GOALS[transition]})"  # fmt: skip
            log(f"{name}: {transition} done{lost}")

    def errors(self) -> list[str]:
        """The nodes that went through error processing, as 'NODE: start -> errorprocessing'."""
        return [f"{n}: {a} -> {b}" for n, a, b in self.events if b == "errorprocessing"]

    def close(self, status: int) -> None:
        """Destroy the client's DDS entities, bounded (deva_ros.nodes.teardown)."""
        shutdown(self.prog, status, node=self.node, spinner=self.executor, context=self.context)
