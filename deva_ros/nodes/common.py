"""What every deva_ros node shares: QoS, parameters from the specs, diagnostics, main()."""

from __future__ import annotations

import contextlib
import functools
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from deva_ros.contract import QosSpec
from deva_ros.errors import ConfigError
from deva_ros.nodes.teardown import Teardown
from deva_ros.params import Spec, iter_specs, with_overrides

T = TypeVar("T")
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
# parameter ``executor``: events (rclpy.experimental.EventsExecutor, ~1/3 of the CPU per
# message, see bench/RESULTS.md) or single (rclpy's SingleThreadedExecutor)
EXECUTORS: dict[str, Callable[[], Executor]] = {
    "events": EventsExecutor,
    "single": SingleThreadedExecutor,
}


def to_qos(spec: QosSpec, *, reliable: bool | None = None, depth: int | None = None) -> QoSProfile:
    """rclpy QoS of a contract profile; ``reliable`` overrides the reliability (lockstep),
    ``depth`` the history depth (a reader's own: the contract's is the publishers')."""
    is_reliable = spec.reliable if reliable is None else reliable
    depth = spec.depth if depth is None else depth
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, 1000) if reliable else depth,  # lockstep: room to catch up
        reliability=ReliabilityPolicy.RELIABLE if is_reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if spec.transient_local
        else DurabilityPolicy.VOLATILE,
    )


def _descriptor(key: str, spec: Spec, read_only: bool) -> ParameterDescriptor:
    unit = f" [{spec.unit}]" if spec.unit and spec.unit != "1" else ""
    desc = ParameterDescriptor(name=key, description=spec.description + unit, read_only=read_only)
    if spec.choices:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None or spec.high is not None:
        if spec.low_open:
            desc.additional_constraints = f"> {spec.low:g}"
        low = -math.inf if spec.low is None else spec.low
        high = math.inf if spec.high is None else spec.high
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return desc


class Parameters:
    """A node's parameters, declared from a parameter set's specs and validated like files.

    ``mutable(key)`` tells which keys may change at run time; the others are read-only.
    ``on_change(new_set)`` is called with the new, validated set after an accepted change.
    """

    def __init__(
        self,
        node: Node,
        defaults: T,
        *,
        mutable: Callable[[str], bool] = lambda key: False,
        on_change: Callable[[Any], None] | None = None,
    ) -> None:
        self.node = node
        self._on_change = on_change
        self.specs = {key: spec for key, _, spec in iter_specs(defaults)}
        values: dict[str, Any] = {}
        for key, default, spec in iter_specs(defaults):
            descriptor = _descriptor(key, spec, read_only=not mutable(key))
            if isinstance(default, int) and not isinstance(default, bool):
                descriptor.floating_point_range = []
                low = -(2**31) if spec.low is None else int(spec.low)
                high = 2**31 - 1 if spec.high is None else int(spec.high)
                descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
            try:
                values[key] = node.declare_parameter(key, default, descriptor).value
            except (InvalidParameterValueException, InvalidParameterTypeException) as err:
                raise ConfigError(f"parameter {key}: {_first_line(err)}") from err
            except ParameterUninitializedException as err:
                raise ConfigError(f"parameter {key}: no value") from err
        self.current: Any = with_overrides(defaults, values)
        node.add_on_set_parameters_callback(self._validate)

    def _validate(self, changes: list[Parameter]) -> SetParametersResult:
        updates = {}
        for p in changes:
            if p.name not in self.specs:
                continue  # e.g. use_sim_time: handled by rclpy
            updates[p.name] = p.value
        if not updates:
            return SetParametersResult(successful=True)
        try:
            candidate = with_overrides(self.current, updates)
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.current = candidate
        if self._on_change is not None:
            self._on_change(candidate)
        return SetParametersResult(successful=True)


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


def diagnostic(
    name: str, level: bytes, message: str, values: dict[str, object], hardware_id: str
) -> DiagnosticStatus:
    """One DiagnosticStatus with its key-value pairs."""
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )


def traffic_status(
    node: Node,
    published: Mapping[str, int],
    intakes: Mapping[str, Any],
    *,
    extra: Mapping[str, object] | None = None,
    problems: Sequence[str] = (),
    final: bool = False,
) -> DiagnosticStatus:
    """A node's 'NODE: traffic' status (kind traffic, msg_docs): ``published TOPIC`` per
    output, ``TOPIC received/lost/late/refused`` per input (intake.TopicIntake), ``extra``
    values; WARN with the ``problems`` and the inputs lost. ``final``: sent at exit, the
    node's last counts (``final: true``)."""
    lost = {t: x.gaps.lost for t, x in intakes.items() if x.gaps.lost}
    said = [*problems, *([f"inputs lost {lost}"] if lost else [])]
    values: dict[str, object] = {"kind": "traffic", **(extra or {})}
    values |= {f"published {topic}": n for topic, n in published.items()}
    for topic, intake in intakes.items():
        values |= {f"{topic} {k}": v for k, v in intake.values().items()}
    if final:
        values["final"] = "true"
    return diagnostic(f"{node.get_fully_qualified_name()}: traffic", WARN if said else OK,
                      "; ".join(said) or "ok", values, node.get_namespace())  # fmt: skip


