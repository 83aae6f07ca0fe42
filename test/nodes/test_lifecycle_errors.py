"""The managed nodes' error path in one process (no DDS peers): an exception in a callback of an
active plant or controller goes through error processing to unconfigured at 0 V, and a
standalone (autostart) node then asks to exit with status 1; analyze lists lifecycle
transitions as events."""

from __future__ import annotations

import gc
import time
import weakref
from collections.abc import Iterator
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from deva_ros import contract as c  # noqa: E402
from deva_ros.analysis.events import diagnostic_events  # noqa: E402
from deva_ros.bag.rows import DiagnosticRow  # noqa: E402
from deva_ros.errors import SimulationError  # noqa: E402
from deva_ros.nodes import common  # noqa: E402
from deva_ros.nodes.controller_node import ControllerNode  # noqa: E402
from deva_ros.nodes.plant_node import PlantNode  # noqa: E402


@pytest.fixture
def context(module_domain: int) -> Iterator[Any]:
    """An rclpy context of this test's own, in the tier's ROS domain (module_domain,
    conftest.py: no node of another run in it); the stop request reset afterwards."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=module_domain)
    try:
        yield ctx
    finally:
        common._stop["requested"] = False
        ctx.try_shutdown()


def _active_plant(ctx: Any, autostart: bool) -> PlantNode:
    node = PlantNode(context=ctx, parameter_overrides=[Parameter("autostart", value=autostart)])
    assert node.change("configure") and node.change("activate")
    assert node.lifecycle_state == "active"
    return node


def _fails(*_args: object) -> None:
    raise SimulationError("implicit stage did not converge (injected)")


@pytest.mark.parametrize("autostart", [False, True])
def test_exception_in_the_plant_tick_ends_unconfigured_at_0_volts(
    context: Any, autostart: bool
) -> None:
    node = _active_plant(context, autostart)
    plant = node.plant
    plant.command(5000.0, 3000.0)
    plant.step(0.05)
    assert min(s.voltage for s in plant.supplies) > 1000.0
    plant.step = _fails
    time.sleep(3 * node.period)  # periods due: the tick steps the model
    tick = node.paced.callback
    tick()  # the guarded callback: the exception must not escape to the executor
    assert node.lifecycle_state == "unconfigured"
    assert [s.voltage for s in plant.supplies] == [0.0, 0.0]
    assert node.plant is None and node.paced is None and not node._owned
    assert "SimulationError" in node.error and "active -> unconfigured" in node.transitions
    status = node.lifecycle_status()
    assert status.level == common.ERROR and "did not converge" in status.message
    assert node.exit_status == (1 if autostart else 0)
    assert common._stop["requested"] is autostart  # a standalone node exits; managed: waits
    node.destroy_node()


def test_exception_in_a_controller_callback_commands_0_volts(context: Any) -> None:
    node = ControllerNode(
        context=context, parameter_overrides=[Parameter("autostart", value=False)]
    )
    assert node.change("configure") and node.change("activate")
    sent: list[tuple[float, float]] = []
    node._publish_command = lambda v1, v2: sent.append((v1, v2))
    node._step = _fails
    node._force = 0.0
    on_joint = node.guarded(node._on_joint)
    on_joint(serialize_message(c.joint_states(c.RclpyKit(), 0.001, 0.0)))
    assert node.lifecycle_state == "unconfigured"
    assert sent == [(0.0, 0.0)], sent  # the active controller's last word: 0 V
    assert node.controller is None and not node._owned
    node.destroy_node()


def test_analyze_lists_every_lifecycle_transition() -> None:
    """OK lifecycle statuses are events when their state changes (other OK statuses not),
    of kind lifecycle: by their kind value (deva_ros nodes) or, without one, by their name."""
    name = "/deva/plant: lifecycle"
    states = ["inactive", "active", "active", "inactive", "active", "shuttingdown", "finalized"]
    kind = (("kind", "lifecycle"), ("state", "x"))
    rows = [DiagnosticRow(float(i), 0, name, state, "/deva", kind if i % 2 else ())
            for i, state in enumerate(states)]  # fmt: skip
    rows.append(DiagnosticRow(9.0, 0, "/deva/plant: supply1", "ok", "/deva"))
    found = diagnostic_events(rows, 0.0)
    assert [e.message for e in found.listed] == [
        "inactive", "active", "inactive", "active", "shuttingdown", "finalized"
    ]  # fmt: skip
    assert found.by_kind == {"lifecycle": 6}


def test_managed_controller_refuses_to_configure_a_divergent_loop(context: Any) -> None:
    """The stability check runs on configure: m = 0.001 kg (b T / m = 10) fails the
    transition with the reason (unconfigured, nothing built, WARN in the lifecycle status);
    allow_unstable configures it."""
    unstable = [Parameter("autostart", value=False), Parameter("mass", value=0.001)]
    node = ControllerNode(context=context, parameter_overrides=unstable)
    assert not node.change("configure")
    assert node.lifecycle_state == "unconfigured"
    assert node.controller is None and not node._owned
    assert "the loop would diverge" in node.config_error, node.config_error
    assert "b T / m = 10" in node.config_error, node.config_error
    status = node.lifecycle_status()
    assert status.level == common.WARN and "configure refused" in status.message, status
    assert "diverge" in status.message, status.message
    node.destroy_node()
    allowed = [*unstable, Parameter("allow_unstable", value=True)]
    node = ControllerNode(context=context, parameter_overrides=allowed)
    assert node.change("configure") and node.lifecycle_state == "inactive"
    assert node.lifecycle_status().level == common.OK
    node.destroy_node()


def test_unconfigured_controller_refuses_a_divergent_impedance_parameter(context: Any) -> None:
    """Before configure, a run-time b predicted to diverge is refused with the reason and
    counted; the last valid b stays and configure then succeeds with it."""
    node = ControllerNode(
        context=context, parameter_overrides=[Parameter("autostart", value=False)]
    )
    b = node.get_parameter("b").value
    (result,) = node.set_parameters([Parameter("b", value=1000.0)])
    assert not result.successful and "the loop would diverge" in result.reason, result.reason
    assert node.get_parameter("b").value == b and node.unstable_refused == 1
    assert node.change("configure") and node.controller.params.b == b
    node.destroy_node()


def tracked(obj: object) -> bool:
    """Whether the cyclic collector's generations hold ``obj`` (frozen objects are not)."""
    return any(o is obj for o in gc.get_objects())


def test_a_transition_collects_then_freezes_the_heap(context: Any) -> None:
    """A full collection during the loop must not traverse the set-up's objects (40-120 ms
    pauses of a 1 kHz loop): each transition collects what is garbage, then freezes the rest."""

    class Cyclic:
        me: object = None

    garbage = Cyclic()
    garbage.me = garbage  # (a cycle: only the collector frees it)
    gone = weakref.ref(garbage)
    del garbage
    gc.unfreeze()
    gc.disable()  # (only the transition's own collection may free the cycle)
    node = PlantNode(context=context, parameter_overrides=[Parameter("autostart", value=False)])
    try:
        assert tracked(node)
        assert node.change("configure")
        assert gone() is None, "the transition froze garbage instead of collecting it"
        assert not tracked(node) and not tracked(node.plant), "the set-up is still collected"
        assert gc.get_freeze_count() > 0
    finally:
        node.destroy_node()
        gc.unfreeze()
        gc.enable()
