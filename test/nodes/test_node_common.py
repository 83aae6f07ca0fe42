"""The nodes' hot-path helpers: refilled messages equal freshly built ones, the executor and
priority choices (no DDS traffic, no timing)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from deva_ros import contract as c
from deva_ros.contract import set_stamp
from deva_ros.node_params import ControllerNodeParams, PlantNodeParams
from deva_ros.nodes import common
from deva_ros.nodes.common import EXECUTORS, Pacer, set_realtime_priority

KIT = c.RclpyKit()
TIMES = [0.0, 1e-3, 0.123456789, 1.7e9 + 0.0004999, 12345.999999999]


@pytest.mark.parametrize("t", TIMES)
def test_refilled_messages_serialise_like_built_ones(t: float) -> None:
    joint, load = c.joint_states(KIT, 0.0, 0.0), c.load_cell(KIT, 0.0, 0.0)
    set_stamp(joint, t)
    joint.position[0] = 0.25
    set_stamp(load, t)
    load.wrench.force.z = -3.5
    assert _wire(joint) == _wire(c.joint_states(KIT, t, 0.25))
    assert _wire(load) == _wire(c.load_cell(KIT, t, -3.5))
    state = c.named_vector(KIT, 0.0, c.PLANT_STATE_NAMES, [0.0] * len(c.PLANT_STATE_NAMES))
    values = [float(i) for i in range(len(c.PLANT_STATE_NAMES))]
    set_stamp(state, t)
    state.position = tuple(values)
    built = c.named_vector(KIT, t, c.PLANT_STATE_NAMES, values)
    assert _wire(state) == _wire(built)


def _wire(msg: Any) -> Any:
    """The message as a subscriber gets it: serialised and read back (CDR padding bytes are
    not initialised by the serialiser, so the raw bytes of equal messages may differ)."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_the_kit_gives_the_installed_classes_once_imported() -> None:
    c.message_class.cache_clear()
    for msgtype, cls in (("sensor_msgs/msg/JointState", JointState),
                         ("std_msgs/msg/Float64MultiArray", Float64MultiArray)):  # fmt: skip
        assert KIT(msgtype) is cls and c.message_class(msgtype) is cls
    assert c.message_class.cache_info().misses == 2  # one import per type, then the cache


def test_executor_and_priority_defaults() -> None:
    assert EXECUTORS["events"] is EventsExecutor
    assert EXECUTORS["single"] is SingleThreadedExecutor
    for params in (PlantNodeParams(), ControllerNodeParams()):
        assert params.executor == "events"
        assert params.realtime_priority == 10
    assert PlantNodeParams().realtime_schedule == "deadline"
    assert set_realtime_priority(0) == ""


def test_the_pacer_runs_at_its_deadlines_skips_missed_ones_and_is_not_reentered(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Deadlines t0 + k T (t0 = creation + T): none before the first, nor within a grace
    after it; one call per deadline reached; a stall of 3.5 T is one call, then the grid
    resumes at the next deadline (never bunched); a run_due from inside the callback (an
    input message taken there) does nothing."""
    now = [100.0]
    monkeypatch.setattr(common, "time", SimpleNamespace(monotonic=lambda: now[0]))
    calls: list[float] = []
    pacer = Pacer(0.001, lambda: (calls.append(now[0]), pacer.run_due()))
    pacer.run_due()
    assert calls == [] and pacer.wait() == pytest.approx(0.001)
    now[0] += 0.0014
    pacer.run_due(grace=0.0005)  # 0.4 ms late: within the grace
    assert calls == []
    pacer.run_due()
    pacer.run_due()
    assert calls == [100.0014]
    now[0] += 0.0031  # 100.0045: the deadlines 100.002, .003 and .004 passed
    pacer.run_due()
    pacer.run_due()
    assert len(calls) == 2 and pacer.due == pytest.approx(100.005)
    now[0] = pacer.due
    pacer.run_due()
    assert len(calls) == 3 and pacer.wait() == pytest.approx(0.001)
