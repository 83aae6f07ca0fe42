"""Stability margin of the sampled-data closed loop, before a run (MODEL.md §5, "Sampled-data
stability").

The loop is linearised at delta = 0 with the model exact (the plant *is* the controller's
model: its films and m), the common mode alpha (u1 + u2) = S_c = S_d (no admissibility raise)
and F_int, the reference and the disturbance held (they do not change stability). With the
differential drive q = alpha d (u2 - u1), Eq 20 reads F_em = q - S_c delta; the law emits
q_c = F_em* + S_c delta (Eq 25-27) and the supply's first-order lag (corner f_s) acts on
V, so on q, to first order. Per control period T, from the state just after period k:

- plant [delta, delta', gamma1, gamma2, q_a] over T with q_c held (zero-order hold), exact;
- observer: RK4 prediction over T with its own linearised model (``control.observer``), the
  correction with the one-period gain (``kalman`` / ``luenberger``; ``open_loop``: gamma by
  the first-order-hold copy of Eq 14; ``exact``: the plant's state);
- DOB (when on): :func:`dob_rows`, ``control.kernels.dob_update`` itself on the rows; with
  ``dob_predict`` the law adds the estimate predicted one period ahead and the observer's next
  prediction adds it to F_int (the kernels' ``DobState.applied``), else the estimate of t_k;
- the law (Eq 25 + F_dist_hat).

The spectral radius of that discrete map decides: < 1 stable, >= 1 the loop diverges (until
the slew limit, the 10 kV caps and u_min turn it into a limit cycle). Its slow modes (the
films' relaxation, the impedance's own S_d / b) sit near +1 whatever the sampling, so the
margin is read on the fast radius: the modes with |lambda - 1| > SLOW_MODE (and any outside
the unit circle); above SMALL_MARGIN it is small. The rule of thumb b T / m < 2 is
that of the damping term alone with an ideal supply; the supply's lag, the observer and the
DOB move the real bound. The supply's slew-rate limit is not linear: the lag is exact only
while a period's voltage step stays below slew_rate / (2 pi f_s) (``Margin.slew_step``).
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from deva_ros.control import kernels
from deva_ros.control.params import ControllerParams, DobVariant, ObserverMode
from deva_ros.physics.films import FilmModel
from deva_ros.physics.kernels import gamma_hold

if TYPE_CHECKING:
    from deva_ros.scenarios import ClosedLoopScenario

SMALL_MARGIN = 0.98  # fast radius above which the margin is reported as small
SLOW_MODE = 0.1  # |lambda - 1| below this: a slow mode (rate < ~0.1 / T), not a margin
UNIT = 1.0 + 1e-9  # |lambda| above this: outside the unit circle (not rounding at 1)
RANGE_POINTS = 5  # grid points per axis over a scenario's S_d and b ranges (sim, sweep)
CELL = 0.01  # MarginCache: relative width of the impedance cells accepted whole
POINT = 1e-3  # MarginCache: relative rounding of the impedances checked alone
CACHE_SIZE = 1024  # MarginCache: results kept (least recently used dropped)
Rows = NDArray[np.float64]


@dataclass(frozen=True)
class Margin:
    """The stability check of one loop over a range of impedances."""

    radius: float  # spectral radius at the worst point (< 1: stable)
    fast_radius: float  # the largest over the modes the sampling acts on (radii)
    S_d: float  # N/m, where it is largest
    b: float  # N s/m
    period: float  # s, T
    mass: float  # kg, the model's m
    supply_bandwidth_hz: float  # Hz, inf: an ideal supply
    slew_step: float  # V, largest voltage step per period the lag describes exactly
    lag_held: bool = False  # stable, but a point of the range diverges with an ideal supply

    @property
    def stable(self) -> bool:
        return self.fast_radius < 1.0

    @property
    def small(self) -> bool:
        """Stable but close to the bound (fast radius > SMALL_MARGIN)."""
        return SMALL_MARGIN < self.fast_radius < 1.0

    @property
    def slew_caveat(self) -> bool:
        """Stable only thanks to the supply's lag (beyond the ideal supply's bound, b T / m
        ~ 2), which the slew limit (not modelled) defeats for voltage steps above slew_step
        per period: a large transient can diverge inside this bound."""
        return self.stable and self.lag_held and math.isfinite(self.slew_step)

    @property
    def b_T_over_m(self) -> float:
        """The rule of thumb's b T / m at the worst point (< 2 for an ideal supply)."""
        return self.b * self.period / self.mass

    @property
    def text(self) -> str:
        """One line: the verdict, the radius and where, b T / m."""
        verdict = ("unstable" if not self.stable else
                   "small stability margin" if self.small else "stable")  # fmt: skip
        caveat = (f"; linear: only the supply's lag holds it (an ideal one diverges), for voltage "
                  f"steps up to {self.slew_step:.0f} V per period (slew limit): a larger "
                  f"transient can diverge" if self.slew_caveat else "")  # fmt: skip
        return (f"{verdict}: spectral radius {self.fast_radius:.4f} of the sampled closed loop at "
                f"S_d = {self.S_d:g} N/m, b = {self.b:g} N s/m (b T / m = "
                f"{self.b_T_over_m:.3g}; m = {self.mass:g} kg, T = {self.period * 1e3:g} ms, "
                f"supply {self.supply_bandwidth_hz:g} Hz){caveat}")  # fmt: skip


