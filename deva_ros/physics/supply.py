"""The high-voltage supply of one film (MODEL.md §8; not in the paper).

Output limited to [0, v_max], first-order response, slew-rate limit, a command watchdog that
ramps the output to 0 V when commands stop, and a latched breakdown trip.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

from deva_ros.physics import kernels
from deva_ros.physics.jit import direct, kernel
from deva_ros.physics.params import SupplyParams

_supply_command = direct(kernels.supply_command)


class Verdict(enum.Enum):
    """What the supply did with a voltage command."""

    ACCEPTED = "accepted"
    CLAMPED = "clamped to v_max"
    NON_FINITE = "rejected: not finite"
    NEGATIVE = "rejected: negative"
    TRIPPED = "ignored: supply tripped"

    @property
    def rejected(self) -> bool:
        """True when the command was not applied at all (the last valid one is kept)."""
        return self not in (Verdict.ACCEPTED, Verdict.CLAMPED)


def trip_text(name: str, field: float, voltage: float, breakdown_field: float) -> str:
    """The fault of a supply tripped at ``field`` [V/m] and output ``voltage`` [V]."""
    return (f"{name}: breakdown, field {field / 1e6:.1f} MV/m > "
            f"{breakdown_field / 1e6:.1f} MV/m at {voltage:.0f} V")  # fmt: skip


class HVSupply:
    """One supply: set commands with :meth:`command`, advance time with :meth:`advance`; its
    state is the kernels' :class:`~deva_ros.physics.kernels.SupplyState`."""

    def __init__(self, params: SupplyParams, name: str = "supply") -> None:
        self.params = params
        self.name = name
        self.constants = kernels.supply_constants(params)
        self.reset()

    def reset(self) -> None:
        """Output 0 V, no command yet (so the watchdog holds 0 V), no fault."""
        self.state = kernels.SupplyState(0.0, 0.0, -math.inf, self.constants.watchdog, 0.0, 0.0)

    clear_fault = reset  # a cleared trip restarts from 0 V and waits for a new command

    def ramp_down(self) -> None:
        """Ramp the output to 0 V at the watchdog's ramp rate, as when commands stop (a
        deactivated plant); the next valid command takes over again."""
        self.state = self.state._replace(target=0.0, watchdog=1.0)

    def cut(self) -> None:
        """Output 0 V at once, as a trip does, and hold it (shutdown, error processing)."""
        self.state = self.state._replace(voltage=0.0, target=0.0, watchdog=1.0)

    @property
    def voltage(self) -> float:
        """V, the output."""
        return self.state.voltage

    @voltage.setter
    def voltage(self, value: float) -> None:
        self.state = self.state._replace(voltage=value)

    @property
    def target(self) -> float:
        """V, the last valid command after clamping."""
        return self.state.target

    @property
    def last_command_time(self) -> float:
        """s, when it came (-inf: none yet)."""
        return self.state.last

    @property
    def watchdog_active(self) -> bool:
        """The watchdog holds the output at, or ramps it to, 0 V."""
        return self.state.watchdog != 0.0

    @property
    def tripped(self) -> bool:
        """True while a breakdown fault is latched."""
        return self.state.trip_field > 0.0

    @property
    def fault(self) -> str:
        """The latched breakdown fault ('' while healthy)."""
        s = self.state
        return trip_text(self.name, s.trip_field, s.trip_voltage, self.params.breakdown_field) if (
            self.tripped) else ""  # fmt: skip

    def command(self, value: float, t: float) -> Verdict:
        """Set the commanded output [V] received at time t [s]; invalid values are refused."""
        if self.tripped:
            return Verdict.TRIPPED
        if not math.isfinite(value):
            return Verdict.NON_FINITE
        if value < 0.0:
            return Verdict.NEGATIVE
        self.state = _supply_command(self.state, float(value), float(t), self.constants)
        return Verdict.CLAMPED if value > self.params.v_max else Verdict.ACCEPTED

    def advance(
        self, h: float, t_end: float, fractions: tuple[float, ...] = ()
    ) -> tuple[float, ...]:
        """Advance the output by h [s] to time t_end [s].

        Returns the output [V] at the times t_end - h + f h for each f in ``fractions``
        (exact, for the integrator's stages); the new output is ``self.voltage``.
        """
        s, c = self.state, self.constants
        if self.tripped:
            return tuple(0.0 for _ in fractions)
        fire = kernels.watchdog_fire(h, t_end, s, c)
        out = tuple(kernels.supply_after(s.voltage, s.target, s.watchdog, f * h, fire, c)
                    for f in fractions)  # fmt: skip
        voltage = kernels.supply_after(s.voltage, s.target, s.watchdog, h, fire, c)
        self.state = s._replace(voltage=voltage, watchdog=1.0 if fire < h else s.watchdog)
        return out

    def check_breakdown(self, thickness: float) -> bool:
        """Trip (latched, output to 0 V) if V / thickness exceeds the breakdown field."""
        self.state = kernels.breakdown(self.state, thickness, self.constants)
        return self.tripped


# --- a command sequence at once (an imposed-motion run, identification from a bag) ---------


def output_series(params: SupplyParams, commands: NDArray[np.float64], h: float) -> NDArray[
    np.float64
]:  # fmt: skip
    """Outputs [V] of the two supplies on a uniform grid of step h [s], from reset.

    ``commands`` (n, 2) [V]: row j is received at t_j = j h (NaN: no command then; refused
    values, i.e. negative or not finite, count as none, as :meth:`HVSupply.command` refuses
    them); row j of the result is the output at t_j, before that row's command acts. Same
    arithmetic as :class:`HVSupply` (response, slew limit, watchdog), compiled; no breakdown
    trips (the caller checks the fields).
    """
    commands = np.ascontiguousarray(commands, dtype=np.float64)
    out = np.empty_like(commands)
    constants = kernels.supply_constants(params)
    for i in range(commands.shape[1]):
        _series(commands[:, i], out[:, i], h, constants)
    return out


@kernel
def _series(commands: NDArray[np.float64], out: NDArray[np.float64], h: float,
            sup: kernels.Supply) -> None:  # fmt: skip
    """One supply over ``commands`` (see output_series), writing ``out`` in place."""
    s = kernels.SupplyState(0.0, 0.0, -math.inf, sup.watchdog, 0.0, 0.0)  # HVSupply.reset
    for j in range(commands.shape[0]):
        out[j] = s.voltage
        c = commands[j]
        if math.isfinite(c) and c >= 0.0:  # HVSupply.command
            s = kernels.supply_command(s, c, j * h, sup)
        stages = kernels.supply_stages(h, (j + 1) * h, s, sup)
        s = kernels.SupplyState(stages[2], s.target, s.last, stages[3], 0.0, 0.0)
