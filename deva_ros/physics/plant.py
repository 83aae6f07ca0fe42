"""The actuator plant: films, HV supplies, environment and sensors, integrated in time.

Output dynamics (Eq 21, MODEL.md §4):  m delta'' + F_ve(delta, gamma) + F_em(delta, V) = F_int,
viscoelastic state (Eq 14):            gamma' = A gamma + B Fin(delta).

The state [delta, delta', gamma1, gamma2] is advanced by a 3-stage, L-stable, stiffly accurate
SDIRK method of order 3 (Alexander 1977). Each stage reduces to one scalar Newton solve in delta,
because gamma and delta' are explicit in delta inside a stage. Dividing the stage equation by the
step makes m enter only as m / h^2, so m = 0 (the quasi-static, force-balanced case) is the same
code: the stage then solves F_int = F_ve + F_em exactly. The supplies are advanced exactly
(first-order response) per sub-step and evaluated exactly at the stage times. The arithmetic
is in ``deva_ros.physics.kernels`` (pure floats, compiled by numba when it is installed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from deva_ros.errors import ConfigError, SimulationError
from deva_ros.physics import kernels
from deva_ros.physics.environment import Environment
from deva_ros.physics.films import FilmModel
from deva_ros.physics.jit import direct
from deva_ros.physics.params import PlantParams
from deva_ros.physics.sensors import Sensors
from deva_ros.physics.supply import HVSupply, Verdict, trip_text

FORCE_LIMIT = 1e4  # N: an input force beyond this (far beyond any load of a DE film) is refused
SUPPLY_NAMES = ("supply1", "supply2")
_advance, _truth = direct(kernels.advance), direct(kernels.truth)  # the per-period calls


@dataclass(frozen=True)
class Measurement:
    """What the sensors report: time [s], position delta [m], load-cell force F_int [N]."""

    t: float
    delta: float
    force: float


@dataclass(frozen=True)
class PlantState:
    """Ground truth of the plant at time t (SI units)."""

    t: float
    delta: float  # m
    velocity: float  # m/s
    gamma: tuple[float, float]  # N, viscoelastic internal state
    voltage: tuple[float, float]  # V, supply outputs V1, V2
    command: tuple[float, float]  # V, last valid (clamped) commands
    f_int: float  # N, interaction force
    f_ve: float  # N, viscoelastic force
    f_em: float  # N, electric force (Eq 20)
    field: tuple[float, float]  # V/m, electric field V_i / t_i in each film
    watchdog: tuple[bool, bool]  # watchdog holding each supply at / ramping to 0 V
    faults: tuple[str, ...]  # latched supply faults (empty when healthy)

    @classmethod
    def of(
        cls, t: float, v: kernels.Truth, s1: kernels.SupplyState, s2: kernels.SupplyState,
        breakdown_field: float,
    ) -> PlantState:  # fmt: skip
        """The state at t [s] from the kernels' truth and supply states (the supplies'
        breakdown field [V/m] for the fault texts)."""
        faults = tuple(
            trip_text(name, s.trip_field, s.trip_voltage, breakdown_field)
            for name, s in zip(SUPPLY_NAMES, (s1, s2), strict=True) if s.trip_field > 0.0
        )  # fmt: skip
        return cls(
            t=t, delta=v.delta, velocity=v.delta_dot, gamma=(v.gamma1, v.gamma2),
            voltage=(v.V1, v.V2), command=(s1.target, s2.target), f_int=v.F_int, f_ve=v.F_ve,
            f_em=v.F_em, field=(v.E1, v.E2), watchdog=(s1.watchdog != 0.0, s2.watchdog != 0.0),
            faults=faults,
        )  # fmt: skip


class Plant:
    """The simulated actuator. ``command`` sets the supplies, ``step`` advances time."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self.films = FilmModel(params.films)
        self.environment = Environment(params.environment)
        self.sensors = Sensors(params.sensors)
        self.supplies = tuple(HVSupply(params.supply, name) for name in SUPPLY_NAMES)
        self.reset()

    def reset(self) -> None:
        """Back to rest at initial_delta with relaxed films, supplies off, time 0."""
        self.t = 0.0
        self.delta = self.params.initial_delta
        self.velocity = 0.0
        c = self.films.constants  # at rest: the scalar kernels FilmModel calls
        self.gamma = list(kernels.relaxed_gamma(kernels.f_in(self.delta, c), c))
        self.f_input = 0.0
        self.f_dist = 0.0
        for supply in self.supplies:
            supply.reset()
        self.sensors.reset()
        self._f_int = self.environment.force(self.delta, 0.0, 0.0)[0]

    # --- inputs ----------------------------------------------------------------------------

    def command(self, v1: float, v2: float) -> tuple[Verdict, Verdict]:
        """Command the two supplies [V] at the current time; see :class:`Verdict`."""
        return (self.supplies[0].command(v1, self.t), self.supplies[1].command(v2, self.t))

    def set_inputs(
        self, external_force: float | None = None, disturbance: float | None = None
    ) -> None:
        """Set the forces held from now on (None keeps the current one).

        ``external_force`` [N] is part of F_int (the load cell sees it); ``disturbance`` [N]
        also acts on the output but is not measured (an unmodelled force, for DOB studies).
        """
        for name, value in (("external_force", external_force), ("disturbance", disturbance)):
            if value is not None and not abs(value) <= FORCE_LIMIT:
                raise ConfigError(f"{name}: must be finite and within +-{FORCE_LIMIT:g} N, "
                                  f"got {value!r}")  # fmt: skip
        if external_force is not None:
            self.f_input = float(external_force)
            self._f_int = self.environment.force(self.delta, self.velocity, external_force)[0]
        if disturbance is not None:
            self.f_dist = float(disturbance)

    def clear_faults(self) -> None:
        """Clear latched supply trips."""
        for supply in self.supplies:
            supply.clear_fault()

    def load_kernels(self, dt: float) -> None:
        """Run every compiled kernel a period uses once (a command, a step of dt [s], the
        state), then reset: a real-time loop calls it before its first period, since loading
        a kernel from numba's cache takes milliseconds and compiling one far more (the first
        command alone: about 4 ms and 140 ms)."""
        self.command(0.0, 0.0)
        self.step(dt, external_force=0.0)
        _ = self.state
        self.reset()

    # --- time ------------------------------------------------------------------------------

    def step(
        self,
        dt: float,
        command: tuple[float, float] | None = None,
        external_force: float | None = None,
        disturbance: float | None = None,
    ) -> Measurement:
        """Optionally command the supplies and set the inputs (None keeps the current ones),
        then advance by dt [s]; return the measurement at the end of the step."""
        if not dt > 0.0 or not math.isfinite(dt):
            raise ConfigError(f"dt: must be a positive finite time, got {dt!r}")
        if command is not None:
            self.command(*command)
        self.set_inputs(external_force, disturbance)
        n = sub_steps(dt, self.params.physics_rate_hz)
        self._advance(n, dt / n)
        return self.measure()

    def measure(self) -> Measurement:
        """The sensors' reading of the current state."""
        delta, force = self.sensors.measure(self.delta, self._f_int)
        return Measurement(self.t, delta, force)

    @property
    def state(self) -> PlantState:
        """Ground truth now."""
        s1, s2 = (s.state for s in self.supplies)
        v = _truth(self.x, self._f_int, s1, s2, self.films.constants)
        return PlantState.of(self.t, v, s1, s2, self.params.supply.breakdown_field)

    @property
    def x(self) -> kernels.PlantX:
        """The integrator's state (delta, delta', gamma1, gamma2)."""
        return kernels.PlantX(self.delta, self.velocity, self.gamma[0], self.gamma[1])

    # --- integrator ------------------------------------------------------------------------

    def _advance(self, n: int, h: float) -> None:
        """n SDIRK3 sub-steps of h [s] (kernels.advance), then the state is taken back."""
        s1, s2 = self.supplies
        y = _advance(
            n, h, self.t, self.x,
            s1.state, s2.state, self.params.mass, self.f_input, self.f_dist,
            self.films.constants, self.environment.constants, s1.constants,
        )  # fmt: skip
        self.t, self.delta, self.velocity = y.t, y.x.delta, y.x.velocity
        self.gamma = [y.x.gamma1, y.x.gamma2]
        s1.state, s2.state, self._f_int = y.s1, y.s2, y.f_int
        if not y.ok:
            raise SimulationError(f"implicit stage did not converge at t = {self.t:.6f} s")


def sub_steps(dt: float, physics_rate_hz: float) -> int:
    """Sub-steps of a step of dt [s] at the physics rate: the fewest, at least one, of at
    most 1 / rate each."""
    return max(1, math.ceil(dt * physics_rate_hz - 1e-9))
