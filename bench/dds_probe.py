"""Child processes of the DDS loop benchmark (bench/bench_dds_loop.py); each prints one JSON
line of figures on stdout when stopped with SIGINT.

- ``ping --executor E --schedule S --rate R``: the bare baseline. Publishes JointState and
  WrenchStamped (the plant's measurement types and QoS) carrying the period number k, at the
  rate, and times the Float64MultiArray that comes back carrying k.
- ``pong --executor E``: answers each JointState with a Float64MultiArray [k, 0] (the command
  type and QoS), nothing else.
- ``count --executor E``: the bare receiver of the recorder benchmark: subscribes every contract
  topic (raw, the flood's QoS, depth 1000 as the recorder) and counts.
- ``plant [--ros-args ...]`` and ``controller [--ros-args ...]``: the real nodes (their
  parameters, executor and schedule), instrumented: the plant notes when each measurement goes
  out and when each voltage_command arrives (with its values), the controller which measurement
  each command answers and when it goes out; both write their trace (npz, DEVA_BENCH_TRACE)
  at exit, and :func:`match_loop` pairs them.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from deva_ros import cdr
from deva_ros import contract as c
from deva_ros.contract import message_class
from deva_ros.nodes.common import EXECUTORS, Pacer, run_node, set_realtime_priority, to_qos
from deva_ros.nodes.controller_node import ControllerNode
from deva_ros.nodes.plant_node import PlantNode

KIT = c.RclpyKit()
LOCKSTEP_QOS = to_qos(c.COMMAND_QOS, reliable=True)  # reliable, depth 1000, as in lockstep
WARMUP = 1.0  # s left out after the first answer (discovery, first messages)


def cpu_seconds(pid: int | None = None) -> float:
    """User + system CPU time of a process [s] (this one by default)."""
    with open(f"/proc/{pid or os.getpid()}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def loop_figures(
    ticks: Sequence[float], pubs: Sequence[float], replies: Sequence[float], period: float
) -> dict[str, Any]:
    """Latency publish -> answer [ms] (p50/p99/max), the fraction of periods whose answer had
    not arrived by the next tick (or never did), and the tick jitter |interval - T| [ms]."""
    n = min(len(ticks), len(pubs), len(replies))
    tick = np.asarray(ticks[:n], dtype=float)
    pub = np.asarray(pubs[:n], dtype=float)
    reply = np.asarray(replies[:n], dtype=float)
    answered_at = np.isfinite(reply).nonzero()[0]
    start = tick[answered_at[0]] + WARMUP if len(answered_at) else np.inf
    keep = tick >= start
    if not keep.any():
        return {"periods": 0, "error": "no answer"}
    keep[-1] = False  # the last period has no next tick
    lat = (reply - pub)[keep]
    next_tick = np.append(tick[1:], np.inf)[keep]
    fresh = np.isfinite(reply[keep]) & (reply[keep] <= next_tick)
    jitter = np.abs(np.diff(tick[keep.nonzero()[0][0] :]) - period)
    answered = lat[np.isfinite(lat)] * 1e3
    return {
        "periods": int(keep.sum()),
        "lat_p50_ms": _pct(answered, 50),
        "lat_p99_ms": _pct(answered, 99),
        "lat_max_ms": float(answered.max()) if len(answered) else math.nan,
        "unanswered": int(keep.sum() - len(answered)),
        "no_fresh_fraction": float(1.0 - fresh.mean()),
        "jitter_p50_ms": _pct(jitter * 1e3, 50),
        "jitter_p99_ms": _pct(jitter * 1e3, 99),
        "jitter_max_ms": float(jitter.max() * 1e3),
        "rate_hz": float((len(tick) - 1) / (tick[-1] - tick[0])),
    }


# --- the bare ping-pong ------------------------------------------------------------------------


class Ping(Node):
    """Measurement out, answer back, k in both."""

    def __init__(self, rate: float, schedule: str) -> None:
        super().__init__("ping", namespace=c.NAMESPACE)
        self.period = 1.0 / rate
        self.k = 0
        self.ticks: list[float] = []
        self.pubs: list[float] = []
        self.replies: dict[int, float] = {}
        self.pub_joint = self.create_publisher(JointState, "joint_states", to_qos(c.SENSOR_QOS))
        self.pub_load = self.create_publisher(WrenchStamped, "load_cell", to_qos(c.SENSOR_QOS))
        self.create_subscription(
            Float64MultiArray, "voltage_command", self._on_reply, to_qos(c.COMMAND_QOS)
        )
        if schedule == "deadline":
            self.paced = Pacer(self.period, self._tick)
        else:
            self.create_timer(self.period, self._tick)

    def _tick(self) -> None:
        now = time.monotonic()
        self.ticks.append(now)
        t = self.k * self.period
        self.pubs.append(time.monotonic())
        self.pub_joint.publish(c.joint_states(KIT, t, float(self.k)))
        self.pub_load.publish(c.load_cell(KIT, t, 0.0))
        self.k += 1

    def _on_reply(self, msg: Float64MultiArray) -> None:
        self.replies.setdefault(int(msg.data[0]), time.monotonic())

    def figures(self) -> dict[str, Any]:
        replies = [self.replies.get(k, math.nan) for k in range(len(self.pubs))]
        return loop_figures(self.ticks, self.pubs, replies, self.period)


class FlatOut(Node):
    """Lockstep's bare bound: the next measurement goes out as soon as the answer to the last
    one is in (reliable QoS, as lockstep); counts round trips."""

    def __init__(self) -> None:
        super().__init__("ping", namespace=c.NAMESPACE)
        self.k = 0
        self.times: list[float] = []
        self.pub_joint = self.create_publisher(JointState, "joint_states", LOCKSTEP_QOS)
        self.pub_load = self.create_publisher(WrenchStamped, "load_cell", LOCKSTEP_QOS)
        self.create_subscription(
            Float64MultiArray, "voltage_command", self._on_reply, LOCKSTEP_QOS
        )
        self.create_timer(0.05, self._kick)  # until the pong answers

    def _kick(self) -> None:
        if not self.times:
            self._send()

    def _send(self) -> None:
        self.pub_joint.publish(c.joint_states(KIT, self.k * 1e-3, float(self.k)))
        self.pub_load.publish(c.load_cell(KIT, self.k * 1e-3, 0.0))

    def _on_reply(self, msg: Float64MultiArray) -> None:
        if int(msg.data[0]) == self.k:
            self.times.append(time.monotonic())
            self.k += 1
            self._send()

    def figures(self) -> dict[str, Any]:
        t = np.array(self.times)
        t = t[t >= t[0] + WARMUP] if len(t) else t
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else math.nan
        return {"round_trips_per_s": float(rate), "round_trips": len(t)}


class Pong(Node):
    """Answers each measurement at once."""

    def __init__(self, reliable: bool = False) -> None:
        super().__init__("pong", namespace=c.NAMESPACE)
        sensor = LOCKSTEP_QOS if reliable else to_qos(c.SENSOR_QOS)
        if not reliable:
            sensor.depth = 1  # as the controller
        self.pub = self.create_publisher(
            Float64MultiArray, "voltage_command", LOCKSTEP_QOS if reliable
            else to_qos(c.COMMAND_QOS)
        )  # fmt: skip
        self.create_subscription(JointState, "joint_states", self._on_joint, sensor)
        self.create_subscription(WrenchStamped, "load_cell", lambda msg: None, sensor)

    def _on_joint(self, msg: JointState) -> None:
        self.pub.publish(c.voltage_command(KIT, msg.position[0], 0.0))


class Count(Node):
    """Counts what arrives on every contract topic."""

    def __init__(self) -> None:
        super().__init__("count", namespace=c.NAMESPACE)
        self.counts = dict.fromkeys(c.TOPICS, 0)
        for name, topic in c.TOPICS.items():
            qos = to_qos(topic.qos)
            qos.depth = 1000
            self.create_subscription(
                message_class(topic.msgtype), name, self._counter(name), qos, raw=True
            )

    def _counter(self, name: str) -> Any:
        counts = self.counts

        def on_message(_raw: bytes) -> None:
            counts[name] += 1

        return on_message


# --- the instrumented plant --------------------------------------------------------------------


class ProbePlant(PlantNode):
    """The plant node, noting when each measurement goes out and each command arrives."""

    def __init__(self) -> None:
        super().__init__()
        self.ticks: list[float] = []
        self.pubs: list[tuple[float, int]] = []  # (time, stamp ns)
        self.commands: list[tuple[float, float, float]] = []  # (arrival, V1, V2)

    def _configure(self) -> None:  # (a managed node: the publishers come with configure)
        super()._configure()
        publish = self.pub_joint.publish

        def timed_publish(msg: JointState) -> None:
            stamp = msg.header.stamp
            self.pubs.append((time.monotonic(), stamp.sec * 1_000_000_000 + stamp.nanosec))
            publish(msg)

        self.pub_joint.publish = timed_publish  # type: ignore[method-assign]

    def _tick(self) -> None:
        start, published = time.monotonic(), len(self.pubs)
        super()._tick()
        if len(self.pubs) > published:  # (a tick with no physics step publishes nothing)
            self.ticks.append(start)

    def _on_command(self, data: bytes) -> None:  # (raw: the serialised message)
        self.commands.append((time.monotonic(), *cdr.float_array("voltage_command", data)[:2]))
        super()._on_command(data)

    def trace(self) -> dict[str, Any]:
        pubs = np.array(self.pubs, dtype=float).reshape(-1, 2)
        return {"ticks": np.array(self.ticks), "pub_t": pubs[:, 0], "pub_ns": pubs[:, 1],
                "cmd": np.array(self.commands).reshape(-1, 3), "period": self.period,
                "overruns": self.counts["overruns"]}  # fmt: skip


class ProbeController(ControllerNode):
    """The controller node, noting which measurement each command answers and when it goes
    out."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: list[tuple[float, float, float, float]] = []  # (time, stamp ns, V1, V2)
        self._answering = math.nan

    def _step(self, measurement: Any, reference: Any, impedance: Any) -> None:
        self._answering = round(measurement.t * 1e9)
        super()._step(measurement, reference, impedance)
        self._answering = math.nan

    def _publish_command(self, v1: float, v2: float) -> None:
        super()._publish_command(v1, v2)
        self.sent.append((time.monotonic(), self._answering, v1, v2))

    def trace(self) -> dict[str, Any]:
        return {"sent": np.array(self.sent).reshape(-1, 4)}


