"""The contract's columnar encoding: a run's payloads written at once with numpy must be the very
bytes rosbags' ``serialize_cdr`` gives message by message, and decode back to the values."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from deva_ros import contract as c
from deva_ros.bag.writer import KIT, TYPESTORE

SPECIAL = [0.0, -0.0, np.nan, -np.inf, np.inf, 5e-324, -1.7976931348623157e308, 1.0 / 3.0]
TIMES = [0.0, 0.0005, 1e-9, 2.5e-10, 1.5e-9, 0.001 * 7, 59.999, 1.7e9 + 0.123456789, -0.25]


def _values(n: int, width: int, seed: int) -> NDArray[np.float64]:
    """(n, width) values: random magnitudes over many decades, then special ones."""
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((n, width)) * 10.0 ** rng.integers(-12, 12, (n, width))
    flat = values.reshape(-1)
    flat[: len(SPECIAL)] = SPECIAL
    return values


def _times(n: int) -> NDArray[np.float64]:
    """Stamps [s]: round-half cases, ns steps, epoch times, a negative one, then random."""
    t = np.random.default_rng(0).uniform(0.0, 100.0, n)
    t[: len(TIMES)] = TIMES
    return t


def _serialised(msg: Any, topic: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, c.TOPICS[topic].msgtype))


@pytest.mark.parametrize("topic", list(c.TOPICS))
def test_bulk_encoding_is_byte_identical_to_serialize_cdr(topic: str) -> None:
    """Every contract topic: encode() of 300 rows equals serialize_cdr of each message the
    builders make from the same stamp and values (NaN, -0.0, inf, subnormals, epoch stamps,
    ties of the ns rounding); decode() gives the values and stamps back."""
    n, names = 300, c.COLUMNS[topic]
    t, values = _times(n), _values(n, len(names), seed=len(topic))
    layout = c.layout_of(topic, KIT, TYPESTORE.serialize_cdr)
    rows = c.encode(layout, t, [values[:, j] for j in range(len(names))])
    assert rows.shape == (n, layout.length)
    for k in range(n):
        expected = _serialised(c.message(KIT, topic, float(t[k]), values[k].tolist()), topic)
        assert rows[k].tobytes() == expected, (topic, k)
    ok, stamps, decoded = c.decode(layout, rows)
    assert ok.all()
    np.testing.assert_array_equal(decoded.view(np.uint64), values.view(np.uint64))  # bits
    if stamps is None:
        assert c.TOPICS[topic].msgtype == "std_msgs/msg/Float64MultiArray"
    else:
        ns = c.stamps_ns(t)
        sec, nanosec = np.divmod(ns, 1_000_000_000)
        np.testing.assert_array_equal(stamps, sec + nanosec * 1e-9)


def _odd_messages() -> list[tuple[str, Any]]:
    """Messages of other layouts than the builders': odd-length strings before the floats
    (frame ids, names), other vector lengths, extra points, names in another order."""
    js = c.joint_states(KIT, 0.0, 0.0)
    plant = c.named_vector(KIT, 0.0, c.PLANT_STATE_NAMES[::-1], [0.0] * 12)
    short = c.named_vector(KIT, 0.0, ("delta", "V1", "x"), [0.0] * 3)
    ref = c.reference(KIT, 0.0, 0.0, 0.0, 0.0)
    return [
        ("joint_states", replace(js, header=replace(js.header, frame_id="enc"))),
        ("joint_states", replace(js, name=["a", c.JOINT_NAME, "bcdef"], position=np.zeros(3))),
        ("plant_state", replace(plant, header=replace(plant.header, frame_id="w"))),
        ("plant_state", short),
        ("controller_state", c.named_vector(KIT, 0.0, c.CONTROLLER_STATE_NAMES, [0.0] * 15)),
        ("reference", replace(ref, joint_names=["q"], points=[*ref.points, *ref.points])),
        ("voltage_command", c.float_array(KIT, [0.0, 0.0, 0.0])),
        (
            "load_cell",
            replace(c.load_cell(KIT, 0.0, 0.0), header=replace(js.header, frame_id="x")),
        ),
    ]


@pytest.mark.parametrize("index", range(len(_odd_messages())))
def test_layout_found_in_odd_messages_encodes_and_decodes_them(index: int) -> None:
    """A layout found from a message of another shape (odd-length names and frame ids that
    move the 8-byte alignment, other lengths) places every value: encoding rows into it equals
    serialising the message with those values, and decoding gives them back."""
    topic, msg = _odd_messages()[index]
    raw = _serialised(msg, topic)
    layout = c.find_layout(topic, raw, msg, TYPESTORE.serialize_cdr)
    assert layout is not None
    n = 50
    ok, _, back = c.decode(layout, np.frombuffer(raw * n, np.uint8).reshape(n, -1))
    assert ok.all()  # the message's own values; NaN for a name or entry it lacks
    np.testing.assert_array_equal(back, np.tile(c.message_values(topic, msg), (n, 1)))
    if any(isinstance(offset, float) for offset in layout.offsets):
        return  # a column it lacks is a constant: nothing to write there
    values, t = _values(n, len(layout.offsets), seed=index), _times(n)
    rows = c.encode(layout, t, [values[:, j] for j in range(values.shape[1])])
    ok, _, back = c.decode(layout, rows)
    assert ok.all()
    np.testing.assert_array_equal(back.view(np.uint64), values.view(np.uint64))
    for k in range(n):
        again = np.array(c.message_values(topic, _deserialised(rows[k], topic)))
        np.testing.assert_array_equal(again.view(np.uint64), values[k].view(np.uint64))


def _deserialised(row: NDArray[np.uint8], topic: str) -> Any:
    return TYPESTORE.deserialize_cdr(row.tobytes(), c.TOPICS[topic].msgtype)


def test_a_changed_byte_outside_the_values_is_refused() -> None:
    """decode() flags a row whose bytes differ from the template outside stamp and values
    (another name, frame id or length): such rows go to the per-message decoding."""
    layout = c.layout_of("plant_state", KIT, TYPESTORE.serialize_cdr)
    rows = c.encode(layout, np.zeros(4), [np.ones(4)] * 12)
    name_at = layout.template.index(b"gamma1")
    rows[2, name_at] = ord("G")
    ok, _, _ = c.decode(layout, rows)
    assert ok.tolist() == [True, True, False, True]


def test_encode_checks_its_columns() -> None:
    """Too few columns, or a layout with constant columns, cannot be encoded."""
    layout = c.layout_of("voltage_command", KIT, TYPESTORE.serialize_cdr)
    with pytest.raises(ValueError, match="2 columns expected"):
        c.encode(layout, None, [np.zeros(3)])
    msg = c.float_array(KIT, [1.0])
    odd = c.find_layout("impedance", _serialised(msg, "impedance"), msg, TYPESTORE.serialize_cdr)
    assert odd is not None and isinstance(odd.offsets[1], float)
    with pytest.raises(ValueError, match="constant columns"):
        c.encode(odd, None, [np.zeros(3), np.zeros(3)])