EXIT_ACK_WAIT = 5.0  # s the outputs' readers get at exit to acknowledge what they still miss
DIAG_ACK_WAIT = 1.0  # s for the last /diagnostics


def report_at_exit(outputs: Sequence[Any], diagnostics: Any, publish: Callable[[], None]) -> None:
    """At exit: wait (bounded) until the readers of the reliable ``outputs`` have what was
    sent, then ``publish()`` the last /diagnostics (the final counts) and wait for it."""
    for pub in outputs:
        wait_acked(pub, EXIT_ACK_WAIT)
    publish()
    wait_acked(diagnostics, DIAG_ACK_WAIT)


def diagnostic_array(node: Node, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    """A stamped DiagnosticArray."""
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Any:
    """A timer on the steady clock: it runs before (and whatever) sim time does, e.g. the
    start gate of a lockstep node, which waits for the /clock that only starts after it."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def wait_acked(publisher: Any, seconds: float) -> None:
    """Wait up to ``seconds`` for every reader to acknowledge what ``publisher`` sent."""
    publisher.wait_for_all_acked(Duration(seconds=seconds))


class StartGate:
    """Holds a node's first message until its publishers have their readers matched: DDS
    matching took up to 2 s under load here, and what a volatile publisher sends before it is
    lost. ``needs`` pairs each publisher with the readers it waits for; ``extra`` is any other
    condition. The wait is logged every 5 s and its length kept (``waited``: a late start)."""

    def __init__(
        self,
        node: Node,
        needs: Sequence[tuple[Any, int]],
        extra: Callable[[], bool] | None = None,
    ) -> None:
        self._node = node
        self._needs = list(needs)
        self._extra = extra
        self._since = self._told = time.monotonic()
        self.waited: float | None = None  # s from construction to open (None: closed)

    def open(self) -> bool:
        """True once every publisher has its readers (and ``extra()`` holds)."""
        if self.waited is not None:
            return True
        counts = [(pub, pub.get_subscription_count(), n) for pub, n in self._needs]
        now = time.monotonic()
        if all(have >= n for _, have, n in counts) and (self._extra is None or self._extra()):
            self.waited = now - self._since
            self._node.get_logger().info(f"start gate open after {self.waited:.2f} s")
            return True
        if now - self._told >= 5.0:
            self._told = now
            short = ", ".join(f"{pub.topic_name} {have} of {n}" for pub, have, n in counts)
            self._node.get_logger().warning(f"start gate: waiting for readers ({short})")
        return False


_stop = {"requested": False}


def _request_stop(signum: int, frame: object) -> None:
    """SIGINT / SIGTERM: stop spinning at the next wake-up (<= 0.1 s) instead of raising
    inside whatever callback runs (a KeyboardInterrupt there kills EventsExecutor's spin and
    skips the clean-up: a recorder would leave its bag without a summary). A second signal
    raises KeyboardInterrupt."""
    if _stop["requested"]:
        raise KeyboardInterrupt
    _stop["requested"] = True


def request_stop() -> None:
    """Stop spinning at the next wake-up, as a SIGINT does (a node that is done: stop_after)."""
    _stop["requested"] = True


def running() -> bool:
    """Neither a stop signal nor an rclpy shutdown yet."""
    return rclpy.ok() and not _stop["requested"]


def spin(spinner: Executor, node: Node) -> None:
    """Spin until shutdown. A node with ``paced = (period [s], callback)`` has ``callback`` run
    at absolute deadlines t0 + k period (missed ones are skipped, never bunched), the executor
    spun in between; not spin(): rclpy 7.1's EventsExecutor.spin() never runs timers."""
    paced: tuple[float, Callable[[], None]] | None = getattr(node, "paced", None)
    if paced is None:
        while running():
            spin_once(spinner, 0.1)
        return
    period, callback = paced
    due = time.monotonic() + period
    while running():
        wait = due - time.monotonic()
        if wait > 0.0:
            spin_once(spinner, min(wait, 0.1))
            continue
        callback()
        due += period
        behind = time.monotonic() - due
        if behind >= 0.0:  # late by a period or more: resume the grid at the next deadline
            due += (math.floor(behind / period) + 1) * period


def spin_once(spinner: Executor, timeout: float) -> None:
    """``spinner.spin_once(timeout)``, quiet when a signal's shutdown cuts it short."""
    try:
        spinner.spin_once(timeout_sec=timeout)
    except RuntimeError:  # EventsExecutor, cut short by a signal's shutdown
        if rclpy.ok():
            raise


def set_realtime_priority(priority: int) -> str:
    """Put this thread (the executor's: the node's loop) under SCHED_FIFO ``priority`` and the
    process's other threads (DDS's receive and event threads) one below, so that the loop
    preempts its own middleware: a flood of huge messages being reassembled by a receive
    thread cannot hold the loop off a core. 0 leaves the scheduling alone. What was done, or
    why not (no privilege: a warning)."""
    if priority <= 0:
        return ""
    me = threading.get_native_id()
    try:
        for task in Path("/proc/self/task").iterdir():
            tid = int(task.name)
            level = priority if tid == me else max(priority - 1, 1)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(level))
    except (PermissionError, OSError, AttributeError) as err:
        return f"realtime_priority {priority}: not granted ({err}); normal scheduling"
    return f"SCHED_FIFO priority {priority} (its middleware threads {max(priority - 1, 1)})"


