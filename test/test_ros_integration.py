"""Multi-process ROS 2 integration tests: the plant, controller and reference nodes (and
``bringup``) as separate processes over real DDS, observed by a test node.

Each test has its own ROS domain (claimed: see DOMAINS) and rclpy context, localhost discovery
only, and stops every process it started (SIGINT, SIGKILL after 5 s; logs in the test's
tmp_path/logs). Nothing waits on a fixed sleep: the test node spins until a condition on the
received messages holds or a deadline passes, then fails saying what it saw. Timing assertions
are tolerant (a loaded 2-core machine delays and drops real-time periods); physics ones strict.
Environment: DEVA_TEST_RT_RATE_HZ (real-time loop rate, default 250), DEVA_TEST_DOMAIN_BASE
(first domain tried), DEVA_TEST_EXECUTOR=single (the test node on rclpy's
SingleThreadedExecutor instead of the cheaper EventsExecutor).
"""

from __future__ import annotations

import bisect
import contextlib
import fcntl
import itertools
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.cli.bringup import node_params  # noqa: E402
from deva_ros.contract import RclpyKit  # noqa: E402
from deva_ros.nodes.common import to_qos  # noqa: E402
from deva_ros.params import read_yaml  # noqa: E402
from deva_ros.scenarios import ClosedLoopScenario, load_scenario, scenario_path  # noqa: E402
from deva_ros.sim.closed_loop import run_closed_loop  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

