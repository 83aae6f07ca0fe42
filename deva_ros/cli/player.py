"""The ROS side of ``replay``: publishers with the QoS the original publishers offered, and the
paced loop that publishes a bag's recorded CDR bytes (see deva_ros/cli/replay.py)."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, QosDurability, QosReliability
from rosgraph_msgs.msg import Clock

from deva_ros.bag.reader import check_bag_path, read_errors
from deva_ros.bag.writer import TYPESTORE
from deva_ros.contract import message_class
from deva_ros.errors import BagError
from deva_ros.nodes.middleware import use_fastdds_profile

if TYPE_CHECKING:
    from deva_ros.cli.replay import Args

LINGER = 0.5  # s the publishers stay after the last message (reliable retransmissions)
# history a reliable topic keeps at least: KEEP_LAST drops the oldest sample a slow reader has
# not acknowledged yet, so a deeper history (writer-side only; it matches the same readers)
# holds ~10 s of a 1 kHz topic for a busy reader
RELIABLE_DEPTH = 10_000
ACK_TIMEOUT = 10.0  # s the reliable publishers wait at the end for their readers' acks


def publisher_qos(conn: Connection) -> QoSProfile:
    """The recorded offered QoS (first profile) as a publisher profile; a reliable volatile
    topic keeps at least RELIABLE_DEPTH messages (a latched one its recorded depth)."""
    offered = getattr(conn.ext, "offered_qos_profiles", None) or []
    q = offered[0] if offered else None
    reliable = q is None or q.reliability == QosReliability.RELIABLE
    latched = q is not None and q.durability == QosDurability.TRANSIENT_LOCAL
    depth = q.depth if q is not None and q.depth > 0 else 1000
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, RELIABLE_DEPTH) if reliable and not latched else depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Player:
    """Publishers for a bag's connections, and the paced loop."""

    def __init__(self, node: Node, conns: Sequence[Connection], args: Args) -> None:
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
        self.span = 0.0  # s of wall time from the first message published to the last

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
        self.span = time.monotonic() - t0
        return n

    def wait_acknowledged(self) -> list[str]:
        """Wait (ACK_TIMEOUT in all) until the readers acknowledged every reliable message (a
        reader that missed some asks again; leaving earlier would lose them); the topics
        whose readers did not."""
        deadline = time.monotonic() + ACK_TIMEOUT
        late = []
        for pub in self.pubs.values():
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(seconds=left)):
                late.append(pub.topic_name)
        return late


def _clock(ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
    return msg


def replay(args: Args) -> int:
    check_bag_path(args.bag)
    use_fastdds_profile()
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
        unacknowledged = player.wait_acknowledged()
        time.sleep(LINGER)
    except read_errors() as err:  # a bag rosbags cannot read: one line, no traceback
        raise BagError(f"{args.bag}: cannot read the bag ({err})") from err
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    topics = ", ".join(f"{t} {k}" for t, k in sorted(player.counts.items()))
    print(f"replay: {n} messages published in {player.span:.2f} s ({topics})")
    for topic in unacknowledged:
        print(
            f"replay: WARNING: {topic}: its readers did not acknowledge every message within "
            f"{ACK_TIMEOUT:g} s: they may have lost some",
            file=sys.stderr,
        )
    return 0
