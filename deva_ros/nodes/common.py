"""What every deva_ros node shares: QoS, parameters from the specs, diagnostics, the managed
(lifecycle) node base, main().

Long because: it is the one layer between rclpy and the nodes; each part is one of those
shared concerns."""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.srv import ChangeState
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
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.service import Service
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from deva_ros import contract as c
from deva_ros.config_files import unit_text, with_overrides
from deva_ros.contract import QosSpec
from deva_ros.errors import ConfigError
from deva_ros.nodes.answers import LostAnswers
from deva_ros.nodes.entry_points import NODES, help_text, wants_help
from deva_ros.nodes.middleware import use_fastdds_profile
from deva_ros.nodes.teardown import Teardown
from deva_ros.params import Spec, iter_specs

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
    desc = ParameterDescriptor(name=key, description=spec.description + unit_text(spec),
                               read_only=read_only)  # fmt: skip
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


# --- managed (lifecycle) nodes ----------------------------------------------------------------

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
TRANSITION_ERROR = TransitionCallbackReturn.ERROR
RELEASE_ACK_WAIT = 1.0  # s a released configuration's outputs wait for their readers


class ManagedNode(LifecycleNode):
    """A managed node: the lifecycle_msgs state machine (unconfigured, inactive, active,
    finalized) with its services ``~/change_state``, ``~/get_state``,
    ``~/get_available_transitions`` and the ``~/transition_event`` topic (rclpy.lifecycle).

    Subclasses implement ``_configure`` (build the model, publishers and subscriptions; a
    ConfigError fails the transition: back to unconfigured), ``_activate``, ``_deactivate``,
    ``_safe_stop`` (0 V at once: error processing), ``_halt`` (shutdown; by default
    ``_safe_stop``), ``_release`` (drop the model), ``_publish_diagnostics`` (its statuses and
    :meth:`lifecycle_status`) and ``_summary`` (the exit line). Entities made with
    :meth:`own` are destroyed on cleanup, shutdown and error processing, once their readers
    have what was published (at most RELEASE_ACK_WAIT; at exit EXIT_ACK_WAIT), under a time
    limit (deva_ros.nodes.teardown).

    An exception in a callback wrapped by :meth:`guarded` takes the error path (:meth:`fail`):
    0 V, every entity released, unconfigured; with ``autostart`` (nobody manages the node)
    the process then exits with status 1. A transition that is not available in the current
    state is refused (rclpy 7.1 raises in the service callback instead, which stops an
    EventsExecutor from answering)."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, namespace=c.NAMESPACE, **kwargs)
        self._owned: list[Any] = []
        self._failure = ""  # the error being processed
        self._tearing_down = False  # finish(): already under the process's teardown limit
        self.configured = False
        self.config_error = ""  # why the last configure failed (ConfigError)
        self._autostarting = False  # autostart's configure: its ConfigError is raised, not logged
        self.error = ""  # the last error processed (until the next configure)
        self.exit_status = 0
        self.transitions: list[str] = []  # "a -> b", in order
        self._state_seen = self.lifecycle_state
        self._forward_change_state = self._service_change_state.callback
        self._service_change_state.callback = self._on_change_state
        self.answers = LostAnswers(self)  # (services made on configure: wrapped after it)
        self.answers.wrap()

    # --- state -----------------------------------------------------------------------------

    @property
    def lifecycle_state(self) -> str:
        """The current state's label: unconfigured, inactive, active, finalized (or a
        transition state while one runs)."""
        return self._state_machine.current_state[1]

    def lifecycle_status(self) -> DiagnosticStatus:
        """The ``NODE: lifecycle`` status: the state (ERROR after error processing, until
        the next configure; WARN with the reason after a refused configure), the transitions
        so far and the last one."""
        state = self.lifecycle_state
        level, message = OK, state
        if self.error:
            level, message = ERROR, f"{state} after error processing: {self.error}"
        elif self.config_error:
            level, message = WARN, f"{state}: configure refused: {self.config_error}"
        values = {"kind": "lifecycle", "state": state, "transitions": len(self.transitions),
                  "last_transition": self.transitions[-1] if self.transitions else "",
                  "answers_resent": self.answers.resent,
                  "answers_lost": self.answers.lost}  # fmt: skip
        return diagnostic(f"{self.get_fully_qualified_name()}: lifecycle", level,
                          message[:200], values, self.get_namespace())  # fmt: skip

    def _after_transition(self) -> None:
        """Log and report (/diagnostics) a change of state."""
        state = self.lifecycle_state
        if state == self._state_seen:
            return
        self.transitions.append(f"{self._state_seen} -> {state}")
        self.get_logger().info(f"lifecycle: {self._state_seen} -> {state}")
        self._state_seen = state
        freeze_heap()  # (what configure made: the model, its gains and kernels)
        self._publish_diagnostics()

    # --- transitions -----------------------------------------------------------------------

    def autostart(self) -> None:
        """With parameter ``autostart``: configure and activate now (a standalone node), a
        configure that fails is a ConfigError (run_node: exit 2). Without: stay unconfigured
        for a lifecycle manager (``ros2 lifecycle set``, bringup)."""
        if not self.get_parameter("autostart").value:
            self.get_logger().info("unconfigured: waiting for the configure transition")
            return
        self._autostarting = True  # (run_node reports its ConfigError: one line, exit 2)
        try:
            configured = self.change("configure")
        finally:
            self._autostarting = False
        if not configured:
            raise ConfigError(self.config_error or "configure failed (see the log above)")
        if not self.change("activate"):
            self.exit_status = 1
            request_stop()

    def change(self, transition: str) -> bool:
        """Run ``transition`` (configure, activate, deactivate, cleanup, shutdown) from the
        node itself; whether it succeeded."""
        trigger = getattr(self, f"trigger_{transition}")
        result = trigger()
        self._after_transition()
        return result == SUCCESS

    def _on_change_state(
        self, req: ChangeState.Request, res: ChangeState.Response
    ) -> ChangeState.Response:
        """~/change_state: a transition of the current state, else refused (success false)."""
        available = {t[0]: t[1] for t in self._state_machine.available_transitions}
        wanted = req.transition.label or available.get(req.transition.id, "")
        if wanted not in available.values() or (
            not req.transition.label and req.transition.id not in available
        ):
            asked = req.transition.label or f"id {req.transition.id}"
            self.get_logger().warning(
                f"lifecycle: transition {asked} refused in state {self.lifecycle_state} "
                f"(available: {', '.join(available.values())})"
            )
            res.success = False
            return res
        res = self._forward_change_state(req, res)
        self._after_transition()
        return res

    def _transition(self, name: str, step: Callable[[], None]) -> TransitionCallbackReturn:
        """Run a transition's work: SUCCESS; a ConfigError is a FAILURE (logged, nothing
        changed); any other exception an ERROR (logged: error processing follows)."""
        try:
            step()
        except ConfigError as err:
            self.config_error = str(err)
            if not self._autostarting:
                self.get_logger().error(f"{name} failed: {err}")
            return FAILURE
        except Exception as err:  # (rclpy would swallow it without a word)
            self._failure = f"{name}: {type(err).__name__}: {err}"
            self.get_logger().error(f"{name} raised:\n{traceback.format_exc()}")
            return TRANSITION_ERROR
        return SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.config_error, self.error = "", ""
        result = self._transition("configure", self._configure)
        if result == SUCCESS:
            self.configured = True
            self.answers.wrap()
        else:
            self._destroy_owned()  # what was built before the failure
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("activate", self._activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._failure:  # the error path from an active node (fail())
            return TRANSITION_ERROR
        return self._transition("deactivate", self._deactivate)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._failure:  # the error path from an inactive node (fail())
            return TRANSITION_ERROR
        return self._transition("cleanup", self._release_all)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = self._transition("shutdown", functools.partial(self._stop_all, self._halt))
        request_stop()
        return result

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error processing: 0 V at once, every entity released; unconfigured (finalized
        if releasing failed too)."""
        self.error, self._failure = self._failure or "error in a transition", ""
        stop = functools.partial(self._stop_all, self._safe_stop)
        result = self._transition("error processing", stop)
        if self.get_parameter("autostart").value or result != SUCCESS:
            self.get_logger().error("error processed; nothing manages this node: exiting")
            self.exit_status = 1
            request_stop()
        return SUCCESS if result == SUCCESS else FAILURE

    def _stop_all(self, stop: Callable[[], None]) -> None:
        """``stop()`` (the outputs to their safe state), then release everything."""
        if self.configured:
            stop()
            self._release_all()

    def _release_all(self) -> None:
        """The configuration's final statuses (counts, 0 V), then the model and entities."""
        self._publish_diagnostics()
        self._release()
        self._destroy_owned()
        self.configured = False

    # --- the error path --------------------------------------------------------------------

    def guarded(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` for a timer, subscription or service: an exception takes the error path
        (:meth:`fail`) instead of ending the spin; a service then answers success false."""

        @functools.wraps(fn)
        def call(*args: Any) -> Any:
            try:
                return fn(*args)
            except Exception as err:
                self.get_logger().error(f"{fn.__name__} raised:\n{traceback.format_exc()}")
                self.fail(f"{fn.__name__}: {type(err).__name__}: {err}")
                response = args[-1] if len(args) == 2 else None
                if response is not None and hasattr(response, "success"):
                    response.success, response.message = False, f"error: {err}"[:200]
                return response

        return call

    def fail(self, reason: str) -> None:
        """The error path from outside a transition (a callback's exception): deactivate (or
        cleanup) fails with ERROR, error processing puts 0 V out and releases everything:
        unconfigured."""
        state = self.lifecycle_state
        self.get_logger().error(f"{reason}: error processing from {state}")
        if state not in ("active", "inactive"):
            return
        self._failure = reason
        try:
            self.change("deactivate" if state == "active" else "cleanup")
        finally:
            self._failure = ""

    # --- entities --------------------------------------------------------------------------

    def own(self, entity: T) -> T:
        """Keep ``entity`` (publisher, subscription, service, timer) until the release."""
        self._owned.append(entity)
        return entity

    def destroy_owned(self, entity: Any) -> None:
        """Destroy one owned entity now (a start-gate timer that has done its work)."""
        self._owned.remove(entity)
        self._destroy(entity)

    def _destroy(self, entity: Any) -> None:
        if isinstance(entity, Publisher):
            self.destroy_publisher(entity)
        elif isinstance(entity, Subscription):
            self.destroy_subscription(entity)
        elif isinstance(entity, Service):
            self.destroy_service(entity)
        elif isinstance(entity, Timer):
            self.destroy_timer(entity)

    def _destroy_owned(self) -> None:
        """Destroy the owned entities, newest first, bounded (a Fast DDS destruction that
        deadlocks ends the process: deva_ros.nodes.teardown); within finish() the process's
        own teardown bounds it already."""
        owned, self._owned = self._owned, []

        def destroy() -> None:
            wait = EXIT_ACK_WAIT if self._tearing_down else RELEASE_ACK_WAIT
            deadline = time.monotonic() + wait  # what reliable readers have not received yet
            for entity in owned:  # would be dropped with its writer
                if isinstance(entity, Publisher):
                    wait_acked(entity, max(deadline - time.monotonic(), 0.0))
            for entity in reversed(owned):
                self._destroy(entity)

        if self._tearing_down:
            destroy()
        else:
            Teardown(self.get_name(), status=1).step("release the node's entities", destroy)

    def finish(self) -> str:
        """At exit: the shutdown transition if the node is not finalized yet (0 V, its
        statuses, everything released once the outputs' readers have what was sent), the last
        /diagnostics marked final (every count, for recorders and bringup: acknowledged by
        its readers, report_at_exit), then the summary line."""
        self._tearing_down = True
        if self.lifecycle_state in ("unconfigured", "inactive", "active"):
            self.change("shutdown")
        report_at_exit([], self.pub_diag, lambda: self._publish_diagnostics(final=True))
        return self._summary()

    # --- what subclasses implement ---------------------------------------------------------

    pub_diag: Any

    def _configure(self) -> None:
        raise NotImplementedError

    def _activate(self) -> None:
        raise NotImplementedError

    def _deactivate(self) -> None:
        raise NotImplementedError

    def _safe_stop(self) -> None:
        raise NotImplementedError

    def _halt(self) -> None:
        self._safe_stop()

    def _release(self) -> None:
        raise NotImplementedError

    def _publish_diagnostics(self, final: bool = False) -> None:
        raise NotImplementedError

    def _summary(self) -> str:
        raise NotImplementedError


class Pacer:
    """``callback`` at absolute deadlines t0 + k period, t0 = its creation + one period: a
    deadline missed is skipped, never bunched (the callback catches up on its own). Run from
    the spin loop between the executor's events, and from the node's input callbacks with a
    grace (:meth:`run_due`): rclpy's EventsExecutor takes every message of a burst in one
    event, so a flood of large messages would otherwise hold the period back for the whole
    burst."""

    def __init__(self, period: float, callback: Callable[[], None]) -> None:
        self.period, self.callback = period, callback
        self.due = time.monotonic() + period
        self._busy = False

    def wait(self) -> float:
        """Seconds to the next deadline (<= 0: due)."""
        return self.due - time.monotonic()

    def run_due(self, grace: float = 0.0) -> None:
        """The callback, if its deadline has passed by ``grace`` s or more (not re-entered
        from inside it)."""
        if self._busy or time.monotonic() < self.due + grace:
            return
        self._busy = True
        try:
            self.callback()
        finally:
            self._busy = False
        self.due += self.period
        behind = time.monotonic() - self.due
        if behind >= 0.0:  # late by a period or more: resume the grid at the next deadline
            self.due += (math.floor(behind / self.period) + 1) * self.period


def spin(spinner: Executor, node: Node) -> None:
    """Spin until shutdown. A node with a ``paced`` :class:`Pacer` has its callback run at
    the pacer's deadlines, the executor spun in between; not spin(): rclpy 7.1's
    EventsExecutor.spin() never runs timers. ``paced`` is read on every wake-up: a managed
    node sets it on configure and clears it on release (the grid restarts with a new one)."""
    freeze_heap()
    while running():
        pacer: Pacer | None = getattr(node, "paced", None)
        if pacer is None:
            spin_once(spinner, 0.1)
            continue
        wait = pacer.wait()
        if wait > 0.0:
            spin_once(spinner, min(wait, 0.1))
        else:
            pacer.run_due()


def freeze_heap() -> None:
    """Collect the garbage, then take every object left (modules, the node, its model and
    compiled kernels) out of the cyclic collector's generations (gc.freeze), so that a full
    collection during the loop traverses only what the loop made. Without it each full
    collection paused a node's thread for 40-120 ms (measured in plant, controller, reference
    and recorder under a fig8 bringup, 0.1-0.3 ms with it): tens of periods without a fresh
    command at 1 kHz. Called where the loop is set up (spin, lifecycle transitions), never in
    it; reference counting still frees frozen objects, only their cycles stay."""
    gc.collect()
    gc.freeze()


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
    that deadlocks ends the process instead of hanging it. A managed node (ManagedNode) is
    started as its ``autostart`` parameter says; its ``exit_status`` is the process's."""
    argv = list(sys.argv if args is None else args)
    if wants_help(argv):  # (the console scripts answer it before importing this module)
        known = prog in NODES
        print(help_text(prog) if known else f"usage: {prog} [--ros-args ...]\n\n"
              f"{make_node.__doc__ or ''}".rstrip())  # fmt: skip
        return 0
    profile = use_fastdds_profile()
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
        if isinstance(node, ManagedNode):
            node.autostart()
        if _realtime(node):
            done = set_realtime_priority(node.get_parameter("realtime_priority").value)
            if done:
                log = node.get_logger()
                (log.warning if "not granted" in done else log.info)(done)
        if profile:  # (once started: a refusal to start stays one line)
            node.get_logger().info(profile)
        spin(spinner, node)
        status = getattr(node, "exit_status", 0)
    except ConfigError as err:  # (refused to start: no summary, nothing was run)
        print(f"{prog}: error: {err}", file=sys.stderr)
        status = 2
        on_exit = on_exit or (lambda: None)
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
