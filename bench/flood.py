"""The recorder benchmark's flood: test/ros_flood.py's messages (every contract topic, message k
carrying k), built once and refilled, so that one process can offer well over 10 000 msg/s.

``python bench/flood.py --rate R --duration S [--subscribers N]``: waits for N subscriptions
per topic, publishes message k of every topic at t0 + k / R (absolute deadlines) and prints
one JSON line {"published": {topic: count}, "seconds": s}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from ros_flood import MAKERS

from deva_ros import contract as c
from deva_ros.nodes.common import set_stamp, to_qos
from deva_ros.nodes.recorder_node import message_class


def refill(topic: str, msg: Any, k: float, t: float) -> None:
    """Put k (and the stamp t) into a message built by MAKERS, where ros_flood puts them."""
    if hasattr(msg, "header"):
        set_stamp(msg, t)
    if topic in ("joint_states", "controller_state", "plant_state"):
        msg.position = [k] * len(msg.position)
    elif topic in ("load_cell", "external_force"):
        msg.wrench.force.z = k
    elif topic == "reference":
        msg.points[0].positions[0] = k
    else:
        msg.data[0] = k


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--subscribers", type=int, default=1)
    args = parser.parse_args()
    rclpy.init()
    node = Node("flood", namespace=c.NAMESPACE)
    executor = EventsExecutor()
    executor.add_node(node)
    pubs = {
        name: node.create_publisher(message_class(t.msgtype), name, to_qos(t.qos))
        for name, t in c.TOPICS.items()
    }
    msgs = {name: MAKERS[name](0.0, 0.0) for name in pubs}
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < args.subscribers for p in pubs.values()):
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscribers"}), flush=True)
            return 1
    time.sleep(0.5)  # the matches are seen here before the readers are quite ready
    n = round(args.rate * args.duration)
    t0 = time.monotonic()
    for k in range(n):
        wait = t0 + k / args.rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for name, pub in pubs.items():
            refill(name, msgs[name], float(k), k / args.rate)
            pub.publish(msgs[name])
    seconds = time.monotonic() - t0
    time.sleep(0.5)  # reliable retransmissions
    print(json.dumps({"published": dict.fromkeys(pubs, n), "seconds": seconds}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
