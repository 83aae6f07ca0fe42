"""A bag's measurements on one uniform time grid: what identification reads.

The grid is that of ``joint_states`` (its header stamps, at their median period); each
message takes the grid point nearest its stamp, and grid points no message filled are
interpolated and marked missing (the fit leaves them, and their neighbours, out). The
load-cell force is taken at the same points (interpolated where its stamps differ). A voltage
command (unstamped: its log time) acts from the first grid point at or after its log time
less half a period, as the plant applies it: ``sim`` logs the command of period k at t_k and
the plant holds it over [t_k, t_k+1); over ROS it arrives a fraction of a period after the
measurement it answers and acts over the same interval. Where the log times do not give one
command per grid point but the bag holds exactly one per position message (a lockstep run:
the recorder's clock follows /clock, and its log times lag by up to tens of periods), command
i is paired with position message i instead (``command_timing``: 'log time' or 'order').
``plant_state`` is not read: a real device has none.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deva_ros.bag.reader import BagContentError, read_bag

NEEDED = {  # topic -> what identification takes from it
    "joint_states": "the measured position",
    "load_cell": "the load-cell force",
    "voltage_command": "the voltage commands",
}
MIN_SAMPLES = 200  # fewer position samples cannot tell a force-position curve


@dataclass(frozen=True)
class Recording:
    """Measurements of one run on the grid t_k = t[0] + k period (SI units)."""

    bag: Path
    namespace: str
    t: NDArray[np.float64]  # s, header stamps of joint_states (the grid)
    period: float  # s
    delta: NDArray[np.float64]  # m, measured position
    force: NDArray[np.float64]  # N, load-cell force F_int
    commands: NDArray[np.float64]  # (n, 2) V: command received at t_k (NaN: none then)
    missing: NDArray[np.bool_]  # grid points no position message filled (interpolated)
    messages: dict[str, int]  # topic -> messages read
    command_timing: str  # 'log time' or 'order' (see the module's docstring)

    @property
    def duration(self) -> float:
        """Span of the grid [s]."""
        return float(self.t[-1] - self.t[0])


def read_recording(bag: Path, namespace: str | None = None) -> Recording:
    """The measurements of a bag (from ``sim``, ``bringup`` or the recorder); a bag without
    one of the NEEDED topics is a BagContentError naming it."""
    try:
        data = read_bag(bag, namespace, topics=NEEDED)
    except BagContentError as err:
        if "no messages" not in str(err):
            raise
        data = None
    found = {} if data is None else data.topics
    absent = [f"{topic} ({what})" for topic, what in NEEDED.items() if topic not in found]
    if data is None or absent:
        where = "" if data is None else f" under {data.namespace}"
        raise BagContentError(f"{bag}: no messages on {', '.join(absent)}{where}: identify "
                              "needs all of " + ", ".join(NEEDED))  # fmt: skip
    stamps = found["joint_states"]["t"]
    if len(stamps) < MIN_SAMPLES:
        raise BagContentError(f"{bag}: {len(stamps)} joint_states messages: too few to "
                              f"identify (at least {MIN_SAMPLES})")  # fmt: skip
    period = float(np.median(np.diff(stamps)))
    if not period > 0.0:
        raise BagContentError(f"{bag}: joint_states stamps do not advance")
    index = np.rint((stamps - stamps[0]) / period).astype(np.int64)
    n = int(index[-1]) + 1
    t = stamps[0] + np.arange(n) * period
    delta, missing = _on_grid(n, index, found["joint_states"]["delta_measured"])
    force = _force(found["load_cell"], t)
    commands, timing = _commands(found["voltage_command"], t, period, index)
    counts = {topic: len(found[topic]["t"]) for topic in NEEDED}
    return Recording(bag, data.namespace, t, period, delta, force, commands, missing, counts,
                     timing)  # fmt: skip


def _on_grid(n: int, index: NDArray[np.int64], values: NDArray[np.float64]) -> tuple[
    NDArray[np.float64], NDArray[np.bool_]
]:  # fmt: skip
    """Values at their grid points (the last of several wins), the others interpolated."""
    out = np.full(n, np.nan)
    out[index] = values
    missing = ~np.isfinite(out)
    if missing.any():
        known = np.flatnonzero(~missing)
        out[missing] = np.interp(np.flatnonzero(missing), known, out[known])
    return out, missing


def _force(load_cell: dict[str, NDArray[np.float64]], t: NDArray[np.float64]) -> NDArray[
    np.float64
]:  # fmt: skip
    """The load-cell force at the grid times (its own samples where the stamps agree)."""
    stamps, force = load_cell["t"], load_cell["force_measured"]
    if len(stamps) == len(t) and np.allclose(stamps, t, rtol=0.0, atol=1e-9):
        return np.array(force)
    finite = np.isfinite(force)
    return np.interp(t, stamps[finite], force[finite])


def _commands(
    voltage_command: dict[str, NDArray[np.float64]],
    t: NDArray[np.float64],
    period: float,
    positions: NDArray[np.int64],
) -> tuple[NDArray[np.float64], str]:
    """(n, 2) commands [V] by the grid point they act from (NaN: none new then), and the
    rule that placed them ('log time', or 'order': command i with position message i)."""
    logged = voltage_command["t"]
    at = np.ceil((logged - t[0] - 0.5 * period) / period - 1e-9).astype(np.int64)
    timing = "log time"
    one_each = len(np.unique(at)) == len(at) == len(t)
    if not one_each and len(logged) == len(positions):
        at, timing = positions, "order"
    keep = (at >= 0) & (at < len(t))
    out = np.full((len(t), 2), np.nan)
    out[at[keep], 0] = voltage_command["V1_command"][keep]  # (several: the last one wins)
    out[at[keep], 1] = voltage_command["V2_command"][keep]
    return out, timing
