"""``replay BAG``: publish a bag's messages again on their topics, so that other nodes consume a
recording like a live run.

``replay BAG [--rate R | --fast] [--clock [HZ]] [--remap FROM:=TO ...] [--topics T ...]
[--wait-subscribers N] [--delay S]``

- Pace: at the recorded pace (log times), ``--rate`` times faster, or as fast as possible. Each
  message is published at its absolute deadline t0 + (log time - first log time) / rate.
- The CDR bytes are published as recorded (no deserialisation), with the QoS profile the
  original publishers offered (reliability, durability; history depth 1000 when unknown).
- ``--remap /deva:=/deva2`` renames a topic or a namespace prefix; ``--topics`` picks topics.
- ``--clock`` publishes /clock (rosgraph_msgs/Clock) with the log time, at most HZ times per
  second of bag time (default 1000), so nodes with use_sim_time follow the recording.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, QosDurability, QosReliability
from rosgraph_msgs.msg import Clock

from deva_ros.bag.reader import READ_ERRORS, check_bag_path
from deva_ros.bag.writer import TYPESTORE
from deva_ros.contract import message_class
from deva_ros.errors import BagError

LINGER = 0.5  # s the publishers stay after the last message (reliable retransmissions)


@dataclass(frozen=True)
class Remap:
    """``FROM:=TO``: a whole topic name or a namespace prefix."""

    old: str
    new: str

    def apply(self, topic: str) -> str:
        if topic == self.old:
            return self.new
        if topic.startswith(self.old.rstrip("/") + "/"):
            return self.new.rstrip("/") + topic[len(self.old.rstrip("/")) :]
        return topic


def parse_remap(text: str) -> Remap:
    old, sep, new = text.partition(":=")
    if not sep or not old.startswith("/") or not new.startswith("/"):
        raise argparse.ArgumentTypeError(f"expected /FROM:=/TO, got {text!r}")
    return Remap(old, new)


def publisher_qos(conn: Connection) -> QoSProfile:
    """The recorded offered QoS (first profile) as a publisher profile."""
    offered = getattr(conn.ext, "offered_qos_profiles", None) or []
    q = offered[0] if offered else None
    reliable = q is None or q.reliability == QosReliability.RELIABLE
    latched = q is not None and q.durability == QosDurability.TRANSIENT_LOCAL
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=(q.depth if q is not None and q.depth > 0 else 1000),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Player:
    """Publishers for a bag's connections, and the paced loop."""

    def __init__(self, node: Node, conns: Sequence[Connection], args: argparse.Namespace) -> None:
        self.node = node
        self.args = args
        self.pubs: dict[int, Any] = {}
        for conn in conns:
            topic = conn.topic
            for remap in args.remap:
                topic = remap.apply(topic)
            self.pubs[conn.id] = node.create_publisher(
                message_class(conn.msgtype), topic, publisher_qos(conn)
            )
        self.clock = node.create_publisher(Clock, "/clock", 10) if args.clock else None
        self.counts: dict[str, int] = {}

    def wait_for_subscribers(self, n: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while any(p.get_subscription_count() < n for p in self.pubs.values()):
            if time.monotonic() > deadline:
                raise BagError(f"fewer than {n} subscribers on some topics after {timeout:g} s")
            time.sleep(0.05)

    def play(self, messages: Any) -> int:
        """Publish (connection, log ns, data) in order; the number published."""
        rate = None if self.args.fast else self.args.rate
        clock_step = round(1e9 / self.args.clock) if self.args.clock else 0
        start_ns = last_clock = None
        t0 = time.monotonic()
        n = 0
        for conn, ns, data in messages:
            if start_ns is None:
                start_ns = ns
            if rate is not None:
                time.sleep(max(0.0, t0 + (ns - start_ns) * 1e-9 / rate - time.monotonic()))
            if self.clock is not None and (last_clock is None or ns - last_clock >= clock_step):
                self.clock.publish(_clock(ns))
                last_clock = ns
            self.pubs[conn.id].publish(data)
            self.counts[conn.topic] = self.counts.get(conn.topic, 0) + 1
            n += 1
        return n


def _clock(ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
    return msg


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="replay", description="Publish a bag's messages again on their topics."
    )
    parser.add_argument("bag", type=Path)
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="pace factor (2: twice as fast)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    parser.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=1000.0,
        default=0.0,
        metavar="HZ",
        help="publish /clock (default 1000 per bag second)",
    )
    parser.add_argument(
        "--remap",
        type=parse_remap,
        action="append",
        default=[],
        metavar="FROM:=TO",
        help="rename a topic or namespace prefix",
    )
    parser.add_argument("--topics", nargs="+", metavar="T", help="only these topics")
    parser.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="start once every topic has N subscribers",
    )
    parser.add_argument("--delay", type=float, default=0.5, help="s before the first message")
    return parser  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.rate <= 0:
        print("replay: error: --rate must be > 0", file=sys.stderr)
        return 2
    try:
        return _replay(args)
    except BagError as err:
        print(f"replay: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _replay(args: argparse.Namespace) -> int:
    check_bag_path(args.bag)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("replay")
    try:
        with AnyReader([args.bag], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections if not args.topics or c.topic in args.topics]
            if not conns:
                raise BagError(f"{args.bag}: none of the topics {args.topics} is in the bag")
            player = Player(node, conns, args)
            if args.wait_subscribers:
                player.wait_for_subscribers(args.wait_subscribers)
            time.sleep(args.delay)
            n = player.play(reader.messages(connections=conns))
        time.sleep(LINGER)
    except READ_ERRORS as err:  # a bag rosbags cannot read: one line, no traceback
        raise BagError(f"{args.bag}: cannot read the bag ({err})") from err
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    topics = ", ".join(f"{t} {k}" for t, k in sorted(player.counts.items()))
    print(f"replay: {n} messages published ({topics})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