REPO = Path(__file__).resolve().parent.parent
NS = c.NAMESPACE
KIT = RclpyKit()
STOP_GRACE = 5.0  # s a process gets after SIGINT before SIGKILL
# One ROS domain per test, from DOMAINS. A domain is claimed with a lock file (other runs of
# this file at the same time skip it) and only if no ROS node is found in it (other test
# suites, leftover processes): cross-talk would make nodes of two tests drive each other.
DOMAINS = range(100, 231)
_START = int(os.environ.get("DEVA_TEST_DOMAIN_BASE", 100 + 16 * (os.getpid() % 8)))
_CANDIDATES = itertools.cycle([*range(_START, DOMAINS.stop), *range(DOMAINS.start, _START)])
LOCK_DIR = Path(os.environ.get("TMPDIR", "/tmp"))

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
        logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(
            os.environ,
            ROS_DOMAIN_ID=str(domain),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            PYTHONUNBUFFERED="1",
        )
        self.procs: dict[str, subprocess.Popen] = {}
        self.watched: set[str] = set()  # processes that must stay alive
        self._files: list[Any] = []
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

    # processes

    def start(self, name: str, cmd: Sequence[str], *, watch: bool = True) -> subprocess.Popen:
        """Start ``cmd`` in its own process group, stdout/stderr to logs/NAME.out/.err."""
        out = (self.logs / f"{name}.out").open("w", encoding="utf-8")
        err = (self.logs / f"{name}.err").open("w", encoding="utf-8")
        self._files += [out, err]
        proc = subprocess.Popen(
            list(cmd),
            cwd=REPO,
            env=self.env,
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.procs[name] = proc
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
        cmd = [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", "--ros-args"]
        if params_file is not None:
            cmd += ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            cmd += ["-p", f"{key}:={ros_value(value)}"]
        return self.start(name or kind, cmd)

    def log_tail(self, name: str, lines: int = 8) -> str:
        text = ""
        for ext in ("err", "out"):
            path = self.logs / f"{name}.{ext}"
            if path.exists():
                kept = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
                text += f"\n  [{name}.{ext}] " + "\n  ".join(kept[-lines:])
        return text

    def check_alive(self) -> None:
        for name in sorted(self.watched):
            proc = self.procs[name]
            if proc.poll() is not None:
                self.watched.discard(name)
                pytest.fail(f"{name} exited with status {proc.returncode}{self.log_tail(name)}")

    def stop(self, names: Iterable[str] | None = None) -> dict[str, int]:
        """SIGINT to each process group, SIGKILL after STOP_GRACE s; their exit statuses."""
        chosen = [n for n in (self.procs if names is None else names) if n in self.procs]
        for name in chosen:
            self.watched.discard(name)
            proc = self.procs[name]
            if proc.poll() is None:
                _signal_group(proc, signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE
        codes = {}
        for name in chosen:
            proc = self.procs[name]
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(timeout=10)
            _signal_group(proc, signal.SIGKILL)  # leftovers of the group (bringup's nodes)
            codes[name] = proc.returncode
        return codes

    def close(self) -> None:
        try:
            self.stop()
        finally:
            for f in self._files:
                f.close()
            self.executor.shutdown()
            self.node.destroy_node()
            self.ctx.try_shutdown()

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

    def wait_matched(self, publisher: Any, what: str, timeout: float = 30.0) -> None:
        self.spin_until(lambda: publisher.get_subscription_count() > 0, timeout, what)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        client = self.node.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, timeout, f"service {name}")
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f"the answer of {name}")
        return future.result()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _domain_in_use(number: int, listen: float = 0.6) -> list[str]:
    """Names of the ROS nodes found in a domain within ``listen`` s (localhost)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=number, signal_handler_options=SignalHandlerOptions.NO)
    try:
        probe = Node("domain_probe", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(probe)
        end = time.monotonic() + listen
        names: list[str] = []
        while time.monotonic() < end and not names:
            executor.spin_once(timeout_sec=0.05)
            names = [n for n in probe.get_node_names() if n != "domain_probe"]
        executor.shutdown()
        probe.destroy_node()
        return names
    finally:
        ctx.try_shutdown()


@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterable[int]:
    """A ROS domain of this test alone, also set in this process's environment (before
    rclpy.init)."""
    busy = []
    for _ in range(len(DOMAINS)):
        number = next(_CANDIDATES)
        lock = (LOCK_DIR / f"deva_ros_test_domain_{number}.lock").open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        found = _domain_in_use(number)
        if not found:
            break
        busy.append(f"{number}: {', '.join(found[:3])}")
        lock.close()
    else:
        pytest.fail(f"no free ROS domain in {DOMAINS}; in use: {'; '.join(busy)}")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(number))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        yield number
    finally:
        lock.close()  # releases the lock


@pytest.fixture
def ros(domain: int, tmp_path: Path) -> Iterable[Ros]:
    harness = Ros(domain, tmp_path / "logs")
    try:
        yield harness
    finally:
        harness.close()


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


# --- 1. lockstep exactness ------------------------------------------------------------------

LOCKSTEP_OVERRIDES: dict[str, Any] = {
    "duration": 2.5,  # ~20 s of lockstep at ~120-230 periods/s
    "external_force.step_times": [0.5, 1.2, 1.9, 45.0],  # fig8's F_int steps, early
}


def _set_args(overrides: Mapping[str, Any]) -> list[str]:
    out = []
    for key, value in overrides.items():
        text = "[" + ",".join(repr(v) for v in value) + "]" if isinstance(value, list) else value
        out += ["--set", f"{key}={text}"]
    return out


def test_bringup_lockstep_bag_equals_offline(ros: Ros, tmp_path: Path) -> None:
    """``bringup --mode lockstep``: the bag's plant_state delta equals run_closed_loop."""
    scenario = load_scenario("fig8", LOCKSTEP_OVERRIDES)
    assert isinstance(scenario, ClosedLoopScenario)
    out = tmp_path / "out"
    ps = plant_state(ros)
    forces = ros.messages(WrenchStamped, "external_force", to_qos(c.COMMAND_QOS, reliable=True))
    cmd = [sys.executable, "-m", "deva_ros.cli.bringup", "--scenario", "fig8",
           "--mode", "lockstep", "--out", str(out), *_set_args(LOCKSTEP_OVERRIDES)]  # fmt: skip
    proc = ros.start("bringup", cmd, watch=False)
    end = scenario.duration

    def wrong_forces() -> str:
        bad = [
            (c.stamp_seconds(m), c.axial_force(m))
            for m in forces
            if c.axial_force(m) != scenario.external_force.sample(c.stamp_seconds(m))[0]
        ]
        if not bad:
            return f"{len(forces)} external_force messages as in the scenario"
        return (
            f"{len(bad)} of {len(forces)} external_force messages differ from the scenario, "
            f"first at t = {bad[0][0]:.3f} s: {bad[0][1]:g} N instead of "
            f"{scenario.external_force.sample(bad[0][0])[0]:g} N"
        )

    ros.spin_until(
        lambda: proc.poll() is not None or (ps.t and ps.t[-1] > end + 1.0),
        60.0,
        "bringup to finish",
        lambda: (
            f"plant_state up to t = {ps.t[-1] if ps.t else math.nan:.3f} s; "
            f"{wrong_forces()}{ros.log_tail('bringup')}"
        ),
    )
    if proc.poll() is None:
        pytest.fail(
            f"bringup did not stop the nodes at the scenario's end ({end:g} s): plant_state "
            f"reached t = {ps.t[-1]:.3f} s, bringup still running; {wrong_forces()}"
        )
    assert proc.returncode == 0, f"bringup exited {proc.returncode}{ros.log_tail('bringup')}"
    from deva_ros.bag.reader import read_topics

    topics = read_topics(out / "fig8_bag")
    state = topics["plant_state"]
    text = compare_to_offline(scenario, state["t"], state["plant_delta"], source="in the bag")
    for made in ("fig8.csv", "fig8.png"):
        assert (out / made).is_file(), f"bringup wrote no {made}"
    print(f"bringup lockstep: {text}; {wrong_forces()}")


