"""What a node takes in, accounted for: every message counted, every message lost on the way
(publication sequence numbers), every refusal counted per reason and logged in bounded form.

rclpy hands out each message's publication sequence number (rmw message info) but not the
publisher's id, so messages are attributed to a publisher's stream by their numbers (each
publisher's are increasing): a number one above a stream's last continues it, a larger one
skips messages that were lost, and one at or below every stream's last starts a new stream (a
second publisher, or a restarted one: not a loss). A stream's first number n > 1 means n - 1
messages were published before this subscriber matched (a late start), counted apart. The
total (lost + late) is exact for any interleaving of publishers that stay up; when several
start at once, a message may be taken for another's, which can move counts between lost and
late, and a restarted publisher whose numbers reach its old stream's can be taken for it
(a loss or two may then go uncounted). A stream's last messages, lost with none of its own
after them, show nowhere: only a later number of the same stream reveals a gap.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

MAX_STREAMS = 8  # publishers told apart per topic (the oldest stream is forgotten)
LOG_PERIOD = 1.0  # s: at most one refusal line per topic and period


class SequenceGaps:
    """Messages lost between the publishers of one topic and this subscriber."""

    __slots__ = ("late", "lost", "streams")

    def __init__(self) -> None:
        self.lost = 0  # skipped within a stream: lost in transit or in a queue
        self.late = 0  # published before a stream's first message reached us
        self.streams: list[int] = []  # last number of each stream, most recent first

    def add(self, seq: int | None) -> int:
        """Account for message number ``seq``; the number lost just before it."""
        streams = self.streams
        if not seq or seq < 0:  # (not provided by this rmw)
            return 0
        if streams and seq == streams[0] + 1:  # the common case: the next one
            streams[0] = seq
            return 0
        best = -1
        for i, last in enumerate(streams):
            if last < seq and (best < 0 or last > streams[best]):
                best = i
        if best < 0:  # a new or restarted publisher
            streams.insert(0, seq)
            del streams[MAX_STREAMS:]
            self.late += seq - 1
            return 0
        gap = seq - streams[best] - 1
        del streams[best]
        streams.insert(0, seq)
        self.lost += gap
        return gap


class TopicIntake:
    """Counts of one subscribed topic: received, lost (sequence gaps), late, refused.
    ``latest_only``: a topic whose newest message supersedes the others (a real-time
    setpoint in a depth-1 queue): overwritten ones are not losses, gaps are not counted."""

    __slots__ = ("gaps", "latest_only", "received", "refused", "topic")

    def __init__(self, topic: str, *, latest_only: bool = False) -> None:
        self.topic = topic
        self.latest_only = latest_only
        self.received = 0
        self.gaps = SequenceGaps()
        self.refused: Counter[str] = Counter()  # reason -> count

    def values(self) -> dict[str, int]:
        """The counts for /diagnostics (keys: received, lost, late, refused)."""
        return {"received": self.received, "lost": self.gaps.lost, "late": self.gaps.late,
                "refused": sum(self.refused.values())}  # fmt: skip


def subscribe_raw(
    node: Node,
    msg_class: Any,
    topic: str,
    qos: QoSProfile,
    on_bytes: Callable[[bytes], None],
    intake: TopicIntake,
) -> Subscription:
    """A raw subscription (the serialised bytes, not a message) that counts each message and
    its sequence gaps in ``intake`` before ``on_bytes(data)``.

    rclpy 7.1's EventsExecutor calls a callback that takes message info with one argument,
    the (message, info) pair, where the other executors pass two: the callback takes either,
    and its type is set explicitly (rclpy would infer "message only" from its signature)."""
    gaps = intake.gaps
    track = not intake.latest_only

    def on_message(first: Any, info: dict[str, Any] | None = None) -> None:
        data, seq = unpack(first, info)
        intake.received += 1
        if track:
            gaps.add(seq)
        on_bytes(data)

    return raw_with_info(node, msg_class, topic, on_message, qos)


def unpack(first: Any, info: dict[str, Any] | None) -> tuple[bytes, int | None]:
    """(bytes, publication sequence number) of a raw callback's arguments, whichever way the
    executor passed them (see subscribe_raw)."""
    data, info = first if info is None else (first, info)
    return data, info.get("publication_sequence_number")


def raw_with_info(
    node: Node, msg_class: Any, topic: str, callback: Callable[..., None], qos: QoSProfile
) -> Subscription:
    """A raw subscription whose ``callback(first, info=None)`` gets the message info (the
    callback type set explicitly: rclpy would infer "message only" from that signature)."""
    sub = node.create_subscription(msg_class, topic, callback, qos, raw=True)
    sub._callback_type = Subscription.CallbackType.WithMessageInfo
    return sub


class RefusalLog:
    """Refused input messages, logged in bounded form: the first of each topic at once, the
    rest summarised at most once per LOG_PERIOD ("N refused in the last 1 s"), so a flood
    costs O(1) log bytes per second. Counts live in each topic's TopicIntake."""

    def __init__(self, log: Callable[[str], None]) -> None:
        self._log = log
        self._pending: dict[str, tuple[int, str]] = {}  # topic -> (unlogged count, last reason)
        self._logged_at: dict[str, float] = {}

    def refuse(self, intake: TopicIntake, reason: str, detail: str) -> None:
        """Count a refusal of ``reason`` (a short key: size, shape, value, ...) with a bounded
        ``detail``; log it now or in the next summary."""
        intake.refused[reason] += 1
        topic = intake.topic
        now = time.monotonic()
        last = self._logged_at.get(topic)
        if last is None or now - last >= LOG_PERIOD:
            pending, _ = self._pending.pop(topic, (0, ""))
            more = f" (and {pending} more refused in the last {now - last:.1f} s)" \
                if pending and last is not None else ""  # fmt: skip
            self._log(f"{topic} refused ({reason}): {detail[:200]}{more}")
            self._logged_at[topic] = now
        else:
            count, _ = self._pending.get(topic, (0, ""))
            self._pending[topic] = (count + 1, f"{reason}: {detail[:200]}")

    def flush(self) -> None:
        """Log the summaries that are due (call it periodically, e.g. with the diagnostics)."""
        now = time.monotonic()
        for topic, (count, last) in list(self._pending.items()):
            if now - self._logged_at.get(topic, 0.0) >= LOG_PERIOD:
                self._log(f"{topic}: {count} more refused in the last "
                          f"{now - self._logged_at[topic]:.1f} s (last: {last})")  # fmt: skip
                self._logged_at[topic] = now
                del self._pending[topic]
