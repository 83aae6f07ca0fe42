"""Oversized and flooding messages (a hostile node on the domain) are refused on their bytes,
counted and logged in O(1) lines per second; supplies stay within their limits, the last valid
setpoint stays in force, the recorder keeps every contract topic whole, and the plant and the
controller keep >= 95 % of their periods during a flood (their own counts). Each flood starts
SETTLE s after its process matched: a process that joins the domain stalls the loop for about
1/3 s by itself (Fast DDS, RELIABILITY.md "Found, not fixed"), flood or not. The loop's
steady state during a flood is reported (a pytest warning, in the suite's warnings summary),
not asserted: the valid commands queue behind the flood's messages in the plant's reader
(RELIABILITY.md)."""

from __future__ import annotations

import json
import math
import signal
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_harness import (  # noqa: E402
    KIT,
    PLANT_IDX,
    REPO,
    Ros,
    controller_state,
    force_publisher,
    plant_state,
    settled,
)
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.processes import fifo_permitted  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]
NEEDS_FIFO = pytest.mark.skipif(not fifo_permitted(), reason="the 1 kHz loop's share of "
                                "periods needs SCHED_FIFO (root or an rtprio limit)")  # fmt: skip
RATE = 1000.0  # Hz: the default loop
FORCE, S_D = 0.05, 50.0  # N, N/m: a steady error of 1 mm shows the commands are applied
ON_TIME = 0.95  # periods during the flood (the nodes' counts), at least; or, on a machine so
COST = 0.05  # busy that the loop misses periods without a flood, its share over BASELINE s
BASELINE = 2.0  # before the flood, less COST [s]
SETTLE = 2.0  # s from a flood process's match to its flood: its joining's stall is over
LOG_LIMIT = 100_000  # bytes a node's log may grow by over a flood
FLOOD = [sys.executable, str(REPO / "test" / "oversized_flood.py")]


def loop(ros: Ros) -> tuple[Any, Any, list[Any]]:
    """Plant and controller at 1 kHz with a constant external force; their series."""
    ps, cs = plant_state(ros), controller_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 100)
    force_publisher(ros, [FORCE])
    ros.start_node("plant", {"sensor_rate_hz": RATE})
    ros.start_node("controller", {"control_rate_hz": RATE, "S_d": S_D})
    ros.spin_until(lambda: settled(ps, FORCE, S_D, rtol=0.05)[0], 60.0, "the loop to settle",
                   lambda: settled(ps, FORCE, S_D)[1])  # fmt: skip
    return ps, cs, diags


def flood(ros: Ros, name: str, topic: str, kind: str, seconds: float = 3.0,
          wait_acked: float = 0.0, settle: float = SETTLE,
          tail: int = 0) -> dict[str, Any]:  # fmt: skip
    """Run oversized_flood.py; its result, with the ROS-time window [s] it flooded in."""
    args = ["--topic", topic, "--kind", kind, "--seconds", str(seconds), "--wait-acked",
            str(wait_acked), "--settle", str(settle), "--tail", str(tail)]  # fmt: skip
    proc = ros.start(name, [*FLOOD, *args], watch=False)
    ros.spin_until(lambda: proc.poll() is not None, seconds + wait_acked + 90.0,
                   f"{name} to finish", lambda: ros.log_tail(name))  # fmt: skip
    result = json.loads((ros.logs / f"{name}.out").read_text().strip().splitlines()[-1])
    return result | {"window": (result["start"], result["end"])}


def caught_up(ros: Ros, diags: list[Any], node: str, series: Sequence[Any], end: float) -> None:
    """Spin until this test has the loop's messages past ``end`` and a traffic report of
    ``node`` sent after it (this process may lag on a busy machine: the nodes' stamps count)."""
    ros.spin_until(lambda: all(s.t and s.t[-1] > end + 0.5 for s in series), 60.0,
                   "the loop's messages after the flood")  # fmt: skip
    ros.spin_until(lambda: traffic_stamp(diags, node) > end, 90.0, f"{node}'s report after it")


def steady_in(ps: Any, window: tuple[float, float], delta_d: float = 0.0,
              S_d: float = S_D) -> tuple[bool, str]:  # fmt: skip
    """Whether e = delta - delta_d stays within 10 % of F / S_d over ``window``."""
    t, rows = ps.since(window[0])
    e = rows[t < window[1], PLANT_IDX["delta"]] - delta_d
    target = FORCE / S_d
    if not len(e):
        return False, "no plant_state in the window reached this process"
    text = f"e in [{e.min() * 1e3:.4f}, {e.max() * 1e3:.4f}] mm, target {target * 1e3:.4f} mm"
    return bool(len(e) and np.all(np.abs(e - target) <= 0.1 * target)), text