def test_lockstep_nodes_equal_offline(ros: Ros, tmp_path: Path) -> None:
    """Plant, controller and reference in lockstep (the parameter files bringup writes): the
    plant's delta equals the offline closed loop at every control period to 1e-9 m."""
    scenario = load_scenario("fig8", LOCKSTEP_OVERRIDES)
    assert isinstance(scenario, ClosedLoopScenario)
    path = write_scenario(tmp_path / "fig8_short.yaml", LOCKSTEP_OVERRIDES)
    assert load_scenario(str(path)) == scenario
    files = {}
    for name, text in node_params(scenario, "lockstep").items():
        files[name] = tmp_path / f"{name}.yaml"
        files[name].write_text(text, encoding="utf-8")
    ps = plant_state(ros)
    # the plant first: it waits for the controller and the force player, and its first
    # (volatile) plant_state must not go out before this test's subscription is matched
    ros.start_node("plant", {"lockstep_subscribers": 1}, params_file=files["plant"])
    ros.spin_until(lambda: ps.sub.get_publisher_count() > 0, 30.0, "the plant's plant_state")
    ros.start_node("controller", params_file=files["controller"])
    ros.start_node("reference", {"scenario": str(path)}, params_file=files["reference"])
    last = (scenario.duration / scenario.controller.period - 1) * scenario.controller.period
    started = time.monotonic()
    ros.spin_until(
        lambda: ps.t and ps.t[-1] >= last - 1e-9,
        55.0,
        f"lockstep plant_state to reach t = {last:g} s",
        lambda: (
            f"plant_state up to t = {ps.t[-1] if ps.t else math.nan:.3f} s "
            f"({len(ps)} periods){ros.log_tail('plant', 3)}"
        ),
    )
    wall = time.monotonic() - started
    t, rows = ps.since(-1.0)
    assert np.all(np.diff(t) > 0), "lockstep plant_state stamps must increase"
    text = compare_to_offline(scenario, t, rows[:, PLANT_IDX["delta"]])
    print(f"lockstep nodes: {text}; {len(t) / wall:.0f} periods/s wall")


# --- 2. real-time fig8 ----------------------------------------------------------------------


def test_realtime_fig8_steady_error(ros: Ros, tmp_path: Path) -> None:
    """Real time, fig8 with early F_int steps: e = delta - delta_d settles at F_int / S_d."""
    steps = {"external_force.step_times": [1.0, 6.0, 45.0, 50.0]}
    values = {"external_force.step_values": [0.1, -0.05, 0.1, -0.1]}
    path = write_scenario(tmp_path / "fig8_rt.yaml", {**steps, **values})
    scenario = load_scenario(str(path))
    assert isinstance(scenario, ClosedLoopScenario)
    S_d = scenario.S_d.offset
    ps = plant_state(ros)
    cs = controller_state(ros)
    refs = ros.messages(JointTrajectory, "reference", to_qos(c.SETPOINT_QOS))
    imps = ros.messages(Float64MultiArray, "impedance", to_qos(c.SETPOINT_QOS))
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(
        lambda: len(ps) and min(ps.last("V1"), ps.last("V2")) > 1000.0,
        40.0,
        "the controller to drive the supplies (> 1 kV)",
    )
    ros.start_node("reference", {"scenario": str(path)})
    ros.spin_until(lambda: refs, 30.0, "the reference node's first reference")

    def delta_d() -> float:
        return float(refs[-1].points[0].positions[0])

    found = []
    for force in (scenario.external_force.sample(3.0)[0], scenario.external_force.sample(8.0)[0]):
        ros.spin_until(
            lambda f=force: ps.t and abs(ps.last("F_int") - f) < 1e-12,
            20.0,
            f"F_int = {force:g} N from the reference node",
            lambda: f"F_int = {ps.last('F_int'):g} N",
        )
        e = wait_settled(ros, ps, force, S_d, 4.5, delta_d=delta_d(), rtol=0.02)
        assert list(imps[-1].data) == [S_d, scenario.b.offset]
        found.append(f"F {force:+g} N: e {e * 1e3:.4f} mm (F/S_d {force / S_d * 1e3:.4f})")
    # the controller's own report: its e is the plant's (ideal sensors), with S_d of the scenario
    t, rows = ps.window(2.0)
    by_stamp = dict(zip(t, rows[:, PLANT_IDX["delta"]], strict=True))
    t_c, report = cs.window(2.0)
    pairs = [
        (report[i, CONTROLLER_IDX["e"]], by_stamp[tc] - delta_d())
        for i, tc in enumerate(t_c)
        if tc in by_stamp
    ]
    assert len(pairs) > 50, f"only {len(pairs)} controller_state stamps match plant_state"
    worst = max(abs(a - b) for a, b in pairs)
    assert worst < 1e-12, f"controller e differs from the plant's delta - delta_d by {worst:g} m"
    assert np.all(report[:, CONTROLLER_IDX["S_d"]] == S_d)
    print(
        f"realtime fig8: {'; '.join(found)}; plant_state {len(t) / (t[-1] - t[0]):.0f} Hz; "
        f"controller e = plant e on {len(pairs)} stamps"
    )


