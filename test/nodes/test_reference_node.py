"""The reference node in real time (in-process tier): a timer held off its thread skips
periods (rclpy's timer does), and each one is counted as a sample missed, in its exit line
and its last traffic status, against the time that passed."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy")

from inprocess import Tier

from deva_ros.nodes.reference_node import ReferenceNode

RATE = 200.0  # Hz: a rate this process keeps up with on a busy machine
HOLD = 0.3  # s the test holds the executor's thread
SLACK = 0.1  # s


def test_a_held_timer_counts_the_samples_it_missed(tier: Tier) -> None:
    node = tier.add(ReferenceNode, scenario="fig8", rate_hz=RATE)
    tier.spin_until(lambda: node.published >= 5, "the first samples")
    start = node._start
    assert start is not None
    time.sleep(HOLD)  # (the executor is not spun: the timer's periods pass without a tick)
    before = node.published
    tier.spin_until(lambda: node.published >= before + 5, "samples after the hold")
    elapsed = time.monotonic() - start
    assert node.missed >= 0.9 * HOLD * RATE, (node.missed, node.due, node.published)
    # every period since the start is a sample sent or one counted missed (this process may
    # be held off a core after the last tick: SLACK)
    assert (elapsed - SLACK) * RATE <= node.due <= elapsed * RATE + 1, (node.due, elapsed)
    text = node.finish()
    assert f"{node.missed} of its {node.due} timer periods missed" in text, text

    def final() -> list[dict[str, str]]:  # (finish() sent it: the node's last counts)
        return [s for s in tier.statuses("reference: traffic") if s.get("final") == "true"]

    tier.spin_until(final, "the reference's final traffic status")
    status = final()[-1]
    assert (status["samples_due"], status["samples_missed"]) == (str(node.due), str(node.missed))
    assert status["level"] == "1" and "samples missed" in status["message"], status
