"""The actuator plant: films, HV supplies, environment and sensors, integrated in time.

Output dynamics (Eq 21, MODEL.md §4):  m delta'' + F_ve(delta, gamma) + F_em(delta, V) = F_int,
viscoelastic state (Eq 14):            gamma' = A gamma + B Fin(delta).

The state [delta, delta', gamma1, gamma2] is advanced by a 3-stage, L-stable, stiffly accurate
SDIRK method of order 3 (Alexander 1977). Each stage reduces to one scalar Newton solve in delta,
because gamma and delta' are explicit in delta inside a stage. Dividing the stage equation by the
step makes m enter only as m / h^2, so m = 0 (the quasi-static, force-balanced case) is the same
code: the stage then solves F_int = F_ve + F_em exactly. The supplies are advanced exactly
(first-order response) per sub-step and interpolated linearly inside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError, SimulationError
from deva_ros.params import PlantParams
from deva_ros.physics.environment import Environment
from deva_ros.physics.films import FilmModel
from deva_ros.physics.sensors import Sensors
from deva_ros.physics.supply import HVSupply, Verdict

# Alexander's SDIRK3: gamma is the root of x^3 - 3x^2 + 3x/2 - 1/6 in (1/6, 1/2).
_G = 0.43586652150845899942
_C = (_G, (1.0 + _G) / 2.0, 1.0)
_A = (
    (),
    ((1.0 - _G) / 2.0,),
    (-(6.0 * _G**2 - 16.0 * _G + 1.0) / 4.0, (6.0 * _G**2 - 20.0 * _G + 5.0) / 4.0),
)
_NEWTON_MAX = 30  # Newton iterations per stage before giving up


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


@dataclass(frozen=True)
class Trajectory:
    """A run of :meth:`Plant.run`: one row per control period, after the step (SI units)."""

    t: NDArray[np.float64]
    delta: NDArray[np.float64]
    velocity: NDArray[np.float64]
    gamma: NDArray[np.float64]  # (n, 2)
    voltage: NDArray[np.float64]  # (n, 2)
    f_int: NDArray[np.float64]
    f_ve: NDArray[np.float64]
    f_em: NDArray[np.float64]
    measured_delta: NDArray[np.float64]
    measured_force: NDArray[np.float64]


class Plant:
    """The simulated actuator. ``command`` sets the supplies, ``step`` advances time."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self.films = FilmModel(params.films)
        self.environment = Environment(params.environment)
        self.sensors = Sensors(params.sensors)
        self.supplies = (HVSupply(params.supply, "supply1"), HVSupply(params.supply, "supply2"))
        self.reset()

    def reset(self) -> None:
        """Back to rest at initial_delta with relaxed films, supplies off, time 0."""
        self.t = 0.0
        self.delta = self.params.initial_delta
        self.velocity = 0.0
        self.gamma = list(self.films.relaxed_gamma(self.films.f_in(self.delta)))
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
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"{name}: must be finite, got {value!r}")
        if external_force is not None:
            self.f_input = external_force
            self._f_int = self.environment.force(self.delta, self.velocity, external_force)[0]
        if disturbance is not None:
            self.f_dist = disturbance

    def clear_faults(self) -> None:
        """Clear latched supply trips."""
        for supply in self.supplies:
            supply.clear_fault()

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
        n = max(1, math.ceil(dt * self.params.physics_rate_hz - 1e-9))
        h = dt / n
        t0 = self.t
        for i in range(1, n + 1):
            self._substep(h, t0 + i * h)
        return self.measure()

    def measure(self) -> Measurement:
        """The sensors' reading of the current state."""
        delta, force = self.sensors.measure(self.delta, self._f_int)
        return Measurement(self.t, delta, force)

    def run(
        self,
        dt: float,
        commands: NDArray[np.float64],
        external_force: NDArray[np.float64] | None = None,
        disturbance: NDArray[np.float64] | None = None,
    ) -> Trajectory:
        """Batch form: apply commands[k] (shape (n, 2), V) for step k of length dt [s]."""
        commands = np.asarray(commands, dtype=float)
        n = len(commands)
        f_ext = np.zeros(n) if external_force is None else np.asarray(external_force, float)
        f_dist = np.zeros(n) if disturbance is None else np.asarray(disturbance, float)
        rows = np.empty((n, 10))
        meas = np.empty((n, 2))
        for k in range(n):
            m = self.step(dt, (commands[k, 0], commands[k, 1]), f_ext[k], f_dist[k])
            s = self.state
            rows[k] = (s.t, s.delta, s.velocity, *s.gamma, *s.voltage, s.f_int, s.f_ve, s.f_em)
            meas[k] = (m.delta, m.force)
        return Trajectory(
            t=rows[:, 0], delta=rows[:, 1], velocity=rows[:, 2], gamma=rows[:, 3:5],
            voltage=rows[:, 5:7], f_int=rows[:, 7], f_ve=rows[:, 8], f_em=rows[:, 9],
            measured_delta=meas[:, 0], measured_force=meas[:, 1],
        )  # fmt: skip

    @property
    def state(self) -> PlantState:
        """Ground truth now."""
        films = self.films
        v1, v2 = (s.voltage for s in self.supplies)
        fin = films.f_in(self.delta)
        return PlantState(
            t=self.t,
            delta=self.delta,
            velocity=self.velocity,
            gamma=(self.gamma[0], self.gamma[1]),
            voltage=(v1, v2),
            command=(self.supplies[0].target, self.supplies[1].target),
            f_int=self._f_int,
            f_ve=films.f_ve(self.gamma[0], self.gamma[1], fin),
            f_em=films.f_em(self.delta, v1 * v1, v2 * v2),
            field=(
                v1 / films.thickness(films.d + self.delta),
                v2 / films.thickness(films.d - self.delta),
            ),
            watchdog=(self.supplies[0].watchdog_active, self.supplies[1].watchdog_active),
            faults=tuple(s.fault for s in self.supplies if s.fault),
        )

    # --- integrator ------------------------------------------------------------------------

    def _substep(self, h: float, t_end: float) -> None:
        """One SDIRK3 step of length h [s] ending at t_end."""
        s1, s2 = self.supplies
        va = s1.advance(h, t_end, _C)
        vb = s2.advance(h, t_end, _C)
        x0 = (self.delta, self.velocity, self.gamma[0], self.gamma[1])
        slopes: list[tuple[float, ...]] = []
        x = x0
        hg = h * _G
        for i in range(3):
            r = list(x0)
            for a, k in zip(_A[i], slopes, strict=True):
                for j in range(4):
                    r[j] += h * a * k[j]
            u1, u2 = va[i] * va[i], vb[i] * vb[i]
            x = self._solve_stage(r, hg, u1, u2, x[0])
            slopes.append(tuple((xj - rj) / hg for xj, rj in zip(x, r, strict=True)))
        self.delta, self.velocity, g1, g2 = x
        self.gamma = [g1, g2]
        self.t = t_end
        self._f_int = self.environment.force(self.delta, self.velocity, self.f_input)[0]
        d = self.films.d
        s1.check_breakdown(self.films.thickness(d + self.delta))
        s2.check_breakdown(self.films.thickness(d - self.delta))

    def _solve_stage(
        self, r: list[float], hg: float, u1: float, u2: float, guess: float
    ) -> tuple[float, float, float, float]:
        """Solve X = r + hg f(X) for X = (delta, velocity, gamma1, gamma2) by Newton in delta.

        Inside the stage  gamma_k = (r_gk + hg B_k Fin) / (1 + hg v_k),  w = (delta - r_d) / hg,
        and the residual  m (delta - r_d - hg r_w) / hg^2 - F(delta) = 0  with the net force
        F = F_int + F_dist - F_ve - F_em.
        """
        films, env = self.films, self.environment
        m = self.params.mass
        (b1, b2), (v1, v2) = films.B, films.v_rates
        q1, q2 = 1.0 / (1.0 + hg * v1), 1.0 / (1.0 + hg * v2)
        rd, rw, rg1, rg2 = r
        alpha_u = films.alpha * (u1 + u2)
        f_em0 = films.alpha * films.d * (u2 - u1)
        inertia = m / (hg * hg)
        delta = guess
        for _ in range(_NEWTON_MAX):
            fin, kin = films.f_in_with_slope(delta)
            g1 = (rg1 + hg * b1 * fin) * q1
            g2 = (rg2 + hg * b2 * fin) * q2
            w = (delta - rd) / hg
            f_int, k_int, c_int = env.force(delta, w, self.f_input)
            net = f_int + self.f_dist - (g1 + g2 + films.D * fin) - (f_em0 - delta * alpha_u)
            residual = inertia * (delta - rd - hg * rw) - net
            slope_ve = hg * (b1 * q1 + b2 * q2) * kin + films.D * kin
            jac = inertia - (k_int + c_int / hg - slope_ve + alpha_u)
            step = residual / jac
            delta -= step
            if abs(step) <= 1e-15 + 1e-13 * abs(delta):
                break
        else:
            raise SimulationError(f"implicit stage did not converge at t = {self.t:.6f} s")
        fin -= kin * step  # Fin at the converged delta, to O(step^2)
        g1 = (rg1 + hg * b1 * fin) * q1
        g2 = (rg2 + hg * b2 * fin) * q2
        return delta, (delta - rd) / hg, g1, g2
