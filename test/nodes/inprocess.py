"""The in-process node tier's harness: PlantNode / ControllerNode built in the pytest process
(rclpy ``parameter_overrides``), spun on ONE executor (rclpy's EventsExecutor, as the nodes
run in production: ``executor: events``) together with a test node, in a ROS context of the
test's own, in a domain of the tier's own (:func:`claimed_domain`, localhost-only
discovery: :func:`module_domain`). No processes: every wait is
a bounded number of executor wake-ups, every teardown step bounded (hang_guard)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import hang_guard
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from deva_ros import contract as c
from deva_ros.nodes import common
from deva_ros.nodes.common import to_qos

KIT = c.RclpyKit()
WAIT = 20.0  # s: the bound of any one wait (a loaded 2-core machine: normally milliseconds)
RETRY = 5.0  # s a service client may take to match before it is made anew (Tier.call)
TEARDOWN_LIMIT = 10.0  # s per teardown step (a Fast DDS destruction deadlock ends the run)


class Tier:
    """One test's context, executor and test node (``node``, namespace /deva); the nodes under
    test are added with :meth:`add`. Messages the test node receives are kept per topic."""

    def __init__(self, domain: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)  # fmt: skip
        self.executor = EventsExecutor(context=self.ctx)
        self.node = Node("tier", namespace=c.NAMESPACE, context=self.ctx)
        self.executor.add_node(self.node)
        self.nodes: list[Node] = []
        self.diagnostics: list[DiagnosticArray] = self.collect(
            DiagnosticArray, c.DIAGNOSTICS_TOPIC, 100
        )

    def add(self, make: Callable[..., Any], **overrides: object) -> Any:
        """A node under test: ``make(context=..., parameter_overrides=...)`` with autostart
        off (the test drives its lifecycle), on the executor."""
        params = [Parameter(k, value=v) for k, v in {"autostart": False, **overrides}.items()]
        node = make(context=self.ctx, parameter_overrides=params)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node: Node) -> None:
        """Take a node under test off the executor and destroy it (bounded)."""
        self.nodes.remove(node)
        self.executor.remove_node(node)
        with hang_guard.within(TEARDOWN_LIMIT, f"Tier.remove: {node.get_name()}"):
            node.destroy_node()

    def close(self) -> None:
        """Executor, nodes, context: each step bounded (hang_guard), always all of them."""
        steps = [("executor shutdown", self.executor.shutdown)]
        steps += [(f"destroy {n.get_name()}", n.destroy_node) for n in [*self.nodes, self.node]]
        steps.append(("context shutdown", self.ctx.try_shutdown))
        try:
            for step, call in steps:
                with hang_guard.within(TEARDOWN_LIMIT, f"Tier.close: {step}"):
                    call()
        finally:
            common._stop["requested"] = False  # (shutdown and stop_after request a stop)

    # --- driving ---------------------------------------------------------------------------

    def spin_until(self, done: Callable[[], object], what: str, limit: float = WAIT) -> None:
        """Spin the one executor until ``done()``; fail naming ``what`` after ``limit`` s."""
        end = time.monotonic() + limit
        while not done():
            if time.monotonic() > end:
                raise AssertionError(f"not within {limit:g} s: {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def settle(self, spins: int = 20) -> None:
        """A bounded number of wake-ups (what is queued is handled: nothing else to wait for)."""
        for _ in range(spins):
            self.executor.spin_once(timeout_sec=0.001)

    def wait_matched(self, pub: Any, readers: int = 1) -> None:
        """Until ``pub`` (the test node's) has ``readers`` matched: what a volatile publisher
        sends before is lost."""
        self.spin_until(lambda: pub.get_subscription_count() >= readers,
                        f"{pub.topic_name}: {readers} reader(s) matched")  # fmt: skip

    def collect(self, msg_type: Any, topic: str, qos: Any) -> list[Any]:
        """Every message the test node receives on ``topic``, in order."""
        got: list[Any] = []
        self.node.create_subscription(msg_type, topic, got.append, qos)
        return got

    def call(self, srv_type: Any, name: str, request: Any) -> Any:
        """A service call from the test node, answered through the executor (bounded). A
        client that has not matched the service within RETRY s is made anew (ci65: one did
        not in 20 s, in this process's one participant), warned; the bound stays WAIT."""
        end = time.monotonic() + WAIT
        while True:
            client = self.node.create_client(srv_type, name)
            try:
                self.spin_until(client.service_is_ready, f"service {name}",
                                min(RETRY, max(end - time.monotonic(), 0.0)))  # fmt: skip
                break
            except AssertionError:
                self.node.destroy_client(client)
                if time.monotonic() >= end:
                    raise
                warnings.warn(f"{name}: no match within {RETRY:g} s; a new client", stacklevel=2)
        future = client.call_async(request)
        self.spin_until(future.done, f"the answer of {name}")
        self.node.destroy_client(client)
        return future.result()

    def change_state(self, node: Any, label: str) -> bool:
        """A lifecycle transition through the node's ~/change_state service."""
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.label = label
        return bool(self.call(ChangeState, f"{node.get_fully_qualified_name()}/change_state",
                              request).success)  # fmt: skip

    # --- reading /diagnostics --------------------------------------------------------------

    def statuses(self, suffix: str) -> list[dict[str, str]]:
        """The values (plus 'message' and 'level') of every status named '...SUFFIX' so far."""
        return [_values(s) for d in self.diagnostics for s in d.status if s.name.endswith(suffix)]

    def report(self, node: Any, suffix: str) -> dict[str, str]:
        """The status '...SUFFIX' of the /diagnostics ``node`` publishes now (what its 1 Hz
        timer calls), as the test node received it (by its stamp: not one still on the way)."""
        since = node.get_clock().now().nanoseconds
        node._publish_diagnostics()
        name = node.get_fully_qualified_name() + ": "

        def fresh() -> list[Any]:
            new = [d for d in self.diagnostics
                   if d.header.stamp.sec * 10**9 + d.header.stamp.nanosec >= since]  # fmt: skip
            return [s for d in new for s in d.status
                    if s.name.startswith(name) and s.name.endswith(suffix)]  # fmt: skip

        self.spin_until(fresh, f"{node.get_name()}'s /diagnostics")
        return _values(fresh()[-1])


def _values(s: Any) -> dict[str, str]:
    """A DiagnosticStatus's values, plus 'message' and 'level' ('0' OK, '1' WARN, '2' ERROR)."""
    return {"message": s.message, "level": str(int.from_bytes(s.level, "little")),
            **{kv.key: kv.value for kv in s.values}}  # fmt: skip


def claimed_domain() -> Iterator[int]:
    """A ROS domain of the in-process tier alone, claimed as test/conftest.py's ``domain``
    claims one for a test (ros_harness.claim_domain: a lock file, and no node found in it),
    released at the end: the body of the ``tier_domain`` fixture (conftest.py here). Once per
    session (an xdist worker its own), not per test or module: the claim's probe listens
    0.6 s, more than most tests of this tier take. Its modules run one after another in a
    session, and each test gets a context and nodes of its own, all destroyed at its end."""
    from ros_harness import claim_domain

    number, lock = claim_domain()
    try:
        yield number
    finally:
        lock.close()


def module_domain(number: int) -> Iterator[int]:
    """The tier's domain ``number`` with localhost-only discovery, set in the environment for
    one test module (before its contexts are made): the body of ``module_domain``."""
    with pytest.MonkeyPatch.context() as env:
        env.setenv("ROS_DOMAIN_ID", str(number))
        env.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield number


def open_tier(domain: int) -> Iterator[Tier]:
    """The in-process tier of a test in ``domain``, closed whatever happens: the body of the
    ``tier`` fixture (conftest.py here)."""
    t = Tier(domain)
    try:
        yield t
    finally:
        t.close()


def reliable(depth: int = 1000) -> Any:
    """Reliable, volatile QoS (the command and state topics' kind)."""
    return to_qos(c.COMMAND_QOS, depth=depth)


def latched() -> Any:
    """The setpoint topics' QoS (reliable, transient local, depth 1)."""
    return to_qos(c.SETPOINT_QOS)


def entity_names(node: Node) -> tuple[set[str], set[str], set[str]]:
    """(subscribed topics, service names, run-time parameters) of ``node``, as relative
    names: '/deva/plant/x' and '~/x' become 'x', '/deva/topic' becomes 'topic'; run-time
    parameters are those whose descriptor is not read_only."""
    ns, own = node.get_namespace().rstrip("/") + "/", node.get_fully_qualified_name() + "/"

    def short(name: str) -> str:
        for prefix in (own, ns, "~/", f"{node.get_name()}/"):
            if name.startswith(prefix):
                return name[len(prefix) :]
        return name

    subs = {short(s.topic_name) for s in node.subscriptions}
    services = {short(s.srv_name) for s in node.services}
    mutable = {k for k in node._parameters if not node.describe_parameter(k).read_only}
    return subs, services, mutable


def check_covered(node: Node, table: dict[str, Sequence[str]], module: Any) -> None:
    """Every subscription, service and run-time parameter of ``node`` is in ``table`` (name ->
    the tests that cover it), and every test named there exists in ``module``."""
    subs, services, params = entity_names(node)
    missing = sorted((subs | services | params) - set(table))
    assert not missing, f"{node.get_name()}: no in-process test covers {missing}"
    for name, tests in table.items():
        absent = [t for t in tests if not callable(getattr(module, t, None))]
        assert tests and not absent, f"{name}: covering tests missing: {absent or 'none named'}"


# --- the lifecycle services (rclpy.lifecycle) ----------------------------------------------


def check_lifecycle_services(tier: Tier, node: Any) -> None:
    """~/get_state, ~/get_available_states, ~/get_available_transitions and
    ~/get_transition_graph of an unconfigured ``node`` answer what the state machine offers;
    a transition the state does not offer is refused (success false) and changes nothing;
    configure through ~/change_state leaves it inactive."""
    from lifecycle_msgs.srv import GetAvailableStates, GetAvailableTransitions, GetState

    name = node.get_fully_qualified_name()

    def state() -> str:
        return str(tier.call(GetState, f"{name}/get_state", GetState.Request())
                   .current_state.label)  # fmt: skip

    assert state() == "unconfigured"
    states = tier.call(GetAvailableStates, f"{name}/get_available_states",
                       GetAvailableStates.Request())  # fmt: skip
    labels = {s.label for s in states.available_states}
    assert {"unconfigured", "inactive", "active", "finalized", "errorprocessing"} <= labels
    offered = tier.call(GetAvailableTransitions, f"{name}/get_available_transitions",
                        GetAvailableTransitions.Request())  # fmt: skip
    offers = {t.transition.label for t in offered.available_transitions}
    assert offers == {"configure", "shutdown"}, offers
    graph = tier.call(GetAvailableTransitions, f"{name}/get_transition_graph",
                      GetAvailableTransitions.Request())  # fmt: skip
    edges = {(t.start_state.label, t.transition.label) for t in graph.available_transitions}
    assert {("inactive", "activate"), ("active", "deactivate"), ("inactive", "cleanup")} <= edges
    assert not tier.change_state(node, "activate")
    assert node.lifecycle_state == "unconfigured" and not node.configured
    assert tier.change_state(node, "configure") and state() == "inactive"


# --- rclpy's parameter and type-description services, as every node has them ---------------

PARAMETER_SERVICES = (
    "list_parameters",
    "describe_parameters",
    "get_parameters",
    "get_parameter_types",
    "set_parameters",
    "set_parameters_atomically",
)


def set_parameters(tier: Tier, node_name: str, values: dict[str, object]) -> list[str]:
    """~/set_parameters of the node ``node_name``: per value '' (accepted) or the reason."""
    from rcl_interfaces.srv import SetParameters

    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    )
    res = tier.call(SetParameters, f"{node_name}/set_parameters", request)
    return ["" if r.successful else (r.reason or "refused without a reason") for r in res.results]


def check_parameter_services(
    tier: Tier, node: Any, *, runtime: tuple[str, object], read_only: str, unit: str
) -> None:
    """The six parameter services of ``node``: every declared spec is listed, described (its
    unit, range, read-only flag), typed and read with the value in force; ~/set_parameters
    takes the run-time key ``runtime`` and refuses the ``read_only`` one with a reason;
    ~/set_parameters_atomically refuses a set with one bad value as a whole."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import (
        DescribeParameters,
        GetParameters,
        GetParameterTypes,
        ListParameters,
        SetParametersAtomically,
    )

    name = node.get_fully_qualified_name()
    specs = sorted(node.cfg.specs)
    listed = tier.call(ListParameters, f"{name}/list_parameters", ListParameters.Request())
    assert set(specs) <= set(listed.result.names), set(specs) - set(listed.result.names)
    described = tier.call(DescribeParameters, f"{name}/describe_parameters",
                          DescribeParameters.Request(names=[read_only, runtime[0]]))  # fmt: skip
    fixed, mutable = described.descriptors
    assert fixed.read_only and not mutable.read_only
    assert unit in fixed.description, fixed.description
    spec = node.cfg.specs[read_only]
    if spec.low is not None:
        assert fixed.floating_point_range[0].from_value == spec.low
    values = tier.call(GetParameters, f"{name}/get_parameters",
                       GetParameters.Request(names=specs)).values  # fmt: skip
    types = tier.call(GetParameterTypes, f"{name}/get_parameter_types",
                      GetParameterTypes.Request(names=specs)).types  # fmt: skip
    for key, value, kind in zip(specs, values, types, strict=True):
        current = Parameter.from_parameter_msg(
            __import__("rcl_interfaces.msg", fromlist=["Parameter"]).Parameter(name=key,
                                                                                value=value)
        ).value  # fmt: skip
        assert current == node.get_parameter(key).value, key
        assert kind == value.type != ParameterType.PARAMETER_NOT_SET, key
    key, value = runtime
    assert set_parameters(tier, name, {key: value, read_only: 1.0}) == ["", ANY_REASON]
    assert node.get_parameter(key).value == value
    atomic = SetParametersAtomically.Request(parameters=[
        Parameter(key, value=2 * value).to_parameter_msg(),
        Parameter(read_only, value=1.0).to_parameter_msg(),
    ])  # fmt: skip
    result = tier.call(SetParametersAtomically, f"{name}/set_parameters_atomically",
                       atomic).result  # fmt: skip
    assert not result.successful and result.reason, result
    assert node.get_parameter(key).value == value, "a refused atomic set changed a value"


class _AnyReason(str):
    """Equal to any non-empty reason."""

    def __eq__(self, other: object) -> bool:
        return isinstance(other, str) and bool(other)

    __hash__ = str.__hash__


ANY_REASON = _AnyReason("a reason")


def check_type_description(tier: Tier, node: Any, topic: str, type_name: str) -> None:
    """~/get_type_description of ``node`` describes ``type_name`` (the type of its publisher
    on ``topic``, by the hash the graph reports), with its fields."""
    from type_description_interfaces.srv import GetTypeDescription

    tier.spin_until(lambda: tier.node.get_publishers_info_by_topic(f"{c.NAMESPACE}/{topic}"),
                    f"{topic}'s publisher in the graph")  # fmt: skip
    info = tier.node.get_publishers_info_by_topic(f"{c.NAMESPACE}/{topic}")[0]
    request = GetTypeDescription.Request(type_name=type_name, type_hash=str(info.topic_type_hash),
                                         include_type_sources=False)  # fmt: skip
    res = tier.call(GetTypeDescription, f"{node.get_fully_qualified_name()}/get_type_description",
                    request)  # fmt: skip
    assert res.successful, res.failure_reason
    described = res.type_description.type_description
    assert described.type_name == type_name
    assert {"header", "name", "position"} <= {f.name for f in described.fields}
