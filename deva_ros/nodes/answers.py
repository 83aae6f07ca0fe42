"""Service answers that the middleware could not send, sent again.

rmw_fastrtps sends a service's answer only once the server has matched the client's answer
reader, and waits 100 ms for that (ros2/rmw_fastrtps #390, #467); rclpy then only warns
"failed to send response (timeout)" and the answer is gone: the client (a just-started
``ros2 lifecycle set``, a lifecycle manager, bringup) waits for it forever. The services a
:class:`LostAnswers` wraps send such an answer again every RESEND_PERIOD, up to RESEND_TRIES
times (each try may wait 100 ms in rmw), from a timer of the node; each answer sent late, or
given up, is logged and counted (``resent``, ``lost``).
"""

from __future__ import annotations

import warnings
from typing import Any

from rclpy.node import Node
from rclpy.service import Service
from rclpy.timer import Timer

RESEND_PERIOD = 0.1  # s between two tries of an answer rmw could not send
RESEND_TRIES = 30  # (3 s: a client not matched by then is taken for gone)
LOST = "failed to send response"  # rclpy's warning when rmw gave up on an answer
WRAPPED = "_deva_resends_lost_answers"  # marks a wrapped service


class LostAnswers:
    """Sends again the answers of ``node``'s services that rmw could not send."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.resent = 0  # answers sent on a later try
        self.lost = 0  # answers given up after RESEND_TRIES
        self._spent: list[Timer] = []  # timers of answers done with (destroyed later)

    def wrap(self) -> None:
        """Wrap each service of the node not wrapped yet (again after creating more)."""
        for service in self.node.services:
            if not getattr(service, WRAPPED, False):
                setattr(service, WRAPPED, True)
                self._wrap(service)

    def _wrap(self, service: Service) -> None:
        send = service.send_response

        def send_response(response: Any, header: Any) -> None:
            if not _sent(send, response, header):
                self._resend(service.srv_name, lambda: _sent(send, response, header))

        service.send_response = send_response  # type: ignore[method-assign]

    def _resend(self, name: str, send: Any) -> None:
        for timer in self._spent:  # (a timer is not destroyed from its own callback)
            self.node.destroy_timer(timer)
        self._spent.clear()
        tries = [1]
        log = self.node.get_logger()

        def again() -> None:
            tries[0] += 1
            if send():
                self.resent += 1
                log.info(f"{name}: answer sent on try {tries[0]} (the client's reader had "
                         "not been matched)")  # fmt: skip
            elif tries[0] < RESEND_TRIES:
                return
            else:
                self.lost += 1
                log.warning(f"{name}: answer not sent in {tries[0]} tries: the client is gone")
            timer.cancel()
            self._spent.append(timer)

        timer = self.node.create_timer(RESEND_PERIOD, again)


def _sent(send: Any, response: Any, header: Any) -> bool:
    """send(response, header); False if rmw could not send it (rclpy's warning, caught)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        send(response, header)
    lost = False
    for w in caught:
        if LOST in str(w.message):
            lost = True
        else:  # (someone else's warning: let it through)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return not lost