def match_loop(plant: dict[str, Any], ctrl: dict[str, Any]) -> dict[str, Any]:
    """Loop figures from the two traces (CLOCK_MONOTONIC is common to the processes): each
    measurement's command by stamp (the controller's, a float of ROS time: nearest within
    0.1 ms), its arrival at the plant by the command's values (the first arrival with those
    values after it went out)."""
    sent = ctrl["sent"][np.isfinite(ctrl["sent"][:, 1])]
    sent = sent[np.argsort(sent[:, 1], kind="stable")]
    cmd = plant["cmd"]
    replies = np.full(len(plant["pub_t"]), np.nan)
    legs = []
    for k, ns in enumerate(plant["pub_ns"]):
        i = _nearest(sent[:, 1], ns)
        if i is None:
            continue
        t_sent, _, v1, v2 = sent[i]
        legs.append(t_sent - plant["pub_t"][k])
        j = int(np.searchsorted(cmd[:, 0], t_sent))
        for jj in range(j, min(j + 5, len(cmd))):
            if cmd[jj, 1] == v1 and cmd[jj, 2] == v2:
                replies[k] = cmd[jj, 0]
                break
    figures = loop_figures(plant["ticks"], plant["pub_t"], replies, float(plant["period"]))
    leg = float(np.median(legs) * 1e3) if legs else math.nan
    return figures | {"to_controller_p50_ms": leg, "overruns": int(plant["overruns"])}