def plant_map(
    films: FilmModel, mass: float, S_c: float, period: float, tau: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Phi, Gamma) of the linearised plant [delta, delta', gamma1, gamma2, q_a] over one
    period with q_c held: x_{k+1} = Phi x_k + Gamma q_c (tau [s]: the supply's time constant;
    0: an ideal supply, q_a = q_c, the state is kept but unused)."""
    k_in = films.f_in_with_slope(0.0)[1]
    (b1, b2), (v1, v2) = films.B, films.v_rates
    a = np.zeros((6, 6))  # last row/column: q_c, held
    a[0, 1] = 1.0
    a[1, 0] = (S_c - films.D * k_in) / mass  # Eq 20-21 linearised: F_em = q - S_c delta
    a[1, 2] = a[1, 3] = -1.0 / mass
    a[2, 0], a[2, 2] = b1 * k_in, -v1  # Eq 14
    a[3, 0], a[3, 3] = b2 * k_in, -v2
    if tau > 0.0:
        a[1, 4] = -1.0 / mass
        a[4, 4], a[4, 5] = -1.0 / tau, 1.0 / tau  # the supply's first-order lag
    else:  # q_a unused: kept at 0
        a[1, 5] = -1.0 / mass
    e = scipy.linalg.expm(a * period)
    if tau <= 0.0:
        e[4] = 0.0
    return e[:5, :5], e[:5, 5]


def rk4_map(a: NDArray[np.float64], g: NDArray[np.float64], h: float) -> tuple[
    NDArray[np.float64], NDArray[np.float64]
]:  # fmt: skip
    """(P, Q) of one RK4 step of z' = A z + g u over h with u held: z+ = P z + Q u
    (``control.kernels.predict`` on a linear model)."""
    ah = a * h
    eye = np.eye(a.shape[0])
    a2 = ah @ ah
    p = eye + ah + a2 / 2.0 + a2 @ ah / 6.0 + a2 @ a2 / 24.0
    q = h * (eye + ah / 2.0 + a2 / 6.0 + a2 @ ah / 24.0) @ g
    return p, q


def dob_rows(
    estimate: Rows, p0: Rows, known0: Rows, momentum: Rows, known: Rows, period: float,
    gain: float, predict: bool,
) -> tuple[Rows, Rows]:  # fmt: skip
    """(F_dist_hat after one period, what the law and the observer use until the next), as
    rows over the loop's state: ``control.kernels.dob_update`` (its Python form, linear in its
    inputs) and ``dob_end``'s choice (the prediction one period ahead with ``predict``)."""
    phi = math.exp(-gain * period)
    # numba's original Python function, applied here to rows (its inputs are floats in the kernel)
    update = cast(
        Callable[..., tuple[Rows, Rows]],
        getattr(kernels.dob_update, "py_func", kernels.dob_update),
    )
    new, ahead = update(estimate, p0, known0, momentum, known, period, phi, phi)
    return new, (ahead if predict else new)


# indices of the loop's state just after period k's decisions (DOB_APPLIED: the kernels'
# DobState.applied)
X, Z, QC, DOB_EST, DOB_P0, DOB_KNOWN0, DOB_APPLIED, N = 0, 5, 10, 11, 12, 13, 14, 15