# --- 3. bad parameter files -----------------------------------------------------------------

BAD_FILES = {
    "plant-mass": ("plant", "/**/plant:\n  ros__parameters:\n    mass: -1.0\n", "mass"),
    "controller-films.c2": (
        "controller",
        "/**/controller:\n  ros__parameters:\n    films:\n      c2: 0.5\n",
        "c2",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_parameter_file_exits_2(domain: int, tmp_path: Path, case: str) -> None:
    """A node with a bad parameter file exits promptly, status 2, one stderr line naming the
    key, no traceback."""
    kind, text, key = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", f"deva_ros.nodes.{kind}_node", "--ros-args",
           "--params-file", str(path)]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.run(
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=60, check=False
    )
    elapsed = time.monotonic() - start
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert proc.returncode == 2, f"status {proc.returncode}, stderr:\n{proc.stderr}"
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{proc.stderr}"
    assert lines[0].startswith(f"{kind}: error:"), lines[0]
    assert key in lines[0], f"the line does not name {key!r}: {lines[0]}"
    assert elapsed < 30.0, f"took {elapsed:.1f} s to exit"
    print(f"{case}: exit 2 after {elapsed:.1f} s: {lines[0]}")


# --- 4. runtime S_d ------------------------------------------------------------------------


def _set_param(ros: Ros, node: str, param: Parameter) -> Any:
    request = SetParameters.Request(parameters=[param.to_parameter_msg()])
    return ros.call(SetParameters, f"{NS}/{node}/set_parameters", request).results[0]


def _get_param(ros: Ros, node: str, name: str) -> Any:
    response = ros.call(
        GetParameters, f"{NS}/{node}/get_parameters", GetParameters.Request(names=[name])
    )
    return parameter_value_to_python(response.values[0])


def test_runtime_S_d_update(ros: Ros) -> None:
    """S_d 50 -> 80 N/m at run time: accepted, e goes from F/50 to F/80; S_d = -5 refused
    with a reason, S_d stays 80 (parameter and physics)."""
    force = [0.0]
    ps = plant_state(ros)
    pub = force_publisher(ros, force)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", {**RT_CONTROLLER, "S_d": 50.0})
    ros.wait_matched(pub, "the plant's external_force subscription")
    wait_settled(ros, ps, 0.0, 50.0, 30.0, atol=2e-6)  # the loop runs, at rest
    force[0] = 0.1
    e50 = wait_settled(ros, ps, 0.1, 50.0, 10.0)

    result = _set_param(ros, "controller", Parameter("S_d", Parameter.Type.DOUBLE, 80.0))
    assert result.successful, f"S_d = 80 refused: {result.reason}"
    assert _get_param(ros, "controller", "S_d") == 80.0
    e80 = wait_settled(ros, ps, 0.1, 80.0, 10.0)

    bad = _set_param(ros, "controller", Parameter("S_d", Parameter.Type.DOUBLE, -5.0))
    assert not bad.successful, "S_d = -5 was accepted"
    assert bad.reason.strip(), "S_d = -5 refused without a reason"
    assert _get_param(ros, "controller", "S_d") == 80.0
    refused_at = ps.t[-1]
    ros.spin_until(lambda: ps.t[-1] > refused_at + 0.5, 10.0, "plant_state after the refusal")
    e_after = wait_settled(ros, ps, 0.1, 80.0, 5.0)
    print(
        f"runtime S_d: e {e50 * 1e3:.4f} mm at 50 N/m (target 2), {e80 * 1e3:.4f} mm at 80 "
        f"(target 1.25), {e_after * 1e3:.4f} after the refused -5 ({bad.reason!r})"
    )


# --- 5. invalid voltage commands -----------------------------------------------------------


def test_invalid_voltage_commands(ros: Ros) -> None:
    """NaN, inf, negative, too short / long commands: the plant stays finite, within
    [0, v_max], keeps running, and /diagnostics counts the rejections."""
    v_max = 10000.0
    ps = plant_state(ros)
    diags = ros.messages(DiagnosticArray, "/diagnostics", 10)
    pub = ros.node.create_publisher(Float64MultiArray, "voltage_command", to_qos(c.COMMAND_QOS))
    ros.start_node("plant")
    ros.wait_matched(pub, "the plant's voltage_command subscription")
    ros.spin_until(lambda: len(ps) > 200, 30.0, "plant_state")
    bad = [[math.nan, 100.0], [-1.0, 100.0], [100.0], [math.inf, 0.0], [1.0, 2.0, 3.0], []]
    sent_at = ps.t[-1]
    pub.publish(c.float_array(KIT, [2.0 * v_max, 2.0 * v_max]))  # valid: clamped to v_max
    for values in bad:
        pub.publish(c.float_array(KIT, values))

    def commands_status() -> DiagnosticStatus | None:
        for array in reversed(diags):
            for status in array.status:
                if status.name.endswith("plant: commands"):
                    return status
        return None

    def counts(status: DiagnosticStatus | None) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values} if status else {}

    ros.spin_until(
        lambda: int(counts(commands_status()).get("rejected", 0)) >= len(bad),
        15.0,
        f"/diagnostics to report {len(bad)} rejected commands",
        lambda: f"last commands status: {counts(commands_status())}",
    )
    ros.spin_until(lambda: ps.t[-1] > sent_at + 1.0, 15.0, "plant_state 1 s after injection")
    status = commands_status()
    assert status is not None
    assert status.level == DiagnosticStatus.WARN, status
    assert "voltage_command" in status.message, status.message
    assert int(counts(status)["rejected"]) == len(bad), counts(status)
    assert int(counts(status)["commands"]) == 1, counts(status)
    t, rows = ps.since(-math.inf)
    assert np.all(np.isfinite(rows)), "non-finite plant_state"
    volts = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    assert volts.min() >= 0.0 and volts.max() <= v_max, (volts.min(), volts.max())
    after = t > sent_at
    assert volts[after].max() >= 0.95 * v_max, "the valid (clamped) command was not applied"
    assert np.all(np.diff(t) > 0)
    print(
        f"invalid commands: {counts(status)}, '{status.message}'; V in "
        f"[{volts.min():g}, {volts.max():g}] V over {len(t)} plant_state"
    )


