"""N independent plants advanced together, vectorised over N with numpy.

Same model and integrator as :class:`deva_ros.physics.plant.Plant` (SDIRK3 sub-steps at the
physics rate, Newton in delta per stage, exact supply response at the stage times), written
on arrays of shape (N,): every member may have its own film constants, mass and supply limits.
The force laws are the very kernels of ``deva_ros.physics.kernels`` applied to arrays.

Supported: what a closed loop at a fixed control rate needs, i.e. commands every period
(the watchdog never fires: the period must be shorter than the watchdog timeout), ideal
sensors, no contact wall; breakdown trips are latched per member. Anything else raises
ConfigError (use the scalar Plant).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError, SimulationError
from deva_ros.params import PlantParams, SensorParams
from deva_ros.physics import kernels
from deva_ros.physics.films import FilmModel
from deva_ros.physics.plant import sub_steps

Arr = NDArray[np.float64]


def _py(fn):  # type: ignore[no-untyped-def]
    """The Python function behind a (possibly numba-compiled) kernel: it takes arrays."""
    return getattr(fn, "py_func", fn)


_f_qs_slope = _py(kernels.f_qs_slope)
_f_qs = _py(kernels.f_qs)


def f_in_slope(delta: Arr, film: tuple[Arr, ...]) -> tuple[Arr, Arr]:
    """Fin(delta) [N] and dFin/ddelta [N/m] element-wise (kernels.f_in_slope on arrays)."""
    f1, k1 = _f_qs_slope(film[0] + delta, film)
    f2, k2 = _f_qs_slope(film[0] - delta, film)
    return f1 - f2, k1 + k2


def f_in(delta: Arr, film: tuple[Arr, ...]) -> Arr:
    """Fin(delta) [N] element-wise."""
    return _f_qs(film[0] + delta, film) - _f_qs(film[0] - delta, film)


def thickness(x: Arr, film: tuple[Arr, ...]) -> Arr:
    """Stretched film thickness [m] at cone height x, element-wise."""
    return _py(kernels.thickness)(x, film)


def stack_constants(rows: Sequence[tuple[float, ...]]) -> tuple[Arr, ...]:
    """Per-member constant tuples -> one tuple (of the same named type) of (N,) arrays."""
    columns = tuple(np.array(column, dtype=float) for column in zip(*rows, strict=True))
    kind = type(rows[0])
    return kind(*columns) if hasattr(kind, "_fields") else columns


def check_supported(p: PlantParams, period: float) -> None:
    """Raise ConfigError if the batch plant cannot reproduce a scalar plant for ``p``."""
    if p.environment.contact_enabled:
        raise ConfigError("batch: the contact wall is not supported (use the scalar Plant)")
    if p.sensors != SensorParams(seed=p.sensors.seed):
        raise ConfigError("batch: only ideal sensors (no noise, no quantisation) are supported")
    if p.supply.watchdog_enabled and period >= p.supply.watchdog_timeout:
        raise ConfigError("batch: the control period must be shorter than the watchdog timeout")


class BatchPlant:
    """N plants; state arrays of shape (N,): delta [m], velocity [m/s], gamma1/2 [N],
    voltage1/2 and target1/2 [V], tripped (bool)."""

    def __init__(self, params: Sequence[PlantParams], period: float) -> None:
        if not params:
            raise ConfigError("batch: at least one plant")
        rates = {p.physics_rate_hz for p in params}
        if len(rates) != 1:
            raise ConfigError("batch: all members need the same physics_rate_hz")
        for p in params:
            check_supported(p, period)
        self.params = list(params)
        self.n = len(params)
        self.films = [FilmModel(p.films) for p in params]
        self.film = stack_constants([f.constants for f in self.films])
        sup = [p.supply for p in params]
        decay = np.array([2.0 * math.pi * s.bandwidth_hz for s in sup])
        slew = np.array([s.slew_rate for s in sup])
        self._sup = (decay, slew, slew / decay)
        self._v_max = np.array([s.v_max for s in sup])
        self._check = np.array([s.breakdown_check for s in sup])
        self._field = np.array([s.breakdown_field for s in sup])
        self.mass = np.array([p.mass for p in params])
        self.f_const = np.array([p.environment.external_force for p in params])
        self.physics_rate_hz = rates.pop()
        self.reset()

    def reset(self) -> None:
        """All members at rest at their initial_delta, relaxed films, supplies off, t = 0."""
        n = self.n
        self.t = 0.0
        self.delta = np.array([p.initial_delta for p in self.params])
        self.velocity = np.zeros(n)
        fin = f_in(self.delta, self.film)
        b1, b2, v1, v2 = self.film[12:16]
        self.gamma1, self.gamma2 = b1 * fin / v1, b2 * fin / v2
        self.voltage1, self.voltage2 = np.zeros(n), np.zeros(n)
        self.target1, self.target2 = np.zeros(n), np.zeros(n)
        self.tripped1, self.tripped2 = np.zeros(n, bool), np.zeros(n, bool)
        self.f_input = np.zeros(n)
        self.f_dist = np.zeros(n)

    @property
    def f_int(self) -> Arr:
        """Interaction force F_int [N] (what the load cell reads)."""
        return self.f_const + self.f_input

    def command(self, v1: Arr, v2: Arr) -> None:
        """Set the supply targets [V] (clamped to [0, v_max]; tripped supplies ignore it)."""
        self.target1 = np.where(self.tripped1, self.target1, np.clip(v1, 0.0, self._v_max))
        self.target2 = np.where(self.tripped2, self.target2, np.clip(v2, 0.0, self._v_max))

    def step(self, dt: float) -> None:
        """Advance every member by dt [s] in sub-steps at the physics rate."""
        n = sub_steps(dt, self.physics_rate_hz)
        h, t0 = dt / n, self.t
        for i in range(1, n + 1):
            self._substep(h)
            self.t = t0 + i * h

    # --- integrator ------------------------------------------------------------------------

    def _stage_voltages(self, v0: Arr, target: Arr, tripped: Arr, h: float) -> list[Arr]:
        """Supply outputs [V] at the SDIRK stage times (kernels.supply_response on arrays)."""
        decay, slew, band = self._sup
        error = target - v0
        excess = np.abs(error) - band
        t_slew = np.maximum(excess, 0.0) / slew
        limited = excess > 0.0  # beyond the linear band: slewing first
        tail = np.where(limited, np.copysign(band, error), error)  # (the same at every stage)
        out = []
        for c in kernels.C:
            tau = c * h
            linear = target - tail * np.exp(-decay * np.maximum(tau - t_slew, 0.0))
            slewing = v0 + np.copysign(slew * tau, error)
            v = np.where(limited & (tau <= t_slew), slewing, linear)
            out.append(np.where(tripped, 0.0, v))
        return out

    def _substep(self, h: float) -> None:
        """One SDIRK3 step of length h [s] for all members (kernels.sdirk_step on arrays)."""
        va = self._stage_voltages(self.voltage1, self.target1, self.tripped1, h)
        vb = self._stage_voltages(self.voltage2, self.target2, self.tripped2, h)
        self.voltage1, self.voltage2 = va[2], vb[2]
        hg = h * kernels.G
        x0 = (self.delta, self.velocity, self.gamma1, self.gamma2)
        X = self._solve_stage(x0, hg, va[0] * va[0], vb[0] * vb[0], x0[0])
        k1 = [(X[j] - x0[j]) / hg for j in range(4)]
        a = h * kernels.A21
        r = tuple(x0[j] + a * k1[j] for j in range(4))
        Y = self._solve_stage(r, hg, va[1] * va[1], vb[1] * vb[1], X[0])
        k2 = [(Y[j] - r[j]) / hg for j in range(4)]
        a, b = h * kernels.A31, h * kernels.A32
        r = tuple(x0[j] + a * k1[j] + b * k2[j] for j in range(4))
        self.delta, self.velocity, self.gamma1, self.gamma2 = self._solve_stage(
            r, hg, va[2] * va[2], vb[2] * vb[2], Y[0]
        )
        self._check_breakdown()

    def _solve_stage(
        self, r: tuple[Arr, ...], hg: float, u1: Arr, u2: Arr, guess: Arr
    ) -> tuple[Arr, Arr, Arr, Arr]:
        """kernels.solve_stage on arrays: Newton in delta until every member has converged."""
        film = self.film
        D, b1, b2, v1, v2, alpha = film[11:17]
        q1, q2 = 1.0 / (1.0 + hg * v1), 1.0 / (1.0 + hg * v2)
        rd, rw, rg1, rg2 = r
        alpha_u = alpha * (u1 + u2)
        f_em0 = film[17] * (u2 - u1)
        inertia = self.mass / (hg * hg)
        f_net = self.f_int + self.f_dist
        slope_q = hg * (b1 * q1 + b2 * q2)
        delta = guess
        for _ in range(kernels.NEWTON_MAX):
            fin, kin = f_in_slope(delta, film)
            g1 = (rg1 + hg * b1 * fin) * q1
            g2 = (rg2 + hg * b2 * fin) * q2
            net = f_net - (g1 + g2 + D * fin) - (f_em0 - delta * alpha_u)
            residual = inertia * (delta - rd - hg * rw) - net
            jac = inertia - (alpha_u - (slope_q * kin + D * kin))
            step = residual / jac
            delta = delta - step
            if np.all(np.abs(step) <= 1e-15 + 1e-13 * np.abs(delta)):
                break
        else:
            raise SimulationError(f"batch: implicit stage did not converge at t = {self.t:.6f} s")
        fin = fin - kin * step
        g1 = (rg1 + hg * b1 * fin) * q1
        g2 = (rg2 + hg * b2 * fin) * q2
        return delta, (delta - rd) / hg, g1, g2

    def _check_breakdown(self) -> None:
        """Latch a trip (output 0 V) where V / t exceeds the breakdown field."""
        d = self.film[0]
        for i, x in ((1, d + self.delta), (2, d - self.delta)):
            v = getattr(self, f"voltage{i}")
            trip = self._check & (v / thickness(x, self.film) > self._field)
            tripped = getattr(self, f"tripped{i}") | trip
            setattr(self, f"tripped{i}", tripped)
            setattr(self, f"voltage{i}", np.where(tripped, 0.0, v))
