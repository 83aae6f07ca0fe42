"""``recorder``: record the actuator's topics into a rosbag2 bag (rosbags; MCAP by default).

``ros2 run deva_ros recorder [-o BAG] [--overwrite] [--ros-args -p key:=value ...]``

- Topics: every contract topic of each namespace (parameter ``namespaces``, default the node's
  own, /deva) plus /diagnostics, or the list in ``topics``. The reliable contract topics (state,
  commands, setpoints) are subscribed at start-up with the contract's QoS, which is also
  recorded as their offered QoS: nothing is lost to the recorder's graph polling (what a
  publisher sends before DDS has matched it with the recorder is still lost: volatile). A
  publisher whose QoS does not match the contract's is reported (log, /diagnostics): neither
  the recorder nor the nodes receive it. Every other topic (sensor data, /diagnostics, foreign
  topics) is subscribed as soon as a publisher of it is seen (the graph is searched every
  ``discovery_period``), with that publisher's reliability and durability, and recorded with
  the QoS profiles its publishers offer, as ``ros2 bag record`` does.
- The subscription callbacks only stamp the message with the node's clock (sim time with
  ``use_sim_time``) and queue its CDR bytes (raw subscriptions: no deserialisation); a writer
  thread writes them and flushes the bag every ``flush_period`` s, so a kill -9 loses at most
  that much (``repair BAG`` then rebuilds the index and metadata.yaml). When the queue is full,
  messages are dropped and counted; drops are reported in /diagnostics and at exit.
- Ctrl-C / SIGTERM close the bag cleanly (metadata.yaml, MCAP summary), after taking what the
  middleware still holds (spinning until 0.1 s without a message, at most 1 s).

Long because: the subscriptions, the queue and the writer thread share the counts they report.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import ROSClock
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from std_msgs.msg import Header

from deva_ros import cdr
from deva_ros import contract as c
from deva_ros.bag.writer import TYPESTORE, BagWriter, rosbags_qos
from deva_ros.errors import BagError, ConfigError
from deva_ros.node_params import RecorderNodeParams
from deva_ros.nodes.answers import LostAnswers
from deva_ros.nodes.common import (
    ERROR,
    OK,
    WARN,
    Parameters,
    diagnostic,
    diagnostic_array,
    run_node,
    spin_once,
    steady_timer,
    to_qos,
)
from deva_ros.nodes.intake import RefusalLog, SequenceGaps, TopicIntake, raw_with_info, unpack

_STOP = object()
REPORT_KEY = "deva_ros.recorder"  # bag metadata custom_data: the final counts (JSON)
IDLE_SLEEP = 0.002  # s: the writer's poll period when the queue is empty
WRITER_LIMIT = 35.0  # s the writer may take to write the backlog and close (< OUTPUTS_LIMIT)
SMALL_MESSAGE = 64 * 1024  # bytes: smaller messages are not held off by queue_bytes
DRAIN_QUIET, DRAIN_LIMIT = 0.1, 1.0  # s: at exit, spin until this quiet, at most this long


@dataclass(frozen=True)
class Wanted:
    """A topic to record: its type (None: learn it from the graph) and, for a reliable contract
    topic, the contract QoS it is subscribed with at start-up (None: on discovery)."""

    msgtype: str | None
    contract_qos: c.QosSpec | None = None


def wanted_topics(p: RecorderNodeParams, own_namespace: str) -> dict[str, Wanted]:
    """Full topic name -> what to record of it."""
    namespaces = _split(p.namespaces) or [own_namespace]
    names = _split(p.topics)
    wanted: dict[str, Wanted] = {}
    for ns in namespaces:
        for name in names or list(c.TOPICS):
            # an absolute name /NS/TOPIC of a contract topic is that topic in namespace NS
            prefix, _, rel = name.rpartition("/") if name.startswith("/") else (ns, "", name)
            topic = c.TOPICS.get(rel)
            full = c.full_name(rel, prefix or "/")
            if topic is None:
                wanted.setdefault(full, Wanted(None))
            else:
                wanted[full] = Wanted(topic.msgtype, topic.qos if topic.qos.reliable else None)
    if p.diagnostics:
        wanted[c.DIAGNOSTICS_TOPIC] = Wanted(c.DIAGNOSTICS_TYPE)
    return wanted


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.replace(" ", ",").split(",") if part.strip()]


def default_bag_name() -> Path:
    return Path(time.strftime("deva_%Y%m%d-%H%M%S"))


# --- QoS ---------------------------------------------------------------------------------------


def _duration(d: Any) -> QosTime:
    ns = d.nanoseconds if hasattr(d, "nanoseconds") else 0
    if ns >= 2**63 - 1 or ns < 0:  # "infinite" in rclpy
        return QosTime(0, 0)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def offered_qos(info: TopicEndpointInfo) -> Qos:
    """A publisher's offered QoS as rosbag2 records it."""
    q = info.qos_profile
    return Qos(
        history=QosHistory.KEEP_ALL if q.history == HistoryPolicy.KEEP_ALL
        else QosHistory.KEEP_LAST,
        depth=q.depth,
        reliability=QosReliability.RELIABLE if q.reliability == ReliabilityPolicy.RELIABLE
        else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if q.durability ==
        DurabilityPolicy.TRANSIENT_LOCAL else QosDurability.VOLATILE,
        deadline=_duration(q.deadline),
        lifespan=_duration(q.lifespan),
        liveliness=QosLiveliness.MANUAL_BY_TOPIC
        if q.liveliness == LivelinessPolicy.MANUAL_BY_TOPIC else QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_duration(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=False,
    )  # fmt: skip


def subscription_qos(publishers: Sequence[TopicEndpointInfo]) -> QoSProfile:
    """Reliable / transient local only if every publisher offers it (else nothing matches)."""
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    return _deep_qos(reliable, latched)


def incompatible(spec: c.QosSpec, publishers: Sequence[TopicEndpointInfo]) -> int:
    """How many publishers a subscription with the contract QoS ``spec`` cannot match."""
    return sum(
        (spec.reliable and p.qos_profile.reliability != ReliabilityPolicy.RELIABLE)
        or (spec.transient_local and p.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL)
        for p in publishers
    )


def _deep_qos(reliable: bool, latched: bool, depth: int = 1000) -> QoSProfile:
    """A deep queue (at least ``depth``), so that a burst is never lost in the middleware."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, 1000),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


# --- the node ----------------------------------------------------------------------------------


class Acknowledger:
    """The recorder's side of the plant's flow control (reader_ack): ready (a negative stamp)
    once the loop's topics of its namespace have publishers matched, repeated until the first
    period is in; then the last period whose plant_state and controller_state were received."""

    LOOP = ("joint_states", "load_cell", "plant_state", "voltage_command", "controller_state")

    def __init__(self, node: RecorderNode) -> None:
        ns = node.get_namespace()
        self.node = node
        self.pub = node.create_publisher(Header, c.READER_ACK_TOPIC, to_qos(c.ACK_QOS))
        self.msg = Header(frame_id=node.get_fully_qualified_name())
        self.last = {c.full_name(t, ns): -1.0 for t in ("plant_state", "controller_state")}
        self.loop = [c.full_name(t, ns) for t in self.LOOP]
        self.acked = -1.0

    def announce(self) -> None:
        """Ready, while no period is acknowledged yet (called with the graph search)."""
        subs = self.node._subs
        if self.acked < 0.0 and all(
            t in subs and subs[t].get_publisher_count() > 0 for t in self.loop
        ):
            self._send(-1.0)

    def received(self, topic: str, data: bytes) -> None:
        """A message of plant_state / controller_state: acknowledged in lockstep (sim time;
        in real time the plant waits for the ready message only)."""
        if not self.node._sim_time[0]:
            return
        try:
            self.last[topic] = cdr.stamp_of(data)
        except cdr.ShapeError:
            return  # (not a period: whoever sent it, it acknowledges nothing)
        t = min(self.last.values())
        if t > self.acked:
            self.acked = t
            self._send(t)

    def _send(self, t: float) -> None:
        self.msg.stamp.sec, self.msg.stamp.nanosec = divmod(round(t * 1e9), 1_000_000_000)
        self.pub.publish(self.msg)


@dataclass
class TopicCounts:
    """Per-topic figures of the recording: received by the callback, dropped by the full
    queue, refused (over max_message_bytes), and lost before the callback (publication
    sequence gaps: in transit or in a queue) or published before the recorder matched."""

    received: int = 0
    dropped: int = 0
    refused: int = 0
    gaps: SequenceGaps = field(default_factory=SequenceGaps)

    def report(self) -> dict[str, int]:
        return {"received": self.received, "dropped": self.dropped, "refused": self.refused,
                "lost": self.gaps.lost, "late": self.gaps.late}  # fmt: skip


class RecorderNode(Node):
    """Records the actuator's topics into a bag: ``ros2 run deva_ros recorder [-o BAG]``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", namespace=c.NAMESPACE, **kwargs)
        self.answers = LostAnswers(self)  # (its parameter services)
        self.answers.wrap()
        self.cfg = Parameters(self, RecorderNodeParams())
        p: RecorderNodeParams = self.cfg.current
        self.wanted = wanted_topics(p, self.get_namespace())
        path = Path(p.output) if p.output else default_bag_name()
        try:
            self.bag = BagWriter(
                path, storage=p.storage, compression=p.compression, overwrite=p.overwrite,
                split_bytes=round(p.split_size_mib * 2**20), split_seconds=p.split_duration,
            )  # fmt: skip
        except BagError as err:
            raise ConfigError(str(err)) from err
        self.flush_period = p.flush_period
        # callbacks append, the writer thread pops: deque ends are thread-safe, and 25x
        # cheaper than queue.Queue (measured: 0.05 vs 1.4 us)
        self.queue: deque[Any] = deque()
        self.queue_size = p.queue_size
        self.max_message_bytes = p.max_message_bytes
        self.queue_bytes = p.queue_bytes
        self._bytes_in = 0  # queued by the callbacks (executor thread only)
        self._bytes_out = 0  # taken by the writer (writer thread only)
        self.refusals = RefusalLog(self.get_logger().warning)
        self._refused_intake: dict[str, TopicIntake] = {}
        self.report = ""  # the final counts (JSON), stored in the bag's metadata custom_data
        self._sim_time = [self._ros_clock().ros_time_is_active]  # read per message: cached
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.counts: dict[str, TopicCounts] = {}
        self.written = 0
        self.failure = ""
        self.unwritten = 0  # queued when the writer failed
        self.unmatched: dict[str, int] = {}  # contract topic -> publishers it cannot match
        self._publisher_counts: dict[str, int] = {}
        self._subs: dict[str, Any] = {}
        # topic -> (msgtype, offered QoS): the writer adds the connection at its first message
        self._described: dict[str, tuple[str, list[Qos]]] = {}
        self.writer = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self.writer.start()
        self.pub_diag = self.create_publisher(DiagnosticArray, c.DIAGNOSTICS_TOPIC, 10)
        self._ack: Acknowledger | None = None
        if p.acknowledge:
            self._ack = Acknowledger(self)
        steady_timer(self, p.discovery_period, self._discover)
        self.create_timer(1.0, self._publish_diagnostics)
        self._subscribe_contract_topics()
        self._discover()
        self.get_logger().info(
            f"recording {len(self.wanted)} topics into {path} ({p.storage}); "
            f"flush every {p.flush_period:g} s"
        )

    # subscriptions (executor thread)

    def _subscribe_contract_topics(self) -> None:
        for topic, want in self.wanted.items():
            if want.msgtype and want.contract_qos:
                spec = want.contract_qos
                qos = _deep_qos(spec.reliable, spec.transient_local, spec.depth)
                self._subscribe(topic, want.msgtype, [rosbags_qos(spec)], qos)

    def _discover(self) -> None:
        self._check_contract_publishers()
        if self._ack is not None:
            self._ack.announce()
        missing = [t for t in self.wanted if t not in self._subs]
        if not missing:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in missing:
            publishers = self.get_publishers_info_by_topic(topic) if topic in graph else []
            if publishers:
                msgtype = self.wanted[topic].msgtype or graph[topic][0]
                offered = [offered_qos(p) for p in publishers]
                self._subscribe(topic, msgtype, offered, subscription_qos(publishers))

    def _check_contract_publishers(self) -> None:
        """Report publishers of a contract topic that its contract QoS cannot match."""
        for topic, want in self.wanted.items():
            if want.contract_qos is None:
                continue
            n = self.count_publishers(topic)
            if self._publisher_counts.get(topic, 0) == n:
                continue
            self._publisher_counts[topic] = n
            bad = incompatible(want.contract_qos, self.get_publishers_info_by_topic(topic))
            if bad and bad != self.unmatched.get(topic):
                self.get_logger().warning(
                    f"{topic}: {bad} publisher(s) offer a QoS incompatible with the contract's "
                    f"({want.contract_qos.name}): not recorded (nor received by the nodes)"
                )
            self.unmatched[topic] = bad

    def _subscribe(self, topic: str, msgtype: str, offered: list[Qos], qos: QoSProfile) -> None:
        # the writer thread owns the bag (sqlite3 objects are bound to their thread): described
        # before any message of the topic is queued, added by the writer at the first one
        self._described[topic] = (msgtype, offered)
        counts = self.counts.setdefault(topic, TopicCounts())
        clock, sim_time, wall_ns = self.get_clock(), self._sim_time, time.time_ns
        buffer, size, node = self.queue, self.queue_size, self
        gaps, largest = counts.gaps, self._largest(topic)
        ack = self._ack if self._ack and topic in self._ack.last else None

        def on_message(first: Any, info: dict[str, Any] | None = None) -> None:
            data, seq = unpack(first, info)
            counts.received += 1
            gaps.add(seq)
            n = len(data)
            if n > largest:
                node._refuse(topic, counts, n, largest)
                return
            if ack is not None:  # (before a drop: a drop is counted, it must not stall)
                ack.received(topic, data)
            # the byte budget holds large messages only: the contract's are never held off by
            # a flood of big foreign ones (queue_size bounds them)
            big = n > SMALL_MESSAGE and node._bytes_in - node._bytes_out + n > node.queue_bytes
            if len(buffer) >= size or big or node.failure:  # (after a failure: none written)
                counts.dropped += 1
                return
            # ROS time is the system time unless sim time is active (time_ns: ~30x cheaper)
            buffer.append((topic, clock.now().nanoseconds if sim_time[0] else wall_ns(), data))
            node._bytes_in += n

        self._subs[topic] = raw_with_info(self, c.message_class(msgtype), topic, on_message, qos)
        self.get_logger().info(f"subscribed {topic} [{msgtype}]")

    def _largest(self, topic: str) -> int:
        """The largest message recorded on ``topic``: max_message_bytes, and for a contract
        topic its contract size (a larger one is not a contract message)."""
        namespace, _, name = topic.rpartition("/")
        contract = cdr.MAX_BYTES.get(name) if name in c.TOPICS and namespace else None
        return min(self.max_message_bytes, contract or self.max_message_bytes)

    def _refuse(self, topic: str, counts: TopicCounts, n: int, largest: int) -> None:
        counts.refused += 1
        intake = self._refused_intake.setdefault(topic, TopicIntake(topic))
        why = f"{n} bytes, more than {largest} (max_message_bytes or the topic's contract size)"
        self.refusals.refuse(intake, "size", why + ": not recorded")

    def _on_parameters_set(self, params: list[Parameter]) -> None:
        if any(x.name == "use_sim_time" for x in params):
            self._sim_time[0] = self._ros_clock().ros_time_is_active

    def _ros_clock(self) -> ROSClock:
        return cast(ROSClock, self.get_clock())  # a node's clock is a ROSClock (rclpy's Node)

    # writing (writer thread)

    def _write_loop(self) -> None:
        next_flush = time.monotonic() + self.flush_period
        connections: dict[str, Connection] = {}
        try:
            self.bag.open()
            while True:
                try:
                    item = self.queue.popleft()
                except IndexError:
                    item = None
                    time.sleep(IDLE_SLEEP)
                if item is _STOP:
                    if self.report:
                        self.bag.set_custom_data(REPORT_KEY, self.report)
                    break
                if item is not None:
                    self._write(item, connections)
                if time.monotonic() >= next_flush:
                    self.bag.flush()
                    next_flush = time.monotonic() + self.flush_period
        except Exception as err:  # reported in diagnostics and at exit; the bag is closed
            self.failure = f"{type(err).__name__}: {err}"  # callbacks now count drops
            self.unwritten = sum(item is not _STOP for item in self.queue)
            self.queue.clear()
        finally:
            self.bag.close()

    def _write(self, item: tuple[Any, Any, Any], connections: dict[str, Connection]) -> None:
        topic, ns, data = item
        self._bytes_out += len(data)
        conn = connections.get(topic)
        if conn is None:
            msgtype, offered = self._described[topic]
            conn = connections[topic] = self.bag.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=offered
            )
        self.bag.write(conn, ns, data)
        self.written += 1

    def finish(self, timeout: float = WRITER_LIMIT) -> str:
        """Take what DDS still holds, write what is queued and close the bag, all before any
        DDS entity is destroyed (a destruction that hangs cannot cost the bag: see
        deva_ros.nodes.teardown); the summary line. Nothing is taken after it (no spinning)."""
        try:
            self._drain()
        except BaseException as err:  # (a second Ctrl-C, a failing callback): close the bag
            self.get_logger().error(f"stopped taking the last messages: {err!r}")
        self.report = json.dumps(self.final_report(), sort_keys=True)
        if self.writer.is_alive():
            self.queue.append(_STOP)
            self.writer.join(timeout)
        if self.writer.is_alive():  # (the process is about to end: the bag stays unclosed)
            self.failure = self.failure or f"the writer did not finish within {timeout:g} s"
            return self.summary() + f"; BAG NOT CLOSED: run `repair {self.bag.path}`"
        return self.summary()

    def _drain(self, quiet: float = DRAIN_QUIET, limit: float = DRAIN_LIMIT) -> None:
        """Spin until no message came for ``quiet`` s (at most ``limit`` s): what the
        middleware already received for the subscriptions is not lost at Ctrl-C."""
        executor = self.executor
        if executor is None or not self.context.ok():
            return
        start = seen_at = time.monotonic()
        seen = sum(x.received for x in self.counts.values())
        while (now := time.monotonic()) - seen_at < quiet and now - start < limit:
            spin_once(executor, quiet / 5)
            if (n := sum(x.received for x in self.counts.values())) != seen:
                seen, seen_at = n, time.monotonic()

    def final_report(self) -> dict[str, Any]:
        """Every count of the recording (stored in the bag: metadata custom_data REPORT_KEY)."""
        return {"topics": {t: x.report() for t, x in sorted(self.counts.items())},
                "failure": self.failure, "unwritten": self.unwritten}  # fmt: skip

    def summary(self) -> str:
        """One line: written, received, and every kind of loss (a WARNING when any)."""
        total = {k: sum(x.report()[k] for x in self.counts.values())
                 for k in ("received", "dropped", "refused", "lost", "late")}  # fmt: skip
        text = (
            f"{self.bag.path}: {self.written} messages written on {len(self.counts)} topics, "
            f"{total['received']} received, {total['dropped']} dropped"
        )
        losses = {t: x.gaps.lost for t, x in sorted(self.counts.items()) if x.gaps.lost}
        if losses:
            text += f"; WARNING: lost before the recorder {total['lost']} ({_short(losses)})"
        late = {t: x.gaps.late for t, x in sorted(self.counts.items())
                if x.gaps.late and t in self.wanted and self._volatile(t)}  # fmt: skip
        if late:
            text += f"; published before the recorder matched: {_short(late)}"
        if total["refused"]:
            text += f"; {total['refused']} refused (over max_message_bytes)"
        if self.failure:
            text += f"; WRITER FAILED: {self.failure} ({self.unwritten} queued messages lost)"
        return text

    def _volatile(self, topic: str) -> bool:
        want = self.wanted.get(topic)
        return not (want and want.contract_qos and want.contract_qos.transient_local)

    # diagnostics

    def _publish_diagnostics(self) -> None:
        self.refusals.flush()
        report = {t: x.report() for t, x in sorted(self.counts.items())}
        total = {k: sum(r[k] for r in report.values()) for k in ("dropped", "lost", "refused")}
        unmatched = {t: n for t, n in self.unmatched.items() if n}
        problems = [f"{n} messages {k}" for k, n in total.items() if n]
        if unmatched:
            problems.append(f"publishers with an incompatible QoS on {', '.join(unmatched)}")
        level = ERROR if self.failure else WARN if problems else OK
        message = self.failure or "; ".join(problems) or "recording"
        values: dict[str, object] = {
            "kind": "recorder", "bag": str(self.bag.path), "written": self.written,
            **total, "queued": len(self.queue), "files": len(self.bag.files),
            "topics_subscribed": f"{len(self._subs)} of {len(self.wanted)}",
        }  # fmt: skip
        for topic, r in report.items():
            values[topic] = ", ".join(f"{n} {k}" for k, n in r.items())
        for topic, n in sorted(unmatched.items()):
            values[f"{topic} incompatible publishers"] = n
        status = diagnostic(f"{self.get_fully_qualified_name()}: bag", level, message, values,
                            "deva_ros recorder")  # fmt: skip
        self.pub_diag.publish(diagnostic_array(self, [status]))