def _realtime(node: Node) -> bool:
    """Whether the node runs against the wall clock and has a ``realtime_priority``."""
    if not node.has_parameter("realtime_priority"):
        return False
    return not node.has_parameter("time_mode") or (
        node.get_parameter("time_mode").value == "realtime"
    )


def _executor_of(node: Node, default: Callable[[], Executor]) -> Executor:
    """The executor named by the node's ``executor`` parameter, else ``default()``."""
    if node.has_parameter("executor"):
        return EXECUTORS[node.get_parameter("executor").value]()
    return default()


def run_node(
    make_node: Callable[[], Node],
    prog: str,
    args: Sequence[str] | None = None,
    *,
    executor: Callable[[], Executor] = SingleThreadedExecutor,
    on_exit: Callable[[], None] | None = None,
) -> int:
    """Jazzy-style main: init, spin until Ctrl-C / SIGTERM, clean up (``on_exit``, by default
    the node's ``finish()`` if it has one, whose summary line goes to stderr, first, with the
    node still alive). A bad parameter is one clear line on stderr and exit status 2.
    The executor is the node's ``executor`` parameter if it has one, else ``executor()``; a
    real-time node with a ``realtime_priority`` gets SCHED_FIFO (see set_realtime_priority).
    Every clean-up step runs under a time limit (deva_ros.nodes.teardown): a DDS destruction
    that deadlocks ends the process instead of hanging it."""
    argv = list(sys.argv if args is None else args)
    if "-h" in argv[1:] or "--help" in argv[1:]:
        print(f"usage: {prog} [--ros-args ...]\n\n{make_node.__doc__ or ''}".rstrip())
        return 0
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _request_stop)
    node = None
    spinner = None
    status = 1  # an unexpected exception propagates; its teardown still ends
    try:
        node = make_node()
        spinner = _executor_of(node, executor)
        spinner.add_node(node)
        if _realtime(node):
            done = set_realtime_priority(node.get_parameter("realtime_priority").value)
            if done:
                log = node.get_logger()
                (log.warning if "not granted" in done else log.info)(done)
        spin(spinner, node)
        status = 0
    except ConfigError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 0
    except RCLError:
        if rclpy.ok():  # a real failure, not a callback cut short by the shutdown
            raise
        status = 0
    finally:
        if on_exit is None and node is not None and hasattr(node, "finish"):
            on_exit = functools.partial(_finish, prog, node)
        shutdown(prog, status, node=node, spinner=spinner, on_exit=on_exit)
    return status


def _finish(prog: str, node: Any) -> None:
    """A node's ``finish()`` (its last reports, outputs closed) and its summary on stderr."""
    summary = node.finish()
    if summary:
        print(f"{prog}: {summary}", file=sys.stderr, flush=True)


OUTPUTS_LIMIT = 40.0  # s for on_exit (a recorder's last messages and the bag's close)


def shutdown(
    prog: str,
    status: int,
    *,
    node: Node | None,
    spinner: Executor | None,
    on_exit: Callable[[], None] | None = None,
    context: Any = None,
) -> None:
    """The bounded clean-up of a ROS process: ``on_exit`` (outputs: close the bag), then the
    executor, the node and the context, each step under a time limit; a step that hangs ends
    the process with ``status`` (deva_ros.nodes.teardown)."""
    teardown = Teardown(prog, status=status)
    with contextlib.suppress(ValueError):  # (not the main thread: nothing to ignore)
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C would cut a step
            signal.signal(sig, signal.SIG_IGN)  # short (the bag's close): the steps are bounded
    try:
        if on_exit is not None:
            teardown.step("close outputs", on_exit, OUTPUTS_LIMIT)
    finally:
        if spinner is not None:
            teardown.step("executor shutdown", spinner.shutdown)
        if node is not None:
            teardown.step("destroy node", node.destroy_node)
        if context is None:
            teardown.step("rclpy shutdown", rclpy.try_shutdown)
        else:
            teardown.step("context shutdown", context.try_shutdown)