def closed_loop_matrix(
    p: ControllerParams, gains: NDArray[np.float64], S_d: float, b: float,
    supply_bandwidth_hz: float,
) -> NDArray[np.float64]:  # fmt: skip
    """The discrete closed-loop matrix (N x N) over one control period (module docstring);
    ``gains``: the observer's, a row per measurement interval (``observer_gains``): the
    first, one period's, is used."""
    from deva_ros.control.observer import linear_model

    films, m, T, S_c = FilmModel(p.films), p.mass, p.period, S_d
    k_in, D = films.f_in_with_slope(0.0)[1], films.D
    tau = 0.0 if math.isinf(supply_bandwidth_hz) else 1.0 / (2.0 * math.pi * supply_bandwidth_hz)
    eye = np.eye(N)
    x, z, q_c = eye[X : X + 5], eye[Z : Z + 5], eye[QC]
    phi, gam = plant_map(films, m, S_c, T, tau)
    x_next = phi @ x + np.outer(gam, q_c)
    y, y_prev = x_next[0], x[0]  # the measurements at t_{k+1} and t_k
    mode = ObserverMode.of(p.observer)
    if mode == ObserverMode.EXACT:
        z_next = np.vstack([x_next[:4], np.zeros(N)])
    else:
        a_o, _ = linear_model(films, m, S_c)
        g_o = np.array([0.0, -1.0 / m, 0.0, 0.0, 0.0])  # F_em(delta, u) = q_c - S_c delta
        p_o, q_o = rk4_map(a_o, g_o, T)
        fed = eye[DOB_APPLIED] if p.dob_enabled and p.dob_predict else np.zeros(N)
        z_pred = p_o @ z + np.outer(q_o, q_c - fed)  # F_int + F_dist_hat: -F_em's sign
        if mode == ObserverMode.OPEN_LOOP:  # gamma: first-order-hold copy of Eq 14
            for i, (v, bi) in enumerate(zip(films.v_rates, films.B, strict=True)):
                ph, b0, b1 = gamma_hold(v, bi, T)
                z_pred[2 + i] = ph * z[2 + i] + k_in * (b0 * y_prev + b1 * y)
        z_next = z_pred + np.outer(gains[0], y - z_pred[0])
    f_ve_hat = z_next[2] + z_next[3] + D * k_in * y  # Eq 15 at the measured delta
    law = -f_ve_hat + b * z_next[1] + S_d * y + S_c * y  # q_c = F_em* + S_c delta (Eq 25)
    rows = np.zeros((N, N))
    rows[X : X + 5], rows[Z : Z + 5] = x_next, z_next
    if p.dob_enabled:
        momentum = m * z_next[1]

        def known(q: Rows) -> Rows:  # F_known of control.kernels.known_force (F_int held)
            f_known: Rows  # (S_d, b, y are scipy's Any)
            if DobVariant.of(p.dob_variant) == DobVariant.PAPER_EQ38:
                f_known = -b * z_next[1] - S_d * y
            else:
                f_known = -f_ve_hat - (q - S_c * y)
            return f_known

        estimate, applied = dob_rows(eye[DOB_EST], eye[DOB_P0], eye[DOB_KNOWN0], momentum,
                                     known(q_c), T, p.dob_gain, p.dob_predict)  # fmt: skip
        law = law + applied
        rows[DOB_EST], rows[DOB_P0], rows[DOB_KNOWN0] = estimate, momentum, known(law)
        rows[DOB_APPLIED] = applied
    rows[QC] = law
    return rows


def radii(matrix: NDArray[np.float64]) -> tuple[float, float]:
    """(spectral radius, fast radius): max |eigenvalue| over all modes, and over the modes
    the sampling acts on (|lambda - 1| > SLOW_MODE, or |lambda| > UNIT, or NaN)."""
    ev = np.linalg.eigvals(matrix)
    size = np.abs(ev)
    fast = size[(np.abs(ev - 1.0) > SLOW_MODE) | (size > UNIT) | np.isnan(size)]
    return float(np.max(size)), float(np.max(fast, initial=0.0))


@functools.lru_cache(maxsize=64)
def one_period_gain(p: ControllerParams) -> NDArray[np.float64]:
    """The observer's gain for one period, shape (1, 5), per distinct parameter set: the loop
    over one period needs no other interval's (each costs a Riccati solve). Read-only: it is
    shared by every caller of the cache."""
    from deva_ros.control.observer import observer_gains

    gain = observer_gains(FilmModel(p.films), p, intervals=1)
    gain.setflags(write=False)
    return gain


