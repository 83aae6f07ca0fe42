"""The harness of the multi-process ROS 2 tests: a ROS domain of a test's own, its processes,
and a test node that observes and drives them (fixtures ``domain`` and ``ros`` in conftest.py).

Each test has its own ROS domain (claimed: see DOMAINS) and rclpy context, localhost discovery
only, and stops every process it started (SIGINT, SIGKILL after STOP_GRACE; logs in the test's
tmp_path/logs): the processes are deva_ros.processes's, as bringup's. Nothing waits on a fixed
sleep: the test node spins until a condition on the received messages holds or a deadline
passes, then fails saying what it saw.
Environment: DEVA_TEST_RT_RATE_HZ (real-time loop rate, default 250), DEVA_TEST_DOMAIN_BASE
(first domain tried), DEVA_TEST_EXECUTOR=single (the test node on rclpy's
SingleThreadedExecutor instead of the cheaper EventsExecutor).
"""

from __future__ import annotations

import bisect
import math
import os
import subprocess
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import hang_guard
import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from deva_ros import contract as c
from deva_ros.contract import RclpyKit
from deva_ros.errors import ProcessError
from deva_ros.nodes.common import to_qos
from deva_ros.nodes.lifecycle_client import ANSWER_LOST, GOALS
from deva_ros.params import read_yaml
from deva_ros.processes import Domains, Processes, node_command, node_env
from deva_ros.scenarios import ClosedLoopScenario, scenario_path
from deva_ros.sim.closed_loop import run_closed_loop

REPO = Path(__file__).resolve().parent.parent
NS = c.NAMESPACE
KIT = RclpyKit()
STOP_GRACE = 60.0  # s a process gets after SIGINT before SIGKILL (bringup's: above a node's
# own bounded teardown; a node that is not stuck takes well under a second)
TEARDOWN_LIMIT = 15.0  # s each step of the test node's own DDS teardown may take
# One ROS domain per test, from DOMAINS. A domain is claimed with a lock file (other runs of
# this file at the same time skip it) and only if no ROS node is found in it (other test
# suites, leftover processes): cross-talk would make nodes of two tests drive each other.
DOMAINS = range(100, 231)
_START = int(os.environ.get("DEVA_TEST_DOMAIN_BASE", 100 + 16 * (os.getpid() % 8)))
_DOMAINS = Domains(DOMAINS, _START, "test")

# The real-time closed loop of the tests runs at RT_RATE_HZ (plant sensor rate = controller
# rate): 250 Hz by default, so that a loaded 2-core machine (three 1 kHz Python processes plus
# this one) keeps the loop real time; DEVA_TEST_RT_RATE_HZ=1000 tests the default rate.
RT_RATE_HZ = float(os.environ.get("DEVA_TEST_RT_RATE_HZ", "250"))
RT_PLANT = {"sensor_rate_hz": RT_RATE_HZ}
RT_CONTROLLER = {"control_rate_hz": RT_RATE_HZ}
PLANT_IDX = {name: i for i, name in enumerate(c.PLANT_STATE_NAMES)}
CONTROLLER_IDX = {name: i for i, name in enumerate(c.CONTROLLER_STATE_NAMES)}


# --- the harness ----------------------------------------------------------------------------


