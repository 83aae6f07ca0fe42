"""A publisher process that floods every contract topic of a namespace at a fixed rate, for the
recorder and replay tests and the recorder benchmark.

``python test/ros_flood.py --rate 1000 --duration 10 [--namespace /deva] [--subscribers 1]``
waits until every topic has ``--subscribers`` subscriptions, then publishes message k of every
topic at t0 + k / rate (absolute deadlines), each carrying k (in its first value) so a reader
can check completeness and order, and prints one JSON line: {"published": {topic: count},
"seconds": s} (with ``--progress`` also {"k": k} every 0.1 s). The messages are built once
and refilled, so one process offers well over 10 000 msg/s (bench/bench_recorder.py). It
stands for deva_ros's own publishers, so it uses their Fast DDS profile (config/fastdds.xml).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from deva_ros import contract as c
from deva_ros.contract import message_class, set_stamp
from deva_ros.nodes.common import to_qos
from deva_ros.nodes.middleware import use_fastdds_profile

KIT = c.RclpyKit()
MAKERS: dict[str, Callable[[float, float], Any]] = {
    "joint_states": lambda t, k: c.joint_states(KIT, t, k),
    "load_cell": lambda t, k: c.load_cell(KIT, t, k),
    "voltage_command": lambda t, k: c.voltage_command(KIT, k, 0.0),
    "reference": lambda t, k: c.reference(KIT, t, k, 0.0, 0.0),
    "impedance": lambda t, k: c.impedance(KIT, k, 0.0),
    "controller_state": lambda t, k: c.named_vector(
        KIT, t, c.CONTROLLER_STATE_NAMES, [k] * len(c.CONTROLLER_STATE_NAMES)
    ),
    "plant_state": lambda t, k: c.named_vector(
        KIT, t, c.PLANT_STATE_NAMES, [k] * len(c.PLANT_STATE_NAMES)
    ),
    "external_force": lambda t, k: c.load_cell(KIT, t, k),
}


def first_value(topic: str, msg: Any) -> float:
    """The sequence number k a flood message carries."""
    if topic in ("joint_states", "controller_state", "plant_state"):
        return float(msg.position[0])
    if topic in ("load_cell", "external_force"):
        return float(msg.wrench.force.z)
    if topic == "reference":
        return float(msg.points[0].positions[0])
    return float(msg.data[0])


def refill(topic: str, msg: Any, k: float, t: float) -> None:
    """Put k (and the stamp t) into a message built by MAKERS, where MAKERS puts them."""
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
    parser.add_argument("--namespace", default=c.NAMESPACE)
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--progress", action="store_true", help="print k every 0.1 s")
    args = parser.parse_args()
    use_fastdds_profile()
    rclpy.init()
    node = Node("flood", namespace=args.namespace)
    executor = EventsExecutor()
    executor.add_node(node)
    pubs = {
        name: node.create_publisher(message_class(t.msgtype), name, to_qos(t.qos))
        for name, t in c.TOPICS.items()
    }
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < args.subscribers for p in pubs.values()):
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscribers"}), flush=True)
            return 1
    time.sleep(0.5)  # the matches are seen here before the readers are quite ready
    msgs = {name: MAKERS[name](0.0, 0.0) for name in pubs}
    counts = dict.fromkeys(pubs, 0)
    n = round(args.rate * args.duration)
    t0 = last_print = time.monotonic()
    for k in range(n):
        wait = t0 + k / args.rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for name, pub in pubs.items():
            refill(name, msgs[name], float(k), k / args.rate)
            pub.publish(msgs[name])
            counts[name] += 1
        if args.progress and time.monotonic() - last_print >= 0.1:
            print(json.dumps({"k": k}), flush=True)
            last_print = time.monotonic()
    seconds = time.monotonic() - t0
    time.sleep(0.5)  # let reliable retransmissions finish before the publishers go
    print(json.dumps({"published": counts, "seconds": seconds}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
