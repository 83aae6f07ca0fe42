"""Batch mode: N closed loops (plant + controller) advanced together, vectorised over N.

The members share the timing and the profiles of one scenario (duration, control and physics
rates, reference, impedance and force profiles) and may differ in every plant and controller
model parameter: a parameter sweep, or a Monte-Carlo study over model uncertainty::

    members = perturbed(load_scenario("fig10"), n=1000, spread=0.1, seed=1)
    result = run_batch(members, record_every=10)
    result.delta  # (periods / 10, 1000) m, the true output of each member at t_k

Each period does what :class:`deva_ros.sim.closed_loop.ClosedLoop` does with one Plant and one
Controller (measure, observer predict + correct, DOB, impedance law with the co-contraction
raise, zero-order hold), on arrays of shape (N,); ``test/test_batch.py`` checks that the result
equals N scalar runs. Supported controller settings: observer ``kalman`` or ``luenberger``,
admissibility ``co_contraction``, DOB off or ``momentum``; plants as in
:mod:`deva_ros.physics.batch`. Others raise ConfigError (use ``run_closed_loop``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.controller import MAX_GAP
from deva_ros.control.observer import GAIN_INTERVALS, StateObserver
from deva_ros.errors import ConfigError, SimulationError
from deva_ros.params import ControllerParams
from deva_ros.physics.batch import BatchPlant, f_in, stack_constants, thickness
from deva_ros.physics.films import FilmModel
from deva_ros.scenarios import ClosedLoopScenario
from deva_ros.sim.closed_loop import scenario_inputs

Arr = NDArray[np.float64]
SHARED = ("duration", "delta_d", "S_d", "b", "external_force", "disturbance")


@lru_cache(maxsize=64)
def _gains(params: ControllerParams) -> tuple[tuple[float, ...], ...]:
    """Observer gains for 1 .. GAIN_INTERVALS periods (one Riccati solve per distinct set)."""
    return StateObserver(FilmModel(params.films), params).gains


def _check_controller(p: ControllerParams) -> None:
    if p.observer not in ("kalman", "luenberger"):
        raise ConfigError(f"batch: observer {p.observer!r} is not supported")
    if p.admissibility != "co_contraction":
        raise ConfigError(f"batch: admissibility {p.admissibility!r} is not supported")
    if p.dob_enabled and p.dob_variant != "momentum":
        raise ConfigError(f"batch: dob_variant {p.dob_variant!r} is not supported")


def _column(values: Sequence[float]) -> Arr:
    return np.array(values, dtype=float)


class BatchController:
    """N controllers (MODEL.md §5-6) on arrays of shape (N,); one common period T."""

    def __init__(self, params: Sequence[ControllerParams]) -> None:
        for p in params:
            _check_controller(p)
        periods = {p.period for p in params}
        if len(periods) != 1:
            raise ConfigError("batch: all members need the same control_rate_hz")
        self.period = periods.pop()
        self.n = len(params)
        self.film = stack_constants([FilmModel(p.films).constants for p in params])
        self.gains = [
            stack_constants([_gains(p)[i] for p in params]) for i in range(GAIN_INTERVALS)
        ]
        self.mass = _column([p.mass for p in params])
        self.u_min = _column([p.u_min for p in params])
        self.v_max = _column([p.v_max for p in params])
        self.field_limit = _column([p.field_limit for p in params])
        self.travel_limit = _column([p.travel_limit for p in params])
        self.dob = _column([p.dob_enabled for p in params]) != 0.0
        self.dob_gain = _column([p.dob_gain for p in params])
        self.dob_phi = np.exp(-self.dob_gain * self.period)
        self.reset()

    def reset(self) -> None:
        """No estimate yet; 0 V."""
        n = self.n
        self.z: list[Arr] | None = None  # [delta, delta', gamma1, gamma2, d]
        self.u1, self.u2 = np.zeros(n), np.zeros(n)
        self.f_int = np.zeros(n)
        self.f_dist_hat = np.zeros(n)
        self._dob_start: tuple[Arr, Arr] | None = None
        self._t_last: float | None = None

    def step(
        self, t: float, delta: Arr, force: Arr, ref: tuple[float, float, float], S_d: float,
        b: float,
    ) -> tuple[Arr, Arr, Arr, Arr]:  # fmt: skip
        """One period at time t [s] with the measurements delta [m], force [N]: returns the
        voltages V1, V2 [V], S_c = alpha (u1 + u2) [N/m] and the infeasible flags."""
        h = None if self._t_last is None else t - self._t_last
        self._t_last = t
        if h is not None and h > MAX_GAP * self.period:
            h, self.z, self._dob_start = None, None, None
        self._estimate(delta, h)
        z = self.z
        assert z is not None
        if not all(np.all(np.isfinite(c)) for c in z):
            raise SimulationError(f"batch: an estimate diverged at t = {t:.6f} s (run it scalar)")
        self.f_int = force
        film = self.film
        f_ve_hat = z[2] + z[3] + film[11] * f_in(delta, film)
        velocity = z[1]
        if self._dob_start is not None:
            self._end_dob_period(velocity, self._known(delta, f_ve_hat), h)
        u1, u2, infeasible = self._law(delta, velocity, f_ve_hat, ref, S_d, b)
        v1 = np.minimum(np.sqrt(u1), self.v_max)
        v2 = np.minimum(np.sqrt(u2), self.v_max)
        self.u1, self.u2 = v1**2, v2**2
        self._dob_start = (self.mass * velocity, self._known(delta, f_ve_hat))
        return v1, v2, film[16] * (self.u1 + self.u2), infeasible

    # --- internals -------------------------------------------------------------------------

    def _estimate(self, delta: Arr, h: float | None) -> None:
        """Observer: RK4 prediction over h with the inputs held, then the gain (Eq 22-24)."""
        if self.z is None:
            fin = f_in(delta, self.film)
            b1, b2, v1, v2 = self.film[12:16]
            self.z = [delta, np.zeros(self.n), b1 * fin / v1, b2 * fin / v2, np.zeros(self.n)]
            return
        step = self.period if h is None else h
        self._predict(step)
        gain = self.gains[0] if h is None else self.gains[
            min(max(round(h / self.period), 1), GAIN_INTERVALS) - 1]  # fmt: skip
        innovation = delta - self.z[0]
        self.z = [zi + k * innovation for zi, k in zip(self.z, gain, strict=True)]

    def _rhs(self, d: Arr, w: Arr, g1: Arr, g2: Arr, f: Arr) -> tuple[Arr, Arr, Arr, Arr]:
        """The model's z' (control.kernels.model_rhs) for F_int + d = f [N]."""
        film, u1, u2 = self.film, self.u1, self.u2
        D, b1, b2, v1, v2, alpha = film[11:17]
        fin = f_in(d, film)
        f_em = alpha * (film[0] * (u2 - u1) - d * (u1 + u2))
        accel = (f - (g1 + g2 + D * fin) - f_em) / self.mass
        return w, accel, -v1 * g1 + b1 * fin, -v2 * g2 + b2 * fin

    def _predict(self, h: float) -> None:
        d0, w0, g10, g20, dist = self.z  # type: ignore[misc]
        f = self.f_int + dist
        a1, b1, c1, e1 = self._rhs(d0, w0, g10, g20, f)
        hh = 0.5 * h
        a2, b2, c2, e2 = self._rhs(d0 + hh * a1, w0 + hh * b1, g10 + hh * c1, g20 + hh * e1, f)
        a3, b3, c3, e3 = self._rhs(d0 + hh * a2, w0 + hh * b2, g10 + hh * c2, g20 + hh * e2, f)
        a4, b4, c4, e4 = self._rhs(d0 + h * a3, w0 + h * b3, g10 + h * c3, g20 + h * e3, f)
        s = h / 6.0
        self.z = [
            d0 + s * (a1 + 2.0 * (a2 + a3) + a4),
            w0 + s * (b1 + 2.0 * (b2 + b3) + b4),
            g10 + s * (c1 + 2.0 * (c2 + c3) + c4),
            g20 + s * (e1 + 2.0 * (e2 + e3) + e4),
            dist,
        ]

    def _known(self, delta: Arr, f_ve_hat: Arr) -> Arr:
        """F_known = F_int - F_ve_hat - F_em(delta, u) of the DOB (MODEL.md §6)."""
        film = self.film
        f_em = film[16] * (film[0] * (self.u2 - self.u1) - delta * (self.u1 + self.u2))
        return self.f_int - f_ve_hat - f_em

    def _end_dob_period(self, velocity: Arr, known: Arr, h: float | None) -> None:
        """dob.DisturbanceObserver.end_period for the members with the DOB on."""
        p0, known0 = self._dob_start  # type: ignore[misc]
        h = self.period if h is None else h
        phi = self.dob_phi if h == self.period else np.exp(-self.dob_gain * h)
        observed = (self.mass * velocity - p0) / h - 0.5 * (known + known0)
        self.f_dist_hat = np.where(self.dob, phi * self.f_dist_hat + (1.0 - phi) * observed, 0.0)

    def _law(
        self, delta: Arr, velocity: Arr, f_ve_hat: Arr, ref: tuple[float, float, float],
        S_d: float, b: float,
    ) -> tuple[Arr, Arr, Arr]:  # fmt: skip
        """impedance.ImpedanceLaw in co_contraction mode, with the input caps and the travel
        limit of Controller.step: (u1, u2) [V^2] and the infeasible flags."""
        film = self.film
        d, alpha = film[0], film[16]
        k = 2.0 * alpha * d
        e, e_dot = delta - ref[0], velocity - ref[1]
        f0 = -f_ve_hat - self.mass * ref[2] + b * e_dot + self.f_dist_hat
        f_star = f0 + S_d * e
        u1, u2 = (S_d * (d - delta) - f_star) / k, (S_d * (d + delta) + f_star) / k
        sigma = np.maximum(self.u_min - u1, self.u_min - u2)  # Eq 31
        feasible = np.abs(delta) < d
        raise_ = feasible & (sigma > 0.0)
        floor = k * self.u_min
        with np.errstate(divide="ignore", invalid="ignore"):
            S_c = np.maximum(np.maximum(S_d, (floor + f_star) / (d - delta)),
                             (floor - f_star) / (d + delta))  # fmt: skip
        S_c = np.where(raise_, S_c, S_d)
        u1 = np.where(raise_, (S_c * (d - delta) - f_star) / k, u1)
        u2 = np.where(raise_, (S_c * (d + delta) + f_star) / k, u2)
        cap1 = np.minimum(self.v_max, self.field_limit * thickness(d + delta, film)) ** 2
        cap2 = np.minimum(self.v_max, self.field_limit * thickness(d - delta, film)) ** 2
        feasible &= (u1 <= cap1) & (u2 <= cap2)
        u1 = np.minimum(np.maximum(u1, self.u_min), cap1)
        u2 = np.minimum(np.maximum(u2, self.u_min), cap2)
        off = abs(ref[0]) > self.travel_limit  # refused reference: 0 V (reported infeasible)
        return np.where(off, 0.0, u1), np.where(off, 0.0, u2), off | ~feasible


@dataclass(frozen=True)
class BatchResult:
    """Recorded every ``record_every`` periods, at t_k before the step (SI units).

    ``t`` has shape (n,); the others (n, N), one column per member."""

    t: Arr
    delta: Arr  # m, true output
    velocity: Arr  # m/s
    V1: Arr  # V, commands
    V2: Arr
    S_c: Arr  # N/m, alpha (u1 + u2)
    F_dist_hat: Arr  # N
    infeasible: Arr  # bool


def _check_members(members: Sequence[ClosedLoopScenario]) -> None:
    if not members:
        raise ConfigError("batch: at least one member")
    first = members[0]
    for name in SHARED:
        if any(getattr(m, name) != getattr(first, name) for m in members):
            raise ConfigError(f"batch: all members need the same {name}")


def run_batch(members: Sequence[ClosedLoopScenario], *, record_every: int = 1) -> BatchResult:
    """Run N closed loops together (see the module docstring); record every
    ``record_every``-th period (memory: 8 bytes x 7 x N per recorded period)."""
    _check_members(members)
    controller = BatchController([m.controller for m in members])
    plant = BatchPlant([m.plant for m in members], controller.period)
    steps = round(members[0].duration / controller.period)
    rows: list[list[Arr]] = []
    times = []
    for k in range(steps):
        t = k * controller.period
        reference, impedance, f_ext, f_dist = scenario_inputs(members[0], t)
        plant.f_input = np.full(plant.n, f_ext)
        plant.f_dist = np.full(plant.n, f_dist)
        delta, velocity = plant.delta, plant.velocity
        v1, v2, S_c, infeasible = controller.step(
            plant.t, delta, plant.f_int, (reference.delta, reference.velocity,
            reference.acceleration), impedance.S_d, impedance.b,
        )  # fmt: skip
        if k % record_every == 0:
            times.append(t)
            rows.append([delta, velocity, v1, v2, S_c, controller.f_dist_hat, infeasible])
        plant.command(v1, v2)
        plant.step(controller.period)
    cols = [np.array(c) for c in zip(*rows, strict=True)] if rows else [np.empty((0, 0))] * 7
    return BatchResult(np.array(times), *cols[:6], cols[6].astype(bool))


def perturbed(
    scenario: ClosedLoopScenario, *, n: int, spread: float, seed: int = 0
) -> list[ClosedLoopScenario]:
    """n copies of ``scenario`` whose *plant* films differ from the controller's model:
    C1, c1 (c2 = 1 - c0 - c1 follows), v1, v2 and chi (so alpha) scaled by independent
    uniform factors in [1 - spread, 1 + spread] (Monte-Carlo over model uncertainty)."""
    rng = np.random.default_rng(seed)
    out = []
    base = scenario.plant.films
    for _ in range(n):
        f = 1.0 + spread * rng.uniform(-1.0, 1.0, 5)
        c1 = base.c1 * f[1]
        films = dataclasses.replace(
            base, C1=base.C1 * f[0], c1=c1, c2=1.0 - base.c0 - c1, v1=base.v1 * f[2],
            v2=base.v2 * f[3], chi=base.chi * f[4],
        )  # fmt: skip
        plant = dataclasses.replace(scenario.plant, films=films)
        out.append(dataclasses.replace(scenario, plant=plant))
    return out