# --- 6. watchdog ---------------------------------------------------------------------------


def test_controller_killed_supplies_ramp_down(ros: Ros) -> None:
    """SIGKILL of the controller: the plant's watchdog ramps V1, V2 to 0 V within
    watchdog_timeout + V / ramp_rate (+ margin), at the ramp rate."""
    timeout, ramp = 0.05, 5.0e4
    ps = plant_state(ros)
    ros.start_node(
        "plant",
        {**RT_PLANT, "supply.watchdog_timeout": timeout, "supply.watchdog_ramp_rate": ramp},
    )
    ros.start_node("controller", RT_CONTROLLER)
    ros.spin_until(
        lambda: len(ps) and min(ps.last("V1"), ps.last("V2")) > 1000.0,
        40.0,
        "the controller to drive the supplies (> 1 kV)",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V",
    )

    def steady_volts() -> bool:  # both supplies up for 0.2 s (no stale-measurement 0 V)
        t, rows = ps.window(0.2)
        v = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
        return t[-1] - t[0] > 0.15 and v.min() > 1000.0

    ros.spin_until(steady_volts, 20.0, "V1, V2 > 1 kV for 0.2 s")
    ros.watched.discard("controller")
    ros.procs["controller"].kill()
    killed_wall, killed_stamp = time.monotonic(), ps.t[-1]
    n = len(ps)
    ros.spin_until(
        lambda: len(ps) > n and ps.last("V1") == 0.0 and ps.last("V2") == 0.0,
        10.0,
        "V1 = V2 = 0 V after the controller was killed",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V",
    )
    i_zero = len(ps) - 1
    wall = ps.wall[i_zero] - killed_wall
    t, rows = ps.since(killed_stamp)  # from the last sample before the kill on
    v = rows[:, [PLANT_IDX["V1"], PLANT_IDX["V2"]]]
    v0 = float(v[0].max())
    bound = timeout + v0 / ramp
    model = ps.t[i_zero] - killed_stamp
    assert model <= bound + 0.3, f"0 V {model:.3f} s (plant time) after the kill, > {bound:.3f}"
    assert wall <= bound + 1.5, f"0 V {wall:.3f} s (wall) after the kill, bound {bound:.3f} s"
    slopes = []
    for j in range(2):
        col = v[:, j]
        mid = (col < 0.8 * col[0]) & (col > 0.2 * col[0])
        trace = ", ".join(
            f"{(tt - killed_stamp) * 1e3:.1f} ms {vv:.0f} V" for tt, vv in zip(t, col, strict=True)
        )
        assert mid.sum() >= 3, f"too few samples on the ramp of V{j + 1}: {trace}"
        slopes.append(-np.polyfit(t[mid], col[mid], 1)[0])
        assert slopes[-1] == pytest.approx(ramp, rel=0.02), (
            f"V{j + 1} ramps at {slopes[-1]:g} V/s, not {ramp:g}: {trace}"
        )
    print(
        f"watchdog: V0 {v0:.0f} V, 0 V after {model * 1e3:.0f} ms plant time / "
        f"{wall * 1e3:.0f} ms wall (bound {bound * 1e3:.0f} ms); ramps "
        f"{slopes[0]:.0f}, {slopes[1]:.0f} V/s"
    )