def log_size(ros: Ros, name: str) -> int:
    return sum(p.stat().st_size for p in ros.logs.glob(f"{name}.*") if p.is_file())


def _traffic(diags: list[Any], node: str) -> list[tuple[float, Any]]:
    name = f"{c.NAMESPACE}/{node}: traffic"
    return [(c.stamp_seconds(a), s) for a in diags for s in a.status if s.name == name]


def traffic(diags: list[Any], node: str) -> dict[str, str]:
    """The values of a node's latest 'traffic' status."""
    found = _traffic(diags, node)
    return {kv.key: kv.value for kv in found[-1][1].values} if found else {}


def traffic_stamp(diags: list[Any], node: str) -> float:
    """The stamp [s] of a node's latest 'traffic' status (-inf before any)."""
    found = _traffic(diags, node)
    return found[-1][0] if found else -math.inf


def accounted(diags: list[Any], node: str, topic: str) -> np.ndarray:
    """(refused, lost, late) of ``topic`` in ``node``'s latest traffic report."""
    now = traffic(diags, node)
    return np.array([int(now.get(f"{topic} {key}", 0)) for key in ("refused", "lost", "late")])


PERIOD_KEYS = {"plant": "periods_published", "controller": "periods"}  # traffic counters


def periods_reported(diags: list[Any], node: str, window: tuple[float, float]) -> float | None:
    """The share of the 1 kHz periods over ``window`` that ``node`` ran, from its own traffic
    reports just before and after it (not this process's reception, which a busy machine
    delays); None without a report on each side."""
    found = [(t, {kv.key: kv.value for kv in s.values}) for t, s in _traffic(diags, node)]
    before = [f for f in found if f[0] <= window[0]]
    after = [f for f in found if f[0] >= window[1]]
    if not before or not after:
        return None
    (t0, a), (t1, b) = before[-1], after[0]
    key = PERIOD_KEYS[node]
    return (int(b[key]) - int(a[key])) / ((t1 - t0) * RATE)


@NEEDS_FIFO
@pytest.mark.parametrize(("topic", "node"), [("voltage_command", "plant"),
                                             ("joint_states", "controller")])  # fmt: skip