def ros_value(value: object) -> str:
    """A ``-p name:=value`` literal that ROS types like the declaration (doubles with a '.')."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if ("." in text or "inf" in text or "nan" in text) else f"{value:.17e}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    return str(value)


class Series:
    """Rows (stamp [s], *values) of a named-vector topic, in arrival order, plus wall times."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self.t: list[float] = []
        self.rows: list[tuple[float, ...]] = []
        self.wall: list[float] = []
        self.sub: Any = None

    def add(self, msg: JointState) -> None:
        if tuple(msg.name) == self.names:
            values = tuple(msg.position)
        else:
            values = tuple(c.vector_values(msg, self.names).values())
        self.t.append(c.stamp_seconds(msg))
        self.rows.append(values)
        self.wall.append(time.monotonic())

    def __len__(self) -> int:
        return len(self.rows)

    def last(self, name: str) -> float:
        return self.rows[-1][self.names.index(name)] if self.rows else math.nan

    def since(self, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """Stamps and rows (as arrays) from stamp t0 on (stamps are increasing)."""
        i = bisect.bisect_left(self.t, t0)
        rows = np.array(self.rows[i:], dtype=float).reshape(-1, len(self.names))
        return np.array(self.t[i:], dtype=float), rows

    def window(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """The last ``seconds`` of stamps."""
        return self.since(self.t[-1] - seconds) if self.t else self.since(math.inf)


class Ros:
    """A ROS domain for one test: its processes, and a test node to observe and drive them."""

    def __init__(self, domain: int, logs: Path) -> None:
        self.domain = domain
        self.logs = logs
        self.processes = Processes(logs, node_env(domain), cwd=REPO)  # logs/NAME.out, .err
        self.env = self.processes.env
        self.procs = self.processes.procs
        self.watched: set[str] = set()  # processes that must stay alive
        self.ctx = rclpy.Context()
        rclpy.init(
            context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = Node("integration_test", namespace=NS, context=self.ctx)
        # the events executor costs ~1/3 of the CPU per message (the machine is small);
        # it is spun from this (the main) thread only
        single = os.environ.get("DEVA_TEST_EXECUTOR") == "single"
        executor = SingleThreadedExecutor if single else EventsExecutor
        self.executor = executor(context=self.ctx)
        self.executor.add_node(self.node)
        self._clients: dict[tuple[Any, str], Any] = {}  # (service type, name) -> client

    # processes

    def start(self, name: str, cmd: Sequence[str], *, watch: bool = True) -> subprocess.Popen:
        """Start ``cmd`` in its own process group, stdout/stderr to logs/NAME.out/.err."""
        proc = self.processes.start(name, cmd)
        if watch:
            self.watched.add(name)
        return proc

    def start_node(
        self,
        kind: str,
        params: Mapping[str, object] | None = None,
        *,
        params_file: Path | None = None,
        name: str | None = None,
    ) -> subprocess.Popen:
        """``python -m deva_ros.nodes.KIND_node --ros-args [--params-file F] -p k:=v ...``."""
        args = [] if params_file is None else ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            args += ["-p", f"{key}:={ros_value(value)}"]
        return self.start(name or kind, node_command(kind, *args))

    def log_tail(self, name: str, lines: int = 8) -> str:
        return self.processes.log_tail(name, lines)

    def check_alive(self) -> None:
        for name, status in self.processes.exited(sorted(self.watched)).items():
            self.watched.discard(name)
            pytest.fail(f"{name} exited with status {status}{self.log_tail(name)}")

    def stop(self, names: Iterable[str] | None = None) -> dict[str, int]:
        """SIGINT to each process group, SIGKILL after STOP_GRACE s; their exit statuses."""
        chosen = list(self.procs if names is None else names)
        self.watched.difference_update(chosen)
        return self.processes.stop(chosen, grace=STOP_GRACE)

    def close(self) -> None:
        """Destroy the test node first, while the processes it talks to are alive (a
        participant killed meanwhile, whose lease expires during the destruction, is what
        deadlocks Fast DDS: deva_ros.nodes.teardown), each step bounded (hang_guard); then
        stop the processes."""
        try:
            for step, call in (("executor shutdown", self.executor.shutdown),
                               ("destroy the test node", self.node.destroy_node),
                               ("context shutdown", self.ctx.try_shutdown)):  # fmt: skip
                with hang_guard.within(TEARDOWN_LIMIT, f"Ros.close: {step}"):
                    call()
        finally:
            self.stop()

    # observing

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=left)

    def spin_until(
        self,
        cond: Callable[[], object],
        timeout: float,
        what: str,
        detail: Callable[[], str] = lambda: "",
    ) -> None:
        """Spin until cond() is true; fail after ``timeout`` s (or when a watched process
        dies) saying what was awaited and ``detail()``."""
        deadline = time.monotonic() + timeout
        while True:
            self.spin_for(0.05)
            if cond():
                return
            self.check_alive()
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout:g} s waiting for {what}; {detail()}")

    def vector(self, topic: str, names: Sequence[str], qos: c.QosSpec) -> Series:
        """Record a named-vector topic (plant_state, controller_state)."""
        series = Series(names)
        profile = to_qos(qos)
        profile.depth = 1000  # the test node may lag; nothing reliable is lost
        series.sub = self.node.create_subscription(JointState, topic, series.add, profile)
        return series

    def messages(self, msgtype: Any, topic: str, qos: QoSProfile | int) -> list[Any]:
        """Record every message of a topic (low-rate topics)."""
        received: list[Any] = []
        self.node.create_subscription(msgtype, topic, received.append, qos)
        return received

    def subscribers(self, topic: str) -> set[str]:
        """Names of the nodes that subscribe ``topic`` (from the graph)."""
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def wait_matched(self, publisher: Any, what: str, timeout: float = 30.0) -> None:
        self.spin_until(lambda: publisher.get_subscription_count() > 0, timeout, what)

    def call(
        self,
        srv_type: Any,
        name: str,
        request: Any,
        timeout: float = 20.0,
        carried_out: Callable[[], bool | None] | None = None,
    ) -> Any:
        """The answer of service ``name``, one client per service. A request or its answer
        can be lost (deva_ros.nodes.lifecycle_client's docstring): without an answer after
        ANSWER_LOST s the request is sent again, or, for one that must not be repeated
        (``carried_out`` given), ``carried_out()`` tells: True (done: None is returned,
        warned), False (not done: sent again) or None (wait)."""
        client = self._clients.get((srv_type, name))
        if client is None:
            client = self._clients[srv_type, name] = self.node.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, timeout, f"service {name}")
        futures = [client.call_async(request)]
        asked = [time.monotonic()]

        def answered() -> bool:
            if any(f.done() for f in futures):
                return True
            if time.monotonic() - asked[0] > ANSWER_LOST:
                done = None if carried_out is None else carried_out()
                if done:
                    return True
                if carried_out is None or done is False:
                    futures.append(client.call_async(request))
                asked[0] = time.monotonic()
            return False

        self.spin_until(answered, timeout, f"the answer of {name}")
        done = [f for f in futures if f.done()]
        if not done:
            warnings.warn(f"{name}: a request or its answer was lost; carried out all the same",
                          stacklevel=2)  # fmt: skip
            return None
        return done[0].result()