# --- 7. external force --------------------------------------------------------------------


def test_external_force_moves_output(ros: Ros) -> None:
    """external_force F from a test node: load_cell force.z = F and delta moves by F / S_d."""
    S_d = 50.0
    force = [0.0]
    ps = plant_state(ros)
    loads = ros.messages(WrenchStamped, "load_cell", to_qos(c.SENSOR_QOS))
    pub = force_publisher(ros, force)
    ros.start_node("plant", RT_PLANT)
    ros.start_node("controller", {**RT_CONTROLLER, "S_d": S_d})
    ros.wait_matched(pub, "the plant's external_force subscription")
    delta0 = wait_settled(ros, ps, 0.0, S_d, 30.0, atol=2e-6)  # at rest, F = 0
    found = []
    for f in (0.1, -0.06):
        force[0] = f
        ros.spin_until(
            lambda f=f: loads and c.axial_force(loads[-1]) == f,
            10.0,
            f"load_cell force.z = {f:g} N",
            lambda: f"load_cell {c.axial_force(loads[-1]) if loads else math.nan:g} N",
        )
        e = wait_settled(ros, ps, f, S_d, 10.0, delta_d=delta0, rtol=0.02)
        found.append(f"F {f:+g} N: moved {e * 1e3:.4f} mm (F/S_d {f / S_d * 1e3:.4f})")
    print(f"external force: {'; '.join(found)}")


# --- the controller at a slow measurement rate ---------------------------------------------


def test_controller_survives_slow_measurements(ros: Ros) -> None:
    """A plant measuring at 50 Hz (sensor_rate_hz is valid from 1 Hz) for a 1 kHz
    controller: the controller keeps running (it may restart its estimate or command 0 V)."""
    ps = plant_state(ros)
    ros.start_node("plant", {"sensor_rate_hz": 50.0, "environment.external_force": 0.1})
    ros.start_node("controller")
    ros.spin_until(lambda: len(ps) > 10, 30.0, "plant_state")
    start = ps.t[-1]
    ros.spin_until(
        lambda: ps.t[-1] > start + 5.0,
        30.0,
        "5 s of the closed loop at 50 Hz measurements",
        lambda: f"V1 {ps.last('V1'):g} V, V2 {ps.last('V2'):g} V, delta {ps.last('delta'):g}",
    )
    ros.check_alive()
    _, rows = ps.since(start)
    assert np.all(np.isfinite(rows)), "non-finite plant_state"
    faults = int(rows[:, PLANT_IDX["fault"]].sum())
    print(
        f"50 Hz measurements: controller alive; |delta| <= "
        f"{np.abs(rows[:, PLANT_IDX['delta']]).max() * 1e3:.3f} mm, {faults} samples tripped"
    )
