"""The high-voltage supply of one film (MODEL.md §8; not in the paper).

Output limited to [0, v_max], first-order response, slew-rate limit, a command watchdog that
ramps the output to 0 V when commands stop, and a latched breakdown trip.
"""

from __future__ import annotations

import enum
import math

from deva_ros.params import SupplyParams
from deva_ros.physics import kernels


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
    """One supply: set commands with :meth:`command`, advance time with :meth:`advance`."""

    def __init__(self, params: SupplyParams, name: str = "supply") -> None:
        self.params = params
        self.name = name
        self.constants = kernels.supply_constants(params)
        self.reset()

    def reset(self) -> None:
        """Output 0 V, no command yet (so the watchdog holds 0 V), no fault."""
        self.voltage = 0.0  # V, actual output
        self.target = 0.0  # V, last valid command after clamping
        self.last_command_time = -math.inf  # s
        self.watchdog_active = self.params.watchdog_enabled
        self.fault = ""  # non-empty while tripped (latched)
        self._trip = (0.0, 0.0)  # field [V/m] and output [V] of the latched trip

    @property
    def tripped(self) -> bool:
        """True while a breakdown fault is latched."""
        return bool(self.fault)

    def command(self, value: float, t: float) -> Verdict:
        """Set the commanded output [V] received at time t [s]; invalid values are refused."""
        if self.tripped:
            return Verdict.TRIPPED
        if not math.isfinite(value):
            return Verdict.NON_FINITE
        if value < 0.0:
            return Verdict.NEGATIVE
        self.set_kernel_state(kernels.supply_command(self.kernel_state(), value, t,
                                                     self.constants))  # fmt: skip
        return Verdict.CLAMPED if value > self.params.v_max else Verdict.ACCEPTED

    def advance(
        self, h: float, t_end: float, fractions: tuple[float, ...] = ()
    ) -> tuple[float, ...]:
        """Advance the output by h [s] to time t_end [s].

        Returns the output [V] at the times t_end - h + f h for each f in ``fractions``
        (exact, for the integrator's stages); the new output is ``self.voltage``.
        """
        if self.tripped:
            self.voltage = 0.0
            return tuple(0.0 for _ in fractions)
        fire = kernels.watchdog_fire(h, t_end, self.kernel_state(), self.constants)
        out = tuple(self._after(f * h, fire) for f in fractions)
        self.voltage = self._after(h, fire)
        if fire < h:
            self.watchdog_active = True
        return out

    def _after(self, tau: float, fire: float) -> float:
        """Output after tau [s]: the response, then the ramp once the watchdog fires."""
        return kernels.supply_after(self.voltage, self.target, float(self.watchdog_active), tau,
                                    fire, self.constants)  # fmt: skip

    def check_breakdown(self, thickness: float) -> bool:
        """Trip (latched, output to 0 V) if V / thickness exceeds the breakdown field."""
        self.set_kernel_state(kernels.breakdown(self.kernel_state(), thickness, self.constants))
        return self.tripped

    def trip(self, field: float, voltage: float) -> None:
        """Latch a breakdown trip at ``field`` [V/m] and output ``voltage`` [V]; output 0 V."""
        self.fault = trip_text(self.name, field, voltage, self.params.breakdown_field)
        self._trip = (field, voltage)
        self.voltage = 0.0

    # --- the plant's kernel state (deva_ros.physics.kernels) -------------------------------

    def kernel_state(self) -> kernels.SupplyState:
        """The supply's :class:`~deva_ros.physics.kernels.SupplyState`."""
        return kernels.SupplyState(self.voltage, self.target, self.last_command_time,
                                   float(self.watchdog_active), *self._trip)  # fmt: skip

    def set_kernel_state(self, s: kernels.SupplyState) -> None:
        """Take a kernel's new state back (a new trip is latched with its fault text)."""
        self.voltage, self.target, self.last_command_time = s.voltage, s.target, s.last
        self.watchdog_active = s.watchdog != 0.0
        if s.trip_field > 0.0 and not self.tripped:
            self.trip(s.trip_field, s.trip_voltage)

    def clear_fault(self) -> None:
        """Clear a latched trip; the output restarts from 0 V and waits for a new command."""
        self.reset()