# --- helpers --------------------------------------------------------------------------------


def plant_state(ros: Ros) -> Series:
    return ros.vector("plant_state", c.PLANT_STATE_NAMES, c.STATE_QOS)


def controller_state(ros: Ros) -> Series:
    return ros.vector("controller_state", c.CONTROLLER_STATE_NAMES, c.STATE_QOS)


def force_publisher(ros: Ros, force: list[float], rate_hz: float = 20.0) -> Any:
    """Publish external_force = force[0] [N] at rate_hz (a timer of the test node)."""
    pub = ros.node.create_publisher(WrenchStamped, "external_force", to_qos(c.COMMAND_QOS))

    def tick() -> None:
        now = ros.node.get_clock().now().nanoseconds * 1e-9
        pub.publish(c.load_cell(KIT, now, force[0]))

    ros.node.create_timer(1.0 / rate_hz, tick)
    return pub


def settled(
    ps: Series,
    force: float,
    S_d: float,
    *,
    delta_d: float = 0.0,
    rtol: float = 0.02,
    atol: float = 0.0,
    window: float = 0.5,
) -> tuple[bool, str]:
    """Whether, over the last ``window`` s of plant_state, F_int == force and the mean of
    e = delta - delta_d is within rtol of force / S_d (+ atol [m]), every sample within
    twice that; and a summary of the window."""
    if not ps.t:
        return False, "no plant_state yet"
    t, rows = ps.window(window)
    target = force / S_d
    e = rows[:, PLANT_IDX["delta"]] - delta_d
    f_int = rows[:, PLANT_IDX["F_int"]]
    span = t[-1] - t[0]
    tripped = rows[:, PLANT_IDX["fault"]] != 0.0
    volts = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    text = (
        f"last {span:.3f} s ({len(t)} samples, t = {t[-1]:.3f}): F_int in "
        f"[{f_int.min():.6g}, {f_int.max():.6g}] N, e = {e.mean() * 1e3:.5f} mm "
        f"(range {e.min() * 1e3:.5f}..{e.max() * 1e3:.5f}), target F/S_d = {target * 1e3:.5f} mm"
        f"; V1, V2 in [{volts.min():.0f}, {volts.max():.0f}] V"
        + ("; A SUPPLY IS TRIPPED (breakdown fault latched)" if tripped.any() else "")
    )
    ok = (
        span >= 0.9 * window
        and len(t) >= 50
        and np.all(np.abs(f_int - force) <= 1e-9)
        and abs(e.mean() - target) <= rtol * abs(target) + atol
        and np.all(np.abs(e - target) <= 2.0 * (rtol * abs(target) + atol))
    )
    return bool(ok), text


def wait_settled(
    ros: Ros, ps: Series, force: float, S_d: float, timeout: float, **kw: Any
) -> float:
    """Spin until settled(); return the window's mean error [m]."""
    state = {"text": ""}

    def check() -> bool:
        ok, state["text"] = settled(ps, force, S_d, **kw)
        return ok

    ros.spin_until(
        check,
        timeout,
        f"e = F_int / S_d = {force:g} / {S_d:g} N/m to {100 * kw.get('rtol', 0.02):g} %",
        lambda: state["text"],
    )
    _, rows = ps.window(kw.get("window", 0.5))
    return float(np.mean(rows[:, PLANT_IDX["delta"]])) - kw.get("delta_d", 0.0)