def check(
    p: ControllerParams, S_d: tuple[float, float], b: tuple[float, float],
    supply_bandwidth_hz: float, slew_rate: float = math.inf, points: int = RANGE_POINTS,
) -> Margin:  # fmt: skip
    """The margin over S_d in [S_d[0], S_d[1]] and b in [b[0], b[1]] (a grid of ``points``
    values each, ends included), for the model ``p`` and the supply's corner [Hz] (inf: an
    ideal supply) and slew rate [V/s]; the worst point is that of the largest fast radius.
    With a finite slew rate the range is also checked with an ideal supply
    (``Margin.lag_held``)."""
    gains = one_period_gain(p)
    worst = (-1.0, -1.0, 0.0, 0.0)
    lag_held = False
    for s in np.unique(np.linspace(S_d[0], S_d[1], points)):
        for d in np.unique(np.linspace(b[0], b[1], points)):
            r, fast = radii(closed_loop_matrix(p, gains, float(s), float(d),
                                               supply_bandwidth_hz))  # fmt: skip
            if not fast <= worst[1]:  # (NaN counts as the worst)
                worst = (r, fast, float(s), float(d))
            if math.isfinite(slew_rate) and math.isfinite(supply_bandwidth_hz) and not lag_held:
                ideal = radii(closed_loop_matrix(p, gains, float(s), float(d), math.inf))[1]
                lag_held = not ideal < 1.0
    step = slew_rate / (2.0 * math.pi * supply_bandwidth_hz)
    return Margin(worst[0], worst[1], worst[2], worst[3], p.period, p.mass,
                  supply_bandwidth_hz, step, lag_held)  # fmt: skip


def _index(x: float, width: float) -> int | None:
    """The log cell of x >= 0 of relative width ``width`` (None: x = 0)."""
    return None if x <= 0.0 else math.floor(math.log(x) / math.log1p(width))


def _cell(index: int | None, width: float) -> tuple[float, float]:
    """(low, high) ends of a cell of :func:`_index`."""
    if index is None:
        return 0.0, 0.0
    return (1.0 + width) ** index, (1.0 + width) ** (index + 1)


class MarginCache:
    """The check of single impedances (S_d, b) of one model, per message (the controller node):
    cheap on repeats and on a slowly varying impedance (a sine S_d at 1 kHz). An impedance is
    accepted with its cell, the CELL-wide log cell around S_d and b, when the cell's corners
    check stable (the cell's margin is returned); else it is checked alone (within POINT
    relative: the first one seen there). Finite S_d, b >= 0. Up to ``size`` results are kept,
    the least recently used dropped; ``checks`` counts the checks run."""

    def __init__(
        self, p: ControllerParams, supply_bandwidth_hz: float, size: int = CACHE_SIZE
    ) -> None:
        self.p, self.supply_bandwidth_hz, self.size = p, supply_bandwidth_hz, size
        self._kept: OrderedDict[tuple[object, ...], Margin] = OrderedDict()
        self.checks = 0

    def __len__(self) -> int:
        return len(self._kept)

    def __call__(self, S_d: float, b: float) -> Margin:
        cs, cb = _index(S_d, CELL), _index(b, CELL)
        cell = self._get(
            ("cell", cs, cb),
            lambda: check(
                self.p, _cell(cs, CELL), _cell(cb, CELL), self.supply_bandwidth_hz, points=2
            ),
        )
        if cell.stable:
            return cell
        key = ("point", _index(S_d, POINT), _index(b, POINT))
        return self._get(key, lambda: check(self.p, (S_d, S_d), (b, b),
                                            self.supply_bandwidth_hz, points=1))  # fmt: skip

    def _get(self, key: tuple[object, ...], compute: Callable[[], Margin]) -> Margin:
        if key in self._kept:
            self._kept.move_to_end(key)
            return self._kept[key]
        margin = self._kept[key] = compute()
        self.checks += 1
        if len(self._kept) > self.size:
            self._kept.popitem(last=False)
        return margin


def profile_range(offset: float, step_values: tuple[float, ...], sine_amplitude: float) -> tuple[
    float, float
]:  # fmt: skip
    """(min, max) of a Profile (offset + steps + sine): the step levels, widened by the sine."""
    levels = (0.0, *step_values)
    return (offset + min(levels) - abs(sine_amplitude),
            offset + max(levels) + abs(sine_amplitude))  # fmt: skip


def scenario_margin(scenario: ClosedLoopScenario, *, points: int = RANGE_POINTS) -> Margin:
    """The margin of a closed-loop scenario: its controller's model, its plant's supply, over
    the ranges of its S_d and b profiles."""
    sc = scenario
    s_range = profile_range(sc.S_d.offset, sc.S_d.step_values, sc.S_d.sine_amplitude)
    b_range = profile_range(sc.b.offset, sc.b.step_values, sc.b.sine_amplitude)
    s_range = (max(s_range[0], 0.0), max(s_range[1], 0.0))
    b_range = (max(b_range[0], 0.0), max(b_range[1], 0.0))
    supply = sc.plant.supply
    return check(sc.controller, s_range, b_range, supply.bandwidth_hz, supply.slew_rate,
                 points=points)  # fmt: skip
