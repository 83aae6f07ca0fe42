"""The high-voltage supply of one film (MODEL.md §8; not in the paper).

Output limited to [0, v_max], first-order response, slew-rate limit, a command watchdog that
ramps the output to 0 V when commands stop, and a latched breakdown trip.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

from deva_ros.params import SupplyParams
from deva_ros.physics import kernels
from deva_ros.physics.jit import kernel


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


class HVSupply:
    """One supply: set commands with :meth:`command`, advance time with :meth:`advance`."""

    def __init__(self, params: SupplyParams, name: str = "supply") -> None:
        self.params = params
        self.name = name
        self._decay = 2.0 * math.pi * params.bandwidth_hz  # 1/s
        self.reset()

    def reset(self) -> None:
        """Output 0 V, no command yet (so the watchdog holds 0 V), no fault."""
        self.voltage = 0.0  # V, actual output
        self.target = 0.0  # V, last valid command after clamping
        self.last_command_time = -math.inf  # s
        self.watchdog_active = self.params.watchdog_enabled
        self.fault = ""  # non-empty while tripped (latched)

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
        verdict = Verdict.CLAMPED if value > self.params.v_max else Verdict.ACCEPTED
        self.target = min(value, self.params.v_max)
        self.last_command_time = t
        self.watchdog_active = False
        return verdict

    def advance(
        self, h: float, t_end: float, fractions: tuple[float, ...] = ()
    ) -> tuple[float, ...]:
        """Advance the output by h [s] to time t_end [s].

        Returns the output [V] at the times t_end - h + f h for each f in ``fractions``
        (exact, for the integrator's stages); the new output is ``self.voltage``.
        """
        p = self.params
        if self.tripped:
            self.voltage = 0.0
            return tuple(0.0 for _ in fractions)
        fire = math.inf  # time into the step at which the watchdog fires
        if p.watchdog_enabled and not self.watchdog_active:
            fire = max(0.0, self.last_command_time + p.watchdog_timeout - (t_end - h))
        out = tuple(self._after(f * h, fire) for f in fractions)
        self.voltage = self._after(h, fire)
        if fire < h:
            self.watchdog_active = True
        return out

    def _after(self, tau: float, fire: float) -> float:
        """Output after tau [s]: the response, then the ramp once the watchdog fires (the
        plant's kernel)."""
        return kernels.supply_after(self.voltage, self.target, float(self.watchdog_active), tau,
                                    fire, self.kernel_constants())  # fmt: skip

    def check_breakdown(self, thickness: float) -> bool:
        """Trip (latched, output to 0 V) if V / thickness exceeds the breakdown field."""
        if self.tripped:
            return True
        field = kernels.breakdown(self.voltage, thickness, self.kernel_constants())
        if field:
            self.trip(field, self.voltage)
        return self.tripped

    def trip(self, field: float, voltage: float) -> None:
        """Latch a breakdown trip at ``field`` [V/m] and output ``voltage`` [V]; output 0 V."""
        self.fault = (
            f"{self.name}: breakdown, field {field / 1e6:.1f} MV/m > "
            f"{self.params.breakdown_field / 1e6:.1f} MV/m at {voltage:.0f} V"
        )
        self.voltage = 0.0

    # --- the plant's kernel (deva_ros.physics.kernels) ------------------------------------

    def kernel_constants(self) -> tuple[float, ...]:
        """SUP of the kernels: rates, limits and switches as floats."""
        p = self.params
        return (
            self._decay, p.slew_rate, p.slew_rate / self._decay, float(p.watchdog_enabled),
            p.watchdog_timeout, min(p.watchdog_ramp_rate, p.slew_rate),
            float(p.breakdown_check), p.breakdown_field,
        )  # fmt: skip

    def kernel_state(self) -> tuple[float, float, float, float, float]:
        """(voltage, target, last command time, watchdog active, tripped) as floats."""
        return (self.voltage, self.target, self.last_command_time,
                float(self.watchdog_active), float(self.tripped))  # fmt: skip

    def set_kernel_state(self, voltage: float, watchdog: float, trip: tuple[float, float]) -> None:
        """Take the kernel's output back: voltage [V], watchdog flag, a new trip's
        (field [V/m], voltage [V]) or (0, 0)."""
        self.voltage = voltage
        self.watchdog_active = watchdog != 0.0
        if trip[0] > 0.0:
            self.trip(*trip)

    def clear_fault(self) -> None:
        """Clear a latched trip; the output restarts from 0 V and waits for a new command."""
        self.fault = ""
        self.target = 0.0
        self.voltage = 0.0
        self.last_command_time = -math.inf
        self.watchdog_active = self.params.watchdog_enabled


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
    constants = HVSupply(params).kernel_constants()
    for i in range(commands.shape[1]):
        _series(commands[:, i], out[:, i], h, params.v_max, constants)
    return out


@kernel
def _series(commands: NDArray[np.float64], out: NDArray[np.float64], h: float, v_max: float,
            sup: tuple[float, ...]) -> None:  # fmt: skip
    """One supply over ``commands`` (see output_series), writing ``out`` in place."""
    v, target, last, active = 0.0, 0.0, -math.inf, sup[3]  # HVSupply.reset
    for j in range(commands.shape[0]):
        out[j] = v
        c = commands[j]
        t = j * h
        if math.isfinite(c) and c >= 0.0:  # HVSupply.command
            target, last, active = min(c, v_max), t, 0.0
        t_end = (j + 1) * h
        v, active = kernels.supply_stages(h, t_end, (v, target, last, active, 0.0), sup)[2:]