def write_scenario(path: Path, overrides: Mapping[str, Any], base: str = "fig8") -> Path:
    """A YAML copy of a scenario with dotted-key overrides applied (for the reference node)."""
    data = read_yaml(scenario_path(base))
    for key, value in overrides.items():
        *groups, name = key.split(".")
        target = data
        for g in groups:
            target = target.setdefault(g, {})
        target[name] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def compare_to_offline(
    scenario: ClosedLoopScenario,
    stamps: np.ndarray,
    delta: np.ndarray,
    tol: float = 1e-9,
    source: str = "over ROS",
) -> str:
    """Assert the plant's delta over ROS equals the offline closed loop at every control
    period (matched by stamp); return a summary."""
    offline = run_closed_loop(scenario).columns
    live = {round(float(t) * 1e9): float(d) for t, d in zip(stamps, delta, strict=True)}
    wanted = [round(float(t) * 1e9) for t in offline["t"]]
    missing = [ns for ns in wanted if ns not in live]
    present = [k for k, ns in enumerate(wanted) if ns in live]
    common = max(
        (abs(live[wanted[k]] - offline["plant_delta"][k]) for k in present), default=math.nan
    )
    assert not missing, (
        f"{len(missing)} of {len(wanted)} offline periods missing {source}, first at "
        f"t = {missing[0] * 1e-9:.4f} s, last at t = {missing[-1] * 1e-9:.4f} s (stamps "
        f"{min(live) * 1e-9:.4f}..{max(live) * 1e-9:.4f} s, {len(live)} periods; the "
        f"{len(present)} present equal the offline run to {common:.2e} m)"
    )
    ours = np.array([live[ns] for ns in wanted])
    diff = np.abs(ours - offline["plant_delta"])
    worst = int(np.argmax(diff))
    assert diff.max() <= tol, (
        f"delta {source} differs from the offline run by up to {diff.max():.3e} m at "
        f"t = {offline['t'][worst]:.4f} s (ROS {ours[worst]:.12g}, offline "
        f"{offline['plant_delta'][worst]:.12g}); first difference > {tol:g} m at t = "
        f"{offline['t'][int(np.argmax(diff > tol))]:.4f} s"
    )
    return (
        f"{len(wanted)} periods equal to {diff.max():.2e} m; "
        f"|delta| up to {np.abs(ours).max() * 1e3:.3f} mm"
    )


def claim_domain() -> tuple[int, Any]:
    """A free ROS domain (of DOMAINS) and what holds it (close it to release)."""
    try:
        claim = _DOMAINS.claim()
    except ProcessError as err:
        pytest.fail(str(err))
    return claim.number, claim


# --- managed (lifecycle) nodes ----------------------------------------------------------------


def change_state(ros: Ros, node: str, transition: str | int) -> bool:
    """Ask ``node`` (e.g. 'plant') for a lifecycle transition, by label ('configure') or by
    lifecycle_msgs/Transition id, through its ~/change_state service; whether it succeeded.
    By label, a lost request or answer is made up for as bringup's client does (Ros.call)."""
    wanted = (
        Transition(label=transition) if isinstance(transition, str) else Transition(id=transition)
    )
    goal = GOALS.get(transition) if isinstance(transition, str) else None
    start = lifecycle_state(ros, node) if goal is not None else None
    if start == goal:
        goal = None  # (refused, surely: its goal state tells nothing if its answer is lost)

    def carried_out() -> bool | None:
        if goal is None:
            return None  # (cannot tell: wait for the answer)
        state = lifecycle_state(ros, node)
        return True if state == goal else False if state == start else None

    answer = ros.call(ChangeState, f"{NS}/{node}/change_state",
                      ChangeState.Request(transition=wanted), carried_out=carried_out)  # fmt: skip
    return True if answer is None else bool(answer.success)


def lifecycle_state(ros: Ros, node: str) -> str:
    """The label of ``node``'s current state (~/get_state)."""
    return ros.call(GetState, f"{NS}/{node}/get_state", GetState.Request()).current_state.label


def available_transitions(ros: Ros, node: str) -> set[str]:
    """The labels of the transitions ``node`` offers now (~/get_available_transitions)."""
    answer = ros.call(GetAvailableTransitions, f"{NS}/{node}/get_available_transitions",
                      GetAvailableTransitions.Request())  # fmt: skip
    return {t.transition.label for t in answer.available_transitions}


class TransitionEvents(list):
    """(start, goal) state labels of a node's ~/transition_event messages, as they come;
    ``matched()``: its subscription has the publisher (a volatile topic: what is published
    before is not received)."""

    sub: Any = None

    def matched(self) -> bool:
        return self.sub is not None and self.sub.get_publisher_count() > 0


def transition_events(ros: Ros, node: str) -> TransitionEvents:
    """Record ``node``'s ~/transition_event messages."""
    events = TransitionEvents()
    events.sub = ros.node.create_subscription(
        TransitionEvent, f"{NS}/{node}/transition_event",
        lambda m: events.append((m.start_state.label, m.goal_state.label)), 10,
    )  # fmt: skip
    return events
