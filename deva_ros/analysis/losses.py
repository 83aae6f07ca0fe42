"""What a recorded run lost, end to end, per contract topic: the messages its publisher sent
(the publishing node's last /diagnostics: every deva_ros node sends its counts at exit), the
messages in the bag, and the recorder's own counts (stored in the bag's metadata: lost before
its callback by publication sequence gaps, dropped by its full queue, refused as too large,
published before it matched). Also the plant's periods: published, missed (a stall beyond
its catch-up) and without a fresh command; and the reference node's samples: its timer's
periods in real time (due) and those it missed (rclpy skips a late timer's periods).

``findings`` are the lines a user must see (bringup and analyze print them): any message lost
and why (overload, late start), and more than 1 % of the plant's periods or of the reference's
samples missed.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import yaml
from rosbags.highlevel import AnyReader

from deva_ros import contract as c

RECORDER_REPORT = "deva_ros.recorder"  # bag metadata custom_data key (the recorder node's)
PUBLISHER = {
    "joint_states": "plant", "load_cell": "plant", "plant_state": "plant",
    "voltage_command": "controller", "controller_state": "controller",
    "reference": "reference", "impedance": "reference", "external_force": "reference",
}  # fmt: skip
MISSED_LIMIT = 0.01  # a run that missed more periods than this is called out


@dataclass(frozen=True)
class TopicLoss:
    """One contract topic: published (None: no count from its node), recorded, and the
    recorder's figures."""

    topic: str
    published: int | None
    recorded: int
    lost: int = 0  # sequence gaps before the recorder's callback
    late: int = 0  # published before the recorder matched the publisher
    dropped: int = 0  # the recorder's queue was full
    refused: int = 0  # larger than the recorder's max_message_bytes

    @property
    def missing(self) -> int | None:
        """Published but not in the bag (None: unknown)."""
        return None if self.published is None else max(self.published - self.recorded, 0)

    @property
    def reliable(self) -> bool:
        return c.TOPICS[self.topic].qos.reliable


@dataclass
class LossReport:
    """A run's losses (see the module docstring)."""

    topics: list[TopicLoss]
    periods: dict[str, int] = field(default_factory=dict)  # published, missed, without_command
    nodes_without_counts: list[str] = field(default_factory=list)
    recorder_failure: str = ""
    known: bool = True  # the bag holds the nodes' or the recorder's counts (not a sim bag)
    not_final: list[str] = field(default_factory=list)  # nodes whose exit report is missing
    inputs_lost: dict[str, dict[str, int]] = field(default_factory=dict)  # node -> topic -> n
    samples: dict[str, int] = field(default_factory=dict)  # the reference's: due, missed

    @property
    def findings(self) -> list[str]:
        out = []
        for x in self.topics:
            if x.missing:
                kind = "reliable" if x.reliable else "best effort"
                why = [f"{n} {k}" for k, n in (("lost before the recorder", x.lost),
                       ("published before it matched (late start)", x.late),
                       ("dropped by its full queue (overload)", x.dropped),
                       ("refused as too large", x.refused)) if n]  # fmt: skip
                seen = "; ".join(why) or "not seen by it"
                out.append(f"{x.topic} ({kind}): {x.missing} of {x.published} published "
                           f"messages not in the bag ({seen})")  # fmt: skip
        published, missed = self.periods.get("published", 0), self.periods.get("missed", 0)
        if published and missed > MISSED_LIMIT * (published + missed):
            out.append(f"overload: the plant missed {missed} of {published + missed} periods "
                       f"({100 * missed / (published + missed):.1f} %)")  # fmt: skip
        due, missed = self.samples.get("due", 0), self.samples.get("missed", 0)
        if due and missed > MISSED_LIMIT * due:
            out.append(f"overload: the reference missed {missed} of its {due} samples "
                       f"({100 * missed / due:.1f} %: its timer was held off a core; the "
                       "controller kept the newest setpoint)")  # fmt: skip
        for node, lost in self.inputs_lost.items():
            for topic, n in lost.items():
                out.append(f"the {node} did not receive {n} {topic} messages (lost on the way "
                           "or overwritten in its queue: it was held off a core)")  # fmt: skip
        if self.not_final:
            out.append(f"{', '.join(self.not_final)}: the last counts in the bag are not the "
                       "exit report (killed, or the recorder stopped first): what is missing "
                       "may be more than shown")  # fmt: skip
        if self.nodes_without_counts:
            out.append(f"no final counts from {', '.join(self.nodes_without_counts)} in the bag "
                       "(killed, or stopped before it could report): losses unknown")  # fmt: skip
        if self.recorder_failure:
            out.append(f"the recorder's writer failed: {self.recorder_failure}")
        return out

    def to_json(self) -> dict[str, Any]:
        """The report for JSON (analyze's ``recording``): per topic its counts and missing,
        periods, findings."""
        topics = {x.topic: {**asdict(x), "missing": x.missing} for x in self.topics}
        for entry in topics.values():
            del entry["topic"]
        return {"topics": topics, "periods": self.periods, "samples": self.samples,
                "inputs_lost": self.inputs_lost, "findings": self.findings}  # fmt: skip

    def table(self) -> str:
        """Per topic: published, recorded, missing, and the recorder's figures."""
        head = f"{'topic':<18}{'published':>11}{'recorded':>10}{'missing':>9}{'lost':>7}" \
            f"{'late':>7}{'dropped':>9}"  # fmt: skip
        rows = [head]
        for x in self.topics:
            pub = "?" if x.published is None else str(x.published)
            miss = "?" if x.missing is None else str(x.missing)
            rows.append(f"{x.topic:<18}{pub:>11}{x.recorded:>10}{miss:>9}{x.lost:>7}"
                        f"{x.late:>7}{x.dropped:>9}")  # fmt: skip
        if self.periods:
            p = self.periods
            rows.append(f"plant periods: {p.get('published', 0)} published, "
                        f"{p.get('missed', 0)} missed, {p.get('without_command', 0)} without "
                        "a fresh command")  # fmt: skip
        if self.samples:
            rows.append(f"reference samples: {self.samples.get('due', 0)} due, "
                        f"{self.samples.get('missed', 0)} missed")  # fmt: skip
        return "\n".join(rows)


