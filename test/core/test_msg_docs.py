"""msg_docs/ documents exactly what deva_ros.contract declares."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from deva_ros import contract

DOC = (Path(__file__).resolve().parents[2] / "msg_docs" / "README.md").read_text("utf-8")
QOS = (contract.SENSOR_QOS, contract.COMMAND_QOS, contract.STATE_QOS, contract.SETPOINT_QOS)


def _topic_row(name: str) -> str:
    rows = [line for line in DOC.splitlines() if line.startswith(f"| `{name}` |")]
    assert len(rows) == 1, f"msg_docs must have exactly one table row for topic {name}"
    return rows[0]


@pytest.mark.parametrize("name", sorted(contract.TOPICS))
def test_every_topic_is_documented_with_type_and_qos(name: str) -> None:
    topic = contract.TOPICS[name]
    cells = [c.strip() for c in _topic_row(name).split("|")[1:-1]]
    assert cells[1] == f"`{topic.msgtype}`"
    assert cells[2] == topic.qos.name


def test_no_undocumented_or_stale_topics() -> None:
    documented = set(re.findall(r"^\| `(\w+)` \| `\w+/msg/", DOC, flags=re.MULTILINE))
    assert documented == set(contract.TOPICS)


@pytest.mark.parametrize(
    "names", [contract.CONTROLLER_STATE_NAMES, contract.PLANT_STATE_NAMES], ids=["ctrl", "plant"]
)
def test_every_vector_entry_is_documented(names: tuple[str, ...]) -> None:
    for name in names:
        assert f"`{name}`" in DOC, f"vector entry {name} is not documented"


def test_qos_table_matches_profiles() -> None:
    assert {t.qos for t in contract.TOPICS.values()} <= set(QOS)
    for spec in QOS:
        row = next(line for line in DOC.splitlines() if line.startswith(f"| {spec.name} |"))
        assert ("reliable" in row and "best effort" not in row) == spec.reliable
        assert ("transient local" in row) == spec.transient_local
        assert f"keep last {spec.depth} " in row