def _short(counts: dict[str, int], most: int = 4) -> str:
    """'topic n, ...' for the largest few."""
    top = sorted(counts.items(), key=lambda kv: -kv[1])[:most]
    more = f", ... ({len(counts)} topics)" if len(counts) > most else ""
    return ", ".join(f"{t} {n}" for t, n in top) + more


def _cli_overrides(argv: list[str]) -> tuple[list[str], list[Parameter]]:
    """``-o BAG`` / ``--overwrite`` (before ``--ros-args``) as parameter overrides."""
    ros_at = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    parser = argparse.ArgumentParser(prog="recorder", add_help=False)
    parser.add_argument("-o", "--output")
    parser.add_argument("--overwrite", action="store_true")
    known, rest = parser.parse_known_args(argv[1:ros_at])
    overrides = []
    if known.output:
        overrides.append(Parameter("output", value=known.output))
    if known.overwrite:
        overrides.append(Parameter("overwrite", value=True))
    return [argv[0], *rest, *argv[ros_at:]], overrides


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``recorder``."""
    argv, overrides = _cli_overrides(list(sys.argv if args is None else args))

    def make() -> RecorderNode:
        return RecorderNode(parameter_overrides=overrides)

    return run_node(make, "recorder", argv, executor=EventsExecutor)


if __name__ == "__main__":
    sys.exit(main())
