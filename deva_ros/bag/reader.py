"""Read contract bags (from ``sim``, ``bringup`` or the recorder) into aligned columns."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError

from deva_ros import contract as c
from deva_ros.errors import BagError

Series = dict[str, NDArray[np.float64]]


def _time(msg: Any, log_ns: int) -> float:
    """Header stamp when the message has one, else the log time [s]."""
    header = getattr(msg, "header", None)
    return c.stamp_seconds(msg) if header is not None else log_ns * 1e-9


def _values(topic: str, msg: Any) -> Sequence[float]:
    if topic in ("joint_states",):
        return (c.joint_position(msg),)
    if topic in ("load_cell", "external_force"):
        return (c.axial_force(msg),)
    if topic in ("voltage_command", "impedance"):
        data = [*msg.data, np.nan, np.nan]
        return data[:2]
    if topic == "reference":
        p = msg.points[0] if msg.points else None
        if p is None:
            return (np.nan, np.nan, np.nan)
        return tuple(
            float(v[0]) if len(v) else 0.0 for v in (p.positions, p.velocities, p.accelerations)
        )
    if topic == "controller_state":
        return tuple(c.vector_values(msg, c.CONTROLLER_STATE_NAMES).values())
    if topic == "plant_state":
        return tuple(c.vector_values(msg, c.PLANT_STATE_NAMES).values())
    raise KeyError(topic)


NAMES = {
    "joint_states": ("delta_measured",),
    "load_cell": ("force_measured",),
    "external_force": ("external_force",),
    "voltage_command": ("V1_command", "V2_command"),
    "impedance": ("S_d_command", "b_command"),
    "reference": ("delta_d", "delta_d_dot", "delta_d_ddot"),
    "controller_state": tuple(f"controller_{n}" for n in c.CONTROLLER_STATE_NAMES),
    "plant_state": tuple(f"plant_{n}" for n in c.PLANT_STATE_NAMES),
}


def read_topics(path: Path, namespace: str = c.NAMESPACE) -> dict[str, Series]:
    """Per contract topic found in the bag: 't' [s] and its values by column name."""
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    wanted = {c.full_name(name, namespace): name for name in NAMES}
    rows: dict[str, list[tuple[float, ...]]] = {}
    try:
        with AnyReader([path]) as reader:
            conns = [x for x in reader.connections if x.topic in wanted]
            for conn, log_ns, raw in reader.messages(connections=conns):
                topic = wanted[conn.topic]
                msg = reader.deserialize(raw, conn.msgtype)
                rows.setdefault(topic, []).append((_time(msg, log_ns), *_values(topic, msg)))
    except (AnyReaderError, OSError, ValueError, AssertionError) as err:
        raise BagError(f"{path}: cannot read the bag ({err})") from err
    out: dict[str, Series] = {}
    for topic, data in rows.items():
        table = np.array(data, dtype=float)
        series = {"t": table[:, 0]}
        series |= {name: table[:, i + 1] for i, name in enumerate(NAMES[topic])}
        out[topic] = series
    return out


def aligned_columns(topics: dict[str, Series], base: str = "plant_state") -> Series:
    """One row per message of ``base``; every other topic contributes its latest value at or
    before that time (NaN before its first message)."""
    if base not in topics:
        raise BagError(f"the bag has no {base} topic")
    t = topics[base]["t"]
    columns: Series = {"t": t}
    for topic, names in NAMES.items():  # a topic the bag lacks gives NaN columns
        if topic not in topics:
            columns |= {name: np.full(len(t), np.nan) for name in names}
    for series in topics.values():
        idx = np.searchsorted(series["t"], t + 1e-12, side="right") - 1
        for name, values in series.items():
            if name == "t":
                continue
            picked = values[np.clip(idx, 0, None)]
            columns[name] = np.where(idx >= 0, picked, np.nan)
    return columns
