"""Accounting of a node's inputs (deva_ros.nodes.intake): messages lost between publishers and
a callback counted from publication sequence numbers, whatever the publishers' interleaving
and restarts; refusals logged in O(1) lines per second however many arrive."""

from __future__ import annotations

import random
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rclpy")

from deva_ros.nodes import intake
from deva_ros.nodes.intake import RefusalLog, SequenceGaps, TopicIntake


def test_consecutive_numbers_lose_nothing_and_a_gap_counts_what_it_skips() -> None:
    gaps = SequenceGaps()
    assert [gaps.add(n) for n in (1, 2, 3, 7, 8, 10)] == [0, 0, 0, 3, 0, 1]
    assert (gaps.lost, gaps.late) == (4, 0)


def test_a_late_first_message_and_a_restarted_publisher() -> None:
    gaps = SequenceGaps()
    for n in range(501, 601):  # matched after the publisher had sent 500
        gaps.add(n)
    for n in range(1, 51):  # the publisher restarted: its numbers begin again
        gaps.add(n)
    assert (gaps.lost, gaps.late) == (0, 500)
    gaps.add(53)
    assert gaps.lost == 2


def test_missing_numbers_are_ignored() -> None:
    gaps = SequenceGaps()
    for seq in (None, 0, -1, None):
        assert gaps.add(seq) == 0
    assert (gaps.lost, gaps.late, gaps.streams) == (0, 0, [])


@settings(max_examples=200, deadline=None)
@given(
    publishers=st.integers(1, 4),
    length=st.integers(1, 80),
    drop=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**32 - 1),
)
def test_interleaved_publishers_total_loss_is_exact(
    publishers: int, length: int, drop: float, seed: int
) -> None:
    """Several publishers on one topic, their messages interleaved in any order (each one's
    in order), some dropped: the total counted (lost + late) equals the total dropped."""
    rng = random.Random(seed)
    queues = [list(range(1, length + 1)) for _ in range(publishers)]
    received, dropped, late = [], 0, 0
    started = [False] * publishers
    while any(queues):
        i = rng.choice([k for k, q in enumerate(queues) if q])
        seq = queues[i].pop(0)
        if rng.random() < drop and queues[i]:  # (never the last: the stream's end is seen)
            if started[i]:
                dropped += 1
            else:
                late += 1
            continue
        started[i] = True
        received.append(seq)
    gaps = SequenceGaps()
    for seq in received:
        gaps.add(seq)
    assert gaps.lost + gaps.late == dropped + late  # (the split may differ: see intake)


def test_refusals_flood_costs_a_bounded_number_of_log_lines(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    now = [1000.0]
    monkeypatch.setattr(intake.time, "monotonic", lambda: now[0])
    lines: list[str] = []
    log = RefusalLog(lines.append)
    topic = TopicIntake("voltage_command")
    detail = "Float64MultiArray of 8000020 bytes: data: 1000000 entries, at most 16" * 10
    for second in range(3):
        for k in range(10_000):
            now[0] = 1000.0 + second + k * 1e-4
            log.refuse(topic, "shape", detail)
        log.flush()
    now[0] += 1.0
    log.flush()
    assert topic.refused["shape"] == 30_000
    assert len(lines) <= 7, lines  # about one per second and topic, whatever the flood
    assert all(len(line) < 400 for line in lines)  # the detail is bounded
    assert lines[0].startswith("voltage_command refused (shape): ")
    immediate = [x for x in lines if x.startswith("voltage_command refused (shape): ")]
    summarised = [int(m.group(1)) for x in lines if (m := re.search(r"(\d+) more refused", x))]
    assert len(immediate) + sum(summarised) == 30_000, lines  # every refusal accounted for
