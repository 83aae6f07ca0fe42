"""What a lifecycle manager does to managed nodes: step them through their transitions with the
lifecycle_msgs services (``NODE/change_state``) and watch their ``NODE/transition_event``
topics. bringup uses it to bring plant and controller up in order, and to notice a node that
went through error processing while the run goes on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import rclpy
from lifecycle_msgs.msg import Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState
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
BRING_UP = (("plant", "configure"), ("controller", "configure"),
            ("plant", "activate"), ("controller", "activate"))  # fmt: skip


class LifecycleClient:
    """A node of its own (rclpy context ``prog``_lifecycle in ``namespace``) with a
    change_state client and a transition_event subscription per managed node."""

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
        for name in names:
            self.clients[name] = self.node.create_client(ChangeState, f"{name}/change_state")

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
    ) -> None:
        """Ask ``name`` for ``transition`` and wait for its success, until ``deadline``
        (time.monotonic()); ``check()`` raises if a process died meanwhile."""
        client = self.clients[name]
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        while not client.service_is_ready():
            self._wait(deadline, check, f"{name}'s change_state service")
        future = client.call_async(request)
        while not future.done():
            self._wait(deadline, check, f"{name}'s answer to {transition}")
        if not future.result().success:
            raise ProcessError(f"{name} refused or failed the {transition} transition")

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
            self.change(name, transition, deadline, check)
            log(f"{name}: {transition} done")

    def errors(self) -> list[str]:
        """The nodes that went through error processing, as 'NODE: start -> errorprocessing'."""
        return [f"{n}: {a} -> {b}" for n, a, b in self.events if b == "errorprocessing"]

    def close(self, status: int) -> None:
        """Destroy the client's DDS entities, bounded (deva_ros.nodes.teardown)."""
        shutdown(self.prog, status, node=self.node, spinner=self.executor, context=self.context)
