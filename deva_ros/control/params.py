"""The controller's parameter set: state observer, impedance law, DOB (MODEL.md §5-6).

Its modes (admissibility, observer, DOB variant) are enums whose names are the parameter's
values; the controller node adds how it runs in ROS (:mod:`deva_ros.node_params`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Self

from deva_ros.errors import ConfigError
from deva_ros.params import Validated, non_negative, param, positive
from deva_ros.physics.params import FilmParams


class Mode(enum.IntEnum):
    """A parameter whose values are its members' names in lower case; the kernels compare
    the members' integers (numba compiles IntEnum members)."""

    @classmethod
    def choices(cls) -> tuple[str, ...]:
        """The parameter's valid values, in declaration order."""
        return tuple(m.name.lower() for m in cls)

    @classmethod
    def of(cls, value: str) -> Self:
        """The member of a (validated) parameter value."""
        return cls[value.upper()]


def mode_param(default: Mode, description: str) -> Any:
    """A parameter whose values are the names of ``default``'s Enum (in lower case)."""
    return param(default.name.lower(), "", description, choices=type(default).choices())


class Admissibility(Mode):
    """How the law keeps the inputs u_i >= u_min (Eq 31-32, MODEL.md §5)."""

    CO_CONTRACTION = 0  # raise only the common mode S_c; Eq 28 stays exact
    STIFFNESS = 1  # raise S in the law (the paper's words)
    PAPER_SIGMA = 2  # Eq 32 as printed: u_i + sigma (positive feedback; reproduction only)


class ObserverMode(Mode):
    """The state observer (Eq 22-24, MODEL.md §5)."""

    KALMAN = 0  # steady-state Kalman gain on the augmented model
    LUENBERGER = 1  # pole placement
    OPEN_LOOP = 2  # gamma copied from Eq 14 driven by the measured delta
    EXACT = 3  # the plant's truth (offline analysis only)


class DobVariant(Mode):
    """The disturbance observer's known force (MODEL.md §6)."""

    MOMENTUM = 0  # the binding form
    PAPER_EQ38 = 1  # Eq 38 verbatim (counts the compensation twice)


@dataclass(frozen=True)
class ControllerParams(Validated):
    """State observer, impedance law with admissibility, disturbance observer (MODEL.md §5-6).

    ``films`` and ``mass`` are the controller's *model* of the plant; they equal the plant's
    defaults, and a scenario may make them differ (model mismatch, paper Fig 10).
    """

    control_rate_hz: float = param(
        1000.0, "Hz", "fixed controller rate (voltages held between)", low=1.0, high=100000.0
    )
    mass: float = positive(0.1, "kg", "model inertial load m (p = m delta', Eq 33)")
    S_d: float = non_negative(50.0, "N/m", "desired stiffness S_d (Eq 25)")
    b: float = non_negative(10.0, "N s/m", "desired damping b (Eq 25)")
    admissibility: str = mode_param(
        Admissibility.CO_CONTRACTION, "how inputs are kept >= u_min (Eq 31-32, MODEL.md §5)"
    )
    u_min: float = positive(1.0, "V^2", "minimum input u = V^2 (Eq 31); (1 V)^2 by default")
    v_max: float = positive(10000.0, "V", "largest voltage the controller commands")
    field_limit: float = positive(
        135e6, "V/m", "largest field V/t the controller commands (t: stretched thickness)"
    )
    travel_limit: float = positive(0.018, "m", "|delta_d| beyond this is refused (0 V)")
    dob_enabled: bool = param(False, "", "disturbance observer on (Eq 33-39)")
    dob_gain: float = positive(100.0, "1/s", "disturbance observer bandwidth L (Eq 37)")
    dob_variant: str = mode_param(
        DobVariant.MOMENTUM,
        "momentum: MODEL.md §6 (binding); paper_eq38: Eq 38 verbatim (counts F_dist twice)",
    )
    dob_predict: bool = param(
        True, "", "the law and the state observer use the DOB estimate predicted one period "
        "ahead (matches the continuous L/(s+L) DOB); false: the estimate of t_k held over the "
        "period, the observer blind to it",
    )  # fmt: skip
    observer: str = mode_param(
        ObserverMode.KALMAN,
        "kalman: steady-state Kalman gain (default: robust to model mismatch); luenberger: "
        "pole placement (fast exact-model convergence, fragile under mismatch); open_loop: "
        "gamma copy driven by measured delta (baseline); exact: plant truth (offline only)",
    )
    observer_bandwidth: float = positive(
        30.0, "1/s", "luenberger: slowest error pole; the others up to twice as fast"
    )
    position_noise: float = positive(1e-6, "m", "observer: position measurement noise std (R)")
    force_noise: float = positive(0.05, "N", "observer: process force noise std on delta''")
    gamma_noise: float = positive(0.05, "N", "observer: process noise std on each gamma")
    disturbance_noise: float = positive(
        1.0, "N", "observer: random-walk std of the unexplained force d (per sqrt(s))"
    )
    films: FilmParams = field(default_factory=FilmParams)

    def check(self) -> None:
        if self.travel_limit >= self.films.d:
            raise ConfigError(f"travel_limit: must be < d ({self.films.d:g} m)")
        if self.u_min >= self.v_max**2:
            raise ConfigError("u_min: must be < v_max^2")

    @property
    def period(self) -> float:
        """Control period T [s]."""
        return 1.0 / self.control_rate_hz
