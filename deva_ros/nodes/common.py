"""What every deva_ros node shares: QoS, parameters from the specs, diagnostics, main()."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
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
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from deva_ros.contract import QosSpec
from deva_ros.errors import ConfigError
from deva_ros.params import Spec, iter_specs, with_overrides

T = TypeVar("T")
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def to_qos(spec: QosSpec, *, reliable: bool | None = None) -> QoSProfile:
    """rclpy QoS of a contract profile; ``reliable`` overrides the reliability (lockstep)."""
    is_reliable = spec.reliable if reliable is None else reliable
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(spec.depth, 1000) if reliable else spec.depth,  # lockstep: room to catch up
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


def diagnostic_array(node: Node, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    """A stamped DiagnosticArray."""
    msg = DiagnosticArray(status=list(statuses))
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def run_node(
    make_node: Callable[[], Node],
    prog: str,
    args: Sequence[str] | None = None,
    *,
    executor: Callable[[], Executor] = SingleThreadedExecutor,
    on_exit: Callable[[], None] | None = None,
) -> int:
    """Jazzy-style main: init, spin until Ctrl-C / SIGTERM, clean up (``on_exit`` first, with
    the node still alive). A bad parameter is one clear line on stderr and exit status 2."""
    argv = list(sys.argv if args is None else args)
    if "-h" in argv[1:] or "--help" in argv[1:]:
        print(f"usage: {prog} [--ros-args ...]\n\n{make_node.__doc__ or ''}".rstrip())
        return 0
    rclpy.init(args=argv)
    node = None
    spinner = executor()
    try:
        node = make_node()
        spinner.add_node(node)
        while rclpy.ok():  # not spin(): rclpy 7.1's EventsExecutor.spin() never runs timers
            spinner.spin_once(timeout_sec=0.1)
    except ConfigError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():  # a real failure, not a callback cut short by the shutdown
            raise
    finally:
        try:
            if on_exit is not None:
                on_exit()
        finally:
            spinner.shutdown()
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return 0
