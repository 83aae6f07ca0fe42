"""The plant's parameter sets: films, HV supplies, environment, sensors (MODEL.md §1-4, §8).

The plant node adds how it runs in ROS (:mod:`deva_ros.node_params`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from deva_ros.errors import ConfigError
from deva_ros.params import Validated, non_negative, param, positive

EPS_0 = 8.85e-12  # F/m, vacuum permittivity as the paper rounds it


@dataclass(frozen=True)
class FilmParams(Validated):
    """Geometry and material of the two identical conical VHB films (MODEL.md §1)."""

    r_M: float = positive(0.040, "m", "ring inner radius r_M")
    r_m: float = positive(0.012, "m", "platform outer radius r_m")
    d: float = positive(0.020, "m", "half ring spacing d; x = d is the OFF-state cone height")
    t0: float = positive(1.5e-3, "m", "undeformed VHB thickness t0")
    lambda_p: float = param(4.0, "1", "equibiaxial pre-stretch lambda_p", low=1.0)
    lambda_r: float = param(1.6, "1", "residual stretch (permanent set) lambda_r", low=1.0)
    eps_r: float = param(4.5, "1", "relative permittivity (eps = eps_r * 8.85e-12 F/m)", low=1.0)
    chi: float = positive(0.6, "1", "Maxwell-force correction chi (Eq 2)")
    C1: float = non_negative(30488.0, "Pa", "Yeoh constant C1 (Eq 6)")
    C2: float = param(151.0, "Pa", "Yeoh constant C2 (Eq 6)")
    C3: float = param(8.0, "Pa", "Yeoh constant C3 (Eq 6)")
    xi: float = positive(0.93, "1", "quasi-static correction xi (Eq 6)")
    c0: float = positive(0.83, "1", "relaxation coefficient c0 = g(inf) (Eq 4)", high=1.0)
    c1: float = param(0.22, "1", "relaxation coefficient c1 (Eq 4)")
    c2: float = param(-0.05, "1", "relaxation coefficient c2 = 1 - c0 - c1 (Eq 4)")
    v1: float = positive(4.30, "1/s", "relaxation rate v1 (Eq 4)")
    v2: float = positive(0.70, "1/s", "relaxation rate v2 (Eq 4)")

    def check(self) -> None:
        if self.r_m >= self.r_M:
            raise ConfigError(f"r_m: must be < r_M ({self.r_M:g} m), got {self.r_m:g}")
        total = self.c0 + self.c1 + self.c2
        if abs(total - 1.0) > 1e-9:
            raise ConfigError(f"c2: c0 + c1 + c2 must equal 1 (g(0) = 1), got {total:.12g}")
        if self.C1 + self.C2 <= 0:
            raise ConfigError("C1: C1 + C2 must be > 0 (positive small-strain stiffness)")

    @property
    def volume(self) -> float:
        """Film volume v = pi (r_M^2 - r_m^2) t0 / lambda_p^2 [m^3]."""
        return math.pi * (self.r_M**2 - self.r_m**2) * self.t0 / self.lambda_p**2

    @property
    def eps(self) -> float:
        """Permittivity eps [F/m]."""
        return self.eps_r * EPS_0

    @property
    def alpha(self) -> float:
        """alpha = chi pi^2 (r_M + r_m)^2 eps / v [N/(m V^2)] (Eq 11)."""
        return self.chi * math.pi**2 * (self.r_M + self.r_m) ** 2 * self.eps / self.volume


@dataclass(frozen=True)
class SupplyParams(Validated):
    """One high-voltage supply per film (MODEL.md §8); both supplies share these settings."""

    v_max: float = positive(10000.0, "V", "output limit; commands are clamped to [0, v_max]")
    bandwidth_hz: float = positive(500.0, "Hz", "first-order response corner frequency")
    slew_rate: float = positive(2.0e6, "V/s", "output slew-rate limit")
    watchdog_enabled: bool = param(True, "", "ramp to 0 V when commands stop arriving")
    watchdog_timeout: float = positive(0.05, "s", "command age that triggers the watchdog")
    watchdog_ramp_rate: float = positive(5.0e4, "V/s", "ramp-down rate once the watchdog fires")
    breakdown_check: bool = param(True, "", "trip a supply when V/t exceeds the breakdown field")
    breakdown_field: float = positive(150e6, "V/m", "breakdown field of pre-stretched VHB")


@dataclass(frozen=True)
class EnvironmentParams(Validated):
    """Interaction force F_int = external force + optional one-sided contact spring/damper."""

    external_force: float = param(0.0, "N", "constant externally applied force (+ pushes delta+)")
    contact_enabled: bool = param(False, "", "enable the contact wall")
    wall_position: float = param(0.01, "m", "wall position in delta")
    wall_side: str = param(
        "positive", "", "side of the wall that blocks", choices=("positive", "negative")
    )
    wall_stiffness: float = non_negative(1000.0, "N/m", "contact stiffness")
    wall_damping: float = non_negative(0.0, "N s/m", "contact damping (only while in contact)")


@dataclass(frozen=True)
class SensorParams(Validated):
    """Position encoder and load cell: quantisation and white noise, off by default."""

    position_resolution: float = non_negative(0.0, "m", "encoder step (0 = ideal)")
    position_noise: float = non_negative(0.0, "m", "position noise standard deviation")
    force_resolution: float = non_negative(0.0, "N", "load-cell step (0 = ideal)")
    force_noise: float = non_negative(0.0, "N", "load-cell noise standard deviation")
    seed: int = param(0, "", "seed of the noise generator", low=0)


@dataclass(frozen=True)
class PlantParams(Validated):
    """Everything the plant simulation needs (MODEL.md §1-4, §8)."""

    mass: float = non_negative(0.1, "kg", "inertial load m on the output (0 = quasi-static)")
    physics_rate_hz: float = param(5000.0, "Hz", "integrator sub-step rate", low=10.0)
    initial_delta: float = param(0.0, "m", "initial output position (films relaxed there)")
    films: FilmParams = field(default_factory=FilmParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def check(self) -> None:
        if abs(self.initial_delta) >= self.films.d:
            raise ConfigError(f"initial_delta: must be inside (-d, d), got {self.initial_delta:g}")