def _nearest(sorted_ns: np.ndarray, ns: float, tol: float = 1e5) -> int | None:
    i = int(np.searchsorted(sorted_ns, ns))
    best = min((j for j in (i - 1, i) if 0 <= j < len(sorted_ns)),
               key=lambda j: abs(sorted_ns[j] - ns), default=None)  # fmt: skip
    return best if best is not None and abs(sorted_ns[best] - ns) < tol else None


def _spin_bare(node: Node, executor: str, priority: int) -> None:
    from deva_ros.nodes.common import spin

    spinner = EXECUTORS[executor]()
    spinner.add_node(node)
    set_realtime_priority(priority)
    try:
        spin(spinner, node)
    except KeyboardInterrupt:
        pass
    finally:
        spinner.shutdown()


def main(argv: list[str]) -> int:
    role = argv[1]
    if role in ("plant", "controller"):
        holder: dict[str, Any] = {}

        def make() -> Node:
            holder["node"] = ProbePlant() if role == "plant" else ProbeController()
            return holder["node"]

        def report() -> None:
            np.savez(os.environ["DEVA_BENCH_TRACE"], **holder["node"].trace())
            print(json.dumps({"cpu_s": cpu_seconds()}), flush=True)

        return run_node(make, f"probe-{role}", argv[1:], on_exit=report)
    opts = dict(zip(argv[2::2], argv[3::2], strict=False))
    rclpy.init()
    executor = opts.get("--executor", "events")
    if role == "ping":
        node = Ping(float(opts.get("--rate", "1000")), opts.get("--schedule", "deadline"))
        _spin_bare(node, executor, int(opts.get("--priority", "0")))
        print(json.dumps(node.figures() | {"cpu_s": cpu_seconds()}), flush=True)
    elif role == "flat":
        node = FlatOut()
        _spin_bare(node, executor, 0)
        print(json.dumps(node.figures() | {"cpu_s": cpu_seconds()}), flush=True)
    elif role == "count":
        node = Count()
        _spin_bare(node, executor, 0)
        print(json.dumps({"received": node.counts, "cpu_s": cpu_seconds()}), flush=True)
    else:
        pong = Pong(opts.get("--reliable", "0") == "1")
        _spin_bare(pong, executor, int(opts.get("--priority", "0")))
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
