"""A hostile publisher for the flood tests: oversized or wrong-shaped messages on one topic of a
namespace, as fast as it can, for a while.

``python test/oversized_flood.py --topic voltage_command --kind huge --seconds 3``
waits for a subscriber (and ``--settle`` s more), publishes until the time is up (the message
is built once: each publish still serialises it), then ``--tail`` more 50 ms apart, and
prints one JSON line {"sent": n, "seconds": s, "bytes": b, "start": t0, "end": t1, "acked": a}
(the flood's span in ROS time: system time [s]; a: whether its readers acknowledged all of it
within ``--wait-acked`` s, false without it).
Kinds: ``huge`` (voltage_command / impedance: 1 000 000 values, 8 MB; joint_states: 100 000
names; reference: 100 000 joint names), ``wrong`` (contract-sized, wrong shape: 3 values, a
trajectory without points), ``mega`` (10 MB: 1 310 720 values).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import serialize_message

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from deva_ros import contract as c
from deva_ros.contract import message_class
from deva_ros.nodes.common import to_qos

LINGER = 1.0  # s between the last publish and the node's end, with --tail


def spin_for(node: Node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)


def message(topic: str, kind: str) -> Any:
    cls = message_class(c.TOPICS[topic].msgtype)
    if topic in ("voltage_command", "impedance"):
        n = {"huge": 1_000_000, "mega": 1_310_720, "wrong": 3}[kind]
        return cls(data=[1.0] * n)
    if topic == "joint_states":
        n = {"huge": 100_000, "mega": 1_000_000, "wrong": 0}[kind]
        return cls(name=[c.JOINT_NAME] * n, position=[0.0] * n)
    if topic == "reference":
        if kind == "wrong":
            return cls(joint_names=[c.JOINT_NAME])  # no point
        return cls(joint_names=["j"] * 100_000)
    raise SystemExit(f"no flood message for {topic}")


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--topic", required=True, choices=sorted(c.TOPICS))
    parser.add_argument("--kind", choices=("huge", "wrong", "mega"), default="huge")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--namespace", default=c.NAMESPACE)
    parser.add_argument(
        "--wait-acked",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="after the flood, wait up to SECONDS for a reliable topic's "
        "readers to acknowledge it (else the writer goes with all it holds)",
    )
    parser.add_argument(
        "--tail",
        type=int,
        default=0,
        metavar="N",
        help="after the flood, N more of its messages 50 ms apart (counted in sent), and 1 s "
        "before the node goes: a loss at the end of a stream shows only by a later number of "
        "the same stream",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="after a subscriber matched, wait SECONDS before the flood: the nodes' stall "
        "when a process joins the domain (Fast DDS, RELIABILITY.md) ends before it",
    )
    args = parser.parse_args()
    rclpy.init()
    node = Node("oversized_flood", namespace=args.namespace)
    spec = c.TOPICS[args.topic]
    pub = node.create_publisher(message_class(spec.msgtype), args.topic, to_qos(spec.qos))
    deadline = time.monotonic() + 60.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    spin_for(node, args.settle)
    msg = message(args.topic, args.kind)
    size = len(serialize_message(msg))
    print(json.dumps({"ready": True, "bytes": size}), flush=True)
    sent, t0, start = 0, time.monotonic(), time.time()  # (ROS time is the system time)
    while time.monotonic() - t0 < args.seconds:
        pub.publish(msg)
        sent += 1
    seconds, end = time.monotonic() - t0, time.time()
    for _ in range(args.tail):
        time.sleep(0.05)
        pub.publish(msg)
        sent += 1
    acked = args.wait_acked > 0 and pub.wait_for_all_acked(Duration(seconds=args.wait_acked))
    print(json.dumps({"sent": sent, "seconds": seconds, "bytes": size, "start": start,
                      "end": end, "acked": acked}), flush=True)  # fmt: skip
    spin_for(node, LINGER if args.tail else 0.0)  # (a writer's queue still sending goes
    # with its node: the tail must get out)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