def test_a_huge_message_flood_leaves_the_loop_on_time(ros: Ros, topic: str, node: str) -> None:
    ps, cs, diags = loop(ros)
    before = log_size(ros, node)
    settled_at = time.time()  # (ROS time: the nodes' stamps in real time)
    ros.spin_until(lambda: traffic_stamp(diags, node) > settled_at, 10.0,
                   f"{node}'s report after the loop settled")  # fmt: skip
    counted = accounted(diags, node, topic)  # (before the flood: the plant's own late start)
    sent = flood(ros, "flood", topic, "huge", tail=3)  # (3 spaced out: a lost end shows)
    window = sent["window"]
    for who in PERIOD_KEYS:
        caught_up(ros, diags, who, (ps, cs), window[1])
    ok, text = steady_in(ps, window)  # reported, not asserted (see the module's docstring)
    if not ok:
        warnings.warn(f"the loop left its steady state during the flood: {text}", stacklevel=1)
    counts = traffic(diags, node)
    shares = {who: periods_reported(diags, who, window) for who in PERIOD_KEYS}
    for who, share in shares.items():
        quiet = periods_reported(diags, who, (window[0] - BASELINE, window[0]))
        least = ON_TIME if quiet is None else min(ON_TIME, quiet - COST)
        assert share is not None and share >= least, (
            f"{who}: {share} of the periods during the flood < {least}"
        )

    def since() -> np.ndarray:  # (refused, lost, late) counted since the flood began
        return accounted(diags, node, topic) - counted

    # the node may still be reading the flood's last messages when the flood ends: its 1 Hz
    # reports must account for every message sent (refused, lost in transit or published
    # before the node matched the flood's publisher); the 3 sent 50 ms apart after it show
    # the loss of its last ones (one was missing once, lost with none of its stream after it)
    ros.spin_until(lambda: since().sum() >= sent["sent"], 10.0,
                   f"{node} to count each of the {sent['sent']} flood messages",
                   lambda: f"{sent}, {traffic(diags, node)}")  # fmt: skip
    refused, lost, late = since()
    assert refused >= 1, (sent, counts)
    grown = log_size(ros, node) - before
    assert grown < LOG_LIMIT, f"{node}'s log grew by {grown} bytes over the flood"
    v = np.array(ps.rows)[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    assert np.all(np.isfinite(v)) and v.min() >= 0.0 and v.max() <= 10000.0
    print(f"{topic} flood of {sent['sent']} x {sent['bytes']} B: plant "
          f"{100 * (shares['plant'] or 0):.1f} %, controller "
          f"{100 * (shares['controller'] or 0):.1f} "
          f"% of the periods; {refused} refused, {lost} lost, {late} late; "
          f"log +{grown} B")  # fmt: skip


def test_wrong_setpoint_floods_leave_the_last_valid_setpoint(ros: Ros) -> None:
    ps, cs, diags = loop(ros)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
    imp = ros.node.create_publisher(Float64MultiArray, "impedance", latched)
    ref = ros.node.create_publisher(JointTrajectory, "reference", latched)
    imp.publish(c.impedance(KIT, 40.0, 10.0))
    ref.publish(c.reference(KIT, 0.0, 0.002, 0.0, 0.0))  # (a zero stamp: now)
    new = {"delta_d": 0.002, "rtol": 0.05}
    ros.spin_until(lambda: settled(ps, FORCE, 40.0, **new)[0], 30.0, "the new setpoint",
                   lambda: settled(ps, FORCE, 40.0, **new)[1])  # fmt: skip
    names = [f"flood_{t}_{k}" for t in ("impedance", "reference") for k in ("wrong", "huge")]
    floods = [ros.start(n, [*FLOOD, "--topic", n.split("_")[1], "--kind", n.split("_")[2],
                            "--seconds", "2", "--settle", str(SETTLE)], watch=False)
              for n in names]  # fmt: skip
    ros.spin_until(lambda: all(p.poll() is not None for p in floods), 90.0, "the floods")
    results = [json.loads((ros.logs / f"{n}.out").read_text().strip().splitlines()[-1])
               for n in names]  # fmt: skip
    window = (min(r["start"] for r in results), max(r["end"] for r in results))
    caught_up(ros, diags, "controller", (ps, cs), window[1])
    ok, text = steady_in(ps, window, delta_d=0.002, S_d=40.0)  # timing: reported only
    if not ok:
        warnings.warn(f"the loop left delta_d + F / S_d during the floods: {text}", stacklevel=1)
    t, rows = cs.since(window[0])
    s_d = rows[t < window[1], list(cs.names).index("S_d")]
    assert len(s_d) and np.all(s_d == 40.0), f"S_d left 40 N/m: {np.unique(s_d)}"
    counts = traffic(diags, "controller")
    assert int(counts["impedance refused"]) >= 2 and int(counts["reference refused"]) >= 2


def test_recorder_keeps_the_contract_topics_under_a_10_mb_flood(ros: Ros, tmp_path: Path) -> None:
    from test_recorder import FLOOD as CONTRACT_FLOOD
    from test_recorder import assert_recorded, recorder_report, start_recorder

    bag = tmp_path / "flood_bag"
    start_recorder(ros, bag)
    contract = ros.start(
        "contract", [*CONTRACT_FLOOD, "--rate", "1000", "--duration", "6"], watch=False
    )  # (it may end before the big flood's process)
    big = flood(ros, "big", "voltage_command", "mega", seconds=4.0, settle=0.0)  # (in the other)
    ros.spin_until(lambda: contract.poll() is not None, 90.0, "the contract flood to finish")
    assert contract.returncode == 0, ros.log_tail("contract")
    # one more 10 MB sample, acknowledged: the flood's writer may go before any of its samples
    # reached the recorder (ci22), and waiting for them all during the contract flood held the
    # recorder up until the contract writers overwrote what it had not taken (ci24)
    last = flood(ros, "last", "voltage_command", "mega", seconds=0.001, wait_acked=60.0,
                 settle=0.0)  # fmt: skip
    published = json.loads((ros.logs / "contract.out").read_text().splitlines()[-1])["published"]
    proc = ros.procs["recorder"]
    ros.watched.discard("recorder")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0, ros.log_tail("recorder")
    summary = (ros.logs / "recorder.err").read_text()
    # (the 10 MB messages are refused: not in the bag); every contract topic whole. Before the
    # package's Fast DDS profile (deeper shared-memory queues, RELIABILITY.md entry 27), a
    # burst of the contract writers overflowed the transport under the flood and the latched
    # and best-effort topics lost 3-205 messages in most runs beside two CPU hogs
    assert_recorded(bag, published)
    missed = {t: v for t, v in recorder_report(bag).items() if v["lost"] or v["late"]}
    assert not missed, f"the recorder missed (counted) {missed}"
    assert "refused (over max_message_bytes)" in summary and " 0 dropped" in summary, summary
    assert big["bytes"] > 10_000_000 and last["acked"], last
    print(f"recorder under {big['sent']} x {big['bytes']} B: {summary.strip().splitlines()[-1]}")