def last_traffic(
    statuses: Iterable[tuple[str, Iterable[tuple[str, str]]]], namespace: str
) -> dict[str, dict[str, str]]:
    """Node -> the values of its last '<ns>/<node>: traffic' status, from (name, key-value
    pairs) of /diagnostics statuses in the order they were published."""
    prefix = namespace.rstrip("/") + "/"
    last: dict[str, dict[str, str]] = {}
    for name, values in statuses:
        if name.startswith(prefix) and name.endswith(": traffic"):
            last[name[len(prefix) : -len(": traffic")]] = dict(values)
    return last


def recorder_report(path: Path) -> dict[str, Any]:
    """The recorder's final counts from a bag folder's metadata.yaml (custom_data), if any."""
    meta = path / "metadata.yaml"
    if not meta.is_file():
        return {}
    info = yaml.safe_load(meta.read_text(encoding="utf-8")) or {}
    custom = info.get("rosbag2_bagfile_information", {}).get("custom_data") or {}
    return json.loads(custom[RECORDER_REPORT]) if RECORDER_REPORT in custom else {}


def build_report(
    namespace: str,
    recorded: Mapping[str, int],
    traffic: Mapping[str, Mapping[str, str]],
    recorder: Mapping[str, Any],
) -> LossReport:
    """The report from the messages in the bag per contract topic (relative name), the
    nodes' last traffic statuses and the recorder's counts."""
    per_topic = recorder.get("topics", {})
    topics = []
    for topic, node in PUBLISHER.items():
        if topic not in recorded and node not in traffic:
            continue  # neither recorded nor published here
        published = traffic.get(node, {}).get(f"published {topic}")
        mine = per_topic.get(c.full_name(topic, namespace), {})
        topics.append(TopicLoss(
            topic, None if published is None else int(published), recorded.get(topic, 0),
            **{k: int(mine.get(k, 0)) for k in ("lost", "late", "dropped", "refused")},
        ))  # fmt: skip
    plant = traffic.get("plant", {})
    periods = {k: int(plant[f"periods_{k}"]) for k in ("published", "missed", "without_command")
               if f"periods_{k}" in plant}  # fmt: skip
    reference = traffic.get("reference", {})
    samples = {k: int(reference[f"samples_{k}"]) for k in ("due", "missed")
               if f"samples_{k}" in reference}  # fmt: skip
    silent = sorted({PUBLISHER[x.topic] for x in topics if x.published is None})
    known = bool(traffic) or bool(recorder)
    not_final = sorted(node for node, values in traffic.items() if values.get("final") != "true")
    inputs_lost = {node: lost for node, values in traffic.items()
                   if (lost := {k[: -len(" lost")]: int(v) for k, v in values.items()
                                if k.endswith(" lost") and int(v)})}  # fmt: skip
    return LossReport(
        topics,
        periods,
        silent if known else [],
        str(recorder.get("failure", "") or ""),
        known,
        not_final,
        inputs_lost,
        samples,
    )


def loss_report(path: Path, namespace: str = c.NAMESPACE) -> LossReport:
    """The losses of the run recorded in ``path`` (a bag folder) for one namespace."""
    from deva_ros.bag.writer import TYPESTORE

    prefix = namespace.rstrip("/") + "/"
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        recorded: dict[str, int] = {}
        for conn in reader.connections:
            if conn.topic.startswith(prefix) and conn.topic[len(prefix) :] in PUBLISHER:
                topic = conn.topic[len(prefix) :]
                recorded[topic] = recorded.get(topic, 0) + conn.msgcount
        conns = [x for x in reader.connections if x.topic == c.DIAGNOSTICS_TOPIC]
        statuses = [(s.name, [(kv.key, kv.value) for kv in s.values])
                    for conn, _, raw in (reader.messages(connections=conns) if conns else ())
                    for s in cast(Any, reader.deserialize(raw, conn.msgtype)).status]  # fmt: skip
        # (AnyReader.messages(connections=[]) would read every message)
    return build_report(namespace, recorded, last_traffic(statuses, namespace),
                        recorder_report(path))  # fmt: skip
