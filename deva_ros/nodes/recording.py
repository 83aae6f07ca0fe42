"""Record the contract topics of one namespace into a bag, writing the CDR bytes as received.

The basic recorder used by ``bringup``: raw subscriptions (no deserialise/serialise round
trip), log times from the node's clock (sim time when ``use_sim_time`` is set).
"""

from __future__ import annotations

from typing import Any

from rclpy.node import Node

from deva_ros import contract as c
from deva_ros.bag.writer import ContractBagWriter
from deva_ros.nodes.common import to_qos


class ContractRecorder(Node):
    """Subscribes every contract topic of ``namespace`` and writes it to ``bag``."""

    def __init__(
        self, bag: ContractBagWriter, *, namespace: str, reliable: bool, **kwargs: Any
    ) -> None:
        super().__init__("bringup_recorder", namespace=namespace, **kwargs)
        self.bag = bag
        self.counts = dict.fromkeys(c.TOPICS, 0)
        for topic in c.TOPICS.values():
            qos = to_qos(topic.qos, reliable=True if reliable else None)
            qos.depth = 1000
            self.create_subscription(
                c.message_class(topic.msgtype),
                topic.name,
                lambda data, name=topic.name: self._write(name, data),
                qos,
                raw=True,
            )

    def _write(self, topic: str, data: bytes) -> None:
        self.bag.write_raw(topic, self.get_clock().now().nanoseconds, data)
        self.counts[topic] += 1
