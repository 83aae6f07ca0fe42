"""The controller's arithmetic, written once: observer, impedance law, DOB and the period.

Functions of floats, named tuples and arrays (compiled by numba when installed, see
``deva_ros.physics.jit``). :func:`control_period` is one whole control period
(``Controller.step``, with its safe reactions); ``Controller`` holds the state and calls it,
and so do the fused and the batch loops (``deva_ros.sim.loop``). The observer's gains are
designed in ``control.observer``.

Constants: :class:`ControllerConstants` (the controller's :class:`Film` model, :class:`Law`,
:class:`Control`, :class:`Dob`) and the observer gains, an array (GAIN_INTERVALS, 5) (row
n - 1: the gain for a measurement n periods after the last). State: :class:`ControlState`.

Long because: the controller's compiled arithmetic (observer, law, DOB, period) is one unit of
kernels calling kernels.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.params import Admissibility, ControllerParams, DobVariant, ObserverMode
from deva_ros.control.state import STATE_FIELDS
from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import (
    Film,
    PlantX,
    f_em,
    f_in,
    f_ve,
    film_constants,
    gamma_hold,
    relaxed_gamma,
    thickness,
)

GAIN_INTERVALS = 8  # gains are precomputed for intervals of 1 .. 8 control periods
MAX_GAP = GAIN_INTERVALS  # periods without a measurement after which the estimates restart
Gains = NDArray[np.float64]


class Fault(enum.IntEnum):
    """Why a period's input was refused or ignored; ``text`` is ``ControllerState.fault``."""

    text: str

    # (text's default lets mypy read Fault(code), the lookup by value, which never calls this)
    def __new__(cls, value: int, text: str = "") -> Fault:
        member = int.__new__(cls, value)
        member._value_ = value
        member.text = text
        return member

    NONE = 0, ""
    IMPEDANCE = 1, "impedance refused: S_d and b must be finite and >= 0"  # last valid kept
    TIME = 2, "measurement time not increasing"  # the last output is kept
    MEASUREMENT = 3, "non-finite measurement"  # the last output is kept, estimates coast
    REFERENCE = 4, "non-finite reference"  # likewise
    BEYOND_FILMS = 5, "measured delta beyond the films"  # 0 V, estimates restart
    DIVERGED = 6, "estimate diverged: restarted, 0 V"
    DISABLED = 7, "disabled"  # 0 V
    TRAVEL = 8, "reference {delta:.4g} m outside travel limit"  # 0 V
    LAW = 9, "law output not finite: 0 V"  # 0 V, estimates restart


class Law(NamedTuple):
    """Constants of the impedance law (MODEL.md §5)."""

    alpha: float  # N/(m V^2), the model's alpha
    d: float  # m
    mass: float  # kg, the model's m
    u_min: float  # V^2
    k: float  # N/V^2, 2 alpha d
    mode: float  # Admissibility


class Control(NamedTuple):
    """Limits and modes of the control period."""

    period: float  # s, T
    v_max: float  # V
    field_limit: float  # V/m, largest V / t commanded
    travel_limit: float  # m, largest |delta_d| accepted
    observer: float  # ObserverMode


class Dob(NamedTuple):
    """Constants of the disturbance observer (MODEL.md §6)."""

    on: float  # 1: enabled
    variant: float  # DobVariant
    gain: float  # 1/s, L
    period: float  # s, T
    phi: float  # exp(-L T)
    predict: float  # 1: the law and the observer use the estimate one period ahead


class ControllerConstants(NamedTuple):
    """Everything constant in a control period."""

    film: Film  # the controller's model of the films
    law: Law
    control: Control
    dob: Dob


def dob_constants(
    gain: float, period: float, variant: DobVariant, *, on: bool = True, predict: bool = True
) -> Dob:
    """The kernels' :class:`Dob`."""
    return Dob(float(on), float(variant), gain, period, math.exp(-gain * period), float(predict))


def controller_constants(p: ControllerParams) -> ControllerConstants:
    """The kernels' constants of a parameter set."""
    film = film_constants(p.films)
    law = Law(film.alpha, film.d, p.mass, p.u_min, 2.0 * film.alpha * film.d,
              float(Admissibility.of(p.admissibility)))  # fmt: skip
    control = Control(p.period, p.v_max, p.field_limit, p.travel_limit,
                      float(ObserverMode.of(p.observer)))  # fmt: skip
    dob = dob_constants(p.dob_gain, p.period, DobVariant.of(p.dob_variant), on=p.dob_enabled,
                        predict=p.dob_predict)  # fmt: skip
    return ControllerConstants(film, law, control, dob)


class Estimate(NamedTuple):
    """The observer's z: the model state and d, a slowly varying force it does not explain."""

    delta: float  # m
    velocity: float  # m/s
    gamma1: float  # N
    gamma2: float  # N
    dist: float  # N


class ObserverState(NamedTuple):
    """The observer between periods."""

    z: Estimate
    valid: bool  # False: none yet (the next correction starts at rest at the measurement)
    last_delta: float  # m, the measurement of the last correction (open_loop: Fin(0))
    prior1: float  # N, gamma before the last prediction (open_loop)
    prior2: float


class DobState(NamedTuple):
    """The DOB between periods."""

    estimate: float  # N, F_dist_hat at the last sample t_k (reported)
    applied: float  # N, what the law and the observer use until the next sample
    p0: float  # kg m/s, momentum at the start of the open period
    known0: float  # N, F_known there
    started: bool  # a period is open


class ControlState(NamedTuple):
    """The controller between periods."""

    observer: ObserverState
    dob: DobState
    V1: float  # V, the output held
    V2: float
    u1: float  # V^2, V * V applied during the current period
    u2: float
    f_int: float  # N, the last measured force
    t_last: float  # s, the last measurement used (-inf: none)
    S_d: float  # N/m, the impedance in force
    b: float  # N s/m


class LawOutput(NamedTuple):
    """Inputs and the figures the paper plots (SI units; u in V^2)."""

    u1: float
    u2: float
    f_em_star: float  # N, desired electric force F_em*
    S: float  # N/m, stiffness in the law: S_d, or the raised S in 'stiffness' mode
    S_c: float  # N/m, alpha (u1 + u2) of the emitted inputs (the actuator stiffness)
    sigma: float  # V^2, max_i(u_min - u_i) of the unraised inputs (Eq 31)
    infeasible: bool  # no admissible input existed: saturated


class Report(NamedTuple):
    """The kernels' ControllerState: its fields but t and fault (STATE_FIELDS, checked below),
    as floats (infeasible 1.0 / 0.0)."""

    delta_hat: float
    delta_dot_hat: float
    gamma1_hat: float
    gamma2_hat: float
    F_ve_hat: float
    F_dist_hat: float
    S_d: float
    S: float
    S_c: float
    sigma: float
    b: float
    e: float
    infeasible: float
    V1: float
    V2: float


if Report._fields != STATE_FIELDS:  # one declaration: ControllerState's
    raise TypeError(f"Report's fields {Report._fields} differ from ControllerState's")


@kernel
def dob_idle() -> DobState:
    """No estimate, no period open (the DOB starts or restarts)."""
    return DobState(0.0, 0.0, 0.0, 0.0, False)


@kernel
def initial_state(S_d: float, b: float) -> ControlState:
    """No estimate, no DOB period, 0 V, impedance (S_d, b)."""
    z = Estimate(0.0, 0.0, 0.0, 0.0, 0.0)
    return ControlState(ObserverState(z, False, 0.0, 0.0, 0.0), dob_idle(), 0.0, 0.0, 0.0, 0.0,
                        0.0, -math.inf, S_d, b)  # fmt: skip


# --- observer (Eq 22-24) --------------------------------------------------------------------


@kernel
def model_rhs(
    delta: float, velocity: float, g1: float, g2: float, u1: float, u2: float, f: float,
    mass: float, film: Film,
) -> tuple[float, float, float, float]:  # fmt: skip
    """Model right-hand side z' for F_int = f [N] and inputs u [V^2] (Eq 14, 21)."""
    fin = f_in(delta, film)
    accel = (f - (g1 + g2 + film.D * fin) - f_em(delta, u1, u2, film)) / mass  # Eq 20, 21
    return velocity, accel, -film.v1 * g1 + film.b1 * fin, -film.v2 * g2 + film.b2 * fin


@kernel
def predict(
    z: Estimate, u1: float, u2: float, f_int: float, h: float, mass: float, film: Film
) -> Estimate:
    """RK4 over h [s] with u [V^2] and F_int [N] held (d constant)."""
    d0, w0, g10, g20 = z.delta, z.velocity, z.gamma1, z.gamma2
    f = f_int + z.dist
    a1, b1, c1, e1 = model_rhs(d0, w0, g10, g20, u1, u2, f, mass, film)
    hh = 0.5 * h
    a2, b2, c2, e2 = model_rhs(d0 + hh * a1, w0 + hh * b1, g10 + hh * c1, g20 + hh * e1,
                               u1, u2, f, mass, film)  # fmt: skip
    a3, b3, c3, e3 = model_rhs(d0 + hh * a2, w0 + hh * b2, g10 + hh * c2, g20 + hh * e2,
                               u1, u2, f, mass, film)  # fmt: skip
    a4, b4, c4, e4 = model_rhs(d0 + h * a3, w0 + h * b3, g10 + h * c3, g20 + h * e3,
                               u1, u2, f, mass, film)  # fmt: skip
    s = h / 6.0
    return Estimate(
        d0 + s * (a1 + 2.0 * (a2 + a3) + a4),
        w0 + s * (b1 + 2.0 * (b2 + b3) + b4),
        g10 + s * (c1 + 2.0 * (c2 + c3) + c4),
        g20 + s * (e1 + 2.0 * (e2 + e3) + e4),
        z.dist,
    )


@kernel
def correct(z: Estimate, delta_measured: float, gain: NDArray[np.float64]) -> Estimate:
    """Fold the measured delta into z with the gain vector (same order as z's fields)."""
    i = delta_measured - z.delta
    return Estimate(z.delta + gain[0] * i, z.velocity + gain[1] * i, z.gamma1 + gain[2] * i,
                    z.gamma2 + gain[3] * i, z.dist + gain[4] * i)  # fmt: skip


@kernel
def observer_reset(delta: float, film: Film) -> ObserverState:
    """At rest at delta [m] with relaxed films (gamma_k = B_k Fin / v_k)."""
    g1, g2 = relaxed_gamma(f_in(delta, film), film)
    return ObserverState(Estimate(delta, 0.0, g1, g2, 0.0), True, delta, 0.0, 0.0)


@kernel
def observer_predict(
    o: ObserverState, u1: float, u2: float, f_int: float, h: float, mass: float, mode: float,
    film: Film,
) -> ObserverState:  # fmt: skip
    """Advance the estimate by h [s] with u [V^2] and F_int [N] held; open_loop keeps gamma
    (it is advanced from the measurements in the correction)."""
    z = predict(o.z, u1, u2, f_int, h, mass, film)
    if int(mode) == ObserverMode.OPEN_LOOP:
        z = Estimate(z.delta, z.velocity, o.z.gamma1, o.z.gamma2, z.dist)
        return ObserverState(z, True, o.last_delta, o.z.gamma1, o.z.gamma2)
    return ObserverState(z, True, o.last_delta, o.prior1, o.prior2)


@kernel
def observer_correct(
    o: ObserverState, delta_measured: float, h: float, period: float, mode: float,
    gains: Gains, film: Film,
) -> ObserverState:  # fmt: skip
    """Fold in the measurement taken h [s] after the previous one (a first one starts the
    estimate at rest); the gain is that of the nearest whole number of periods."""
    if not o.valid:
        return observer_reset(delta_measured, film)
    z = o.z
    if int(mode) == ObserverMode.OPEN_LOOP:  # gamma: exact copy of Eq 14 (first-order hold)
        fin0, fin1 = f_in(o.last_delta, film), f_in(delta_measured, film)
        phi1, b01, b11 = gamma_hold(film.v1, film.b1, h)
        phi2, b02, b12 = gamma_hold(film.v2, film.b2, h)
        z = Estimate(z.delta, z.velocity, o.prior1 * phi1 + b01 * fin0 + b11 * fin1,
                     o.prior2 * phi2 + b02 * fin0 + b12 * fin1, z.dist)  # fmt: skip
    n = min(max(round(h / period), 1), GAIN_INTERVALS)
    z = correct(z, delta_measured, gains[n - 1])
    return ObserverState(z, True, delta_measured, o.prior1, o.prior2)


@kernel
def f_ve_hat(g1: float, g2: float, delta: float, film: Film) -> float:
    """F_ve_hat = C gamma_hat + D Fin(delta) [N] (Eq 15)."""
    return f_ve(g1, g2, f_in(delta, film), film)


# --- impedance law with admissibility (Eq 25-32, MODEL.md §5) -------------------------------
# Desired electric force (Eq 25, plus the disturbance estimate of §6):
#     F_em* = -F_ve_hat - m delta_d'' + b e' + S e + F_dist_hat.
# Split into inputs u_i = V_i^2 with a common-mode level S_c = alpha (u1 + u2):
#     u1 = [S_c (d - delta) - F_em*] / (2 alpha d),  u2 = [S_c (d + delta) + F_em*] / (2 alpha d),
# so that F_em(delta, u1, u2) = F_em* exactly and the error obeys m e'' + b e' + S e = F_int.


@kernel
def pmax(a: float, b: float) -> float:
    """max(a, b) with Python's semantics (a unless b > a; so NaN handling is the same)."""
    return b if b > a else a


@kernel
def pmin(a: float, b: float) -> float:
    """min(a, b) with Python's semantics (a unless b < a)."""
    return b if b < a else a


@kernel
def split(f_em_star: float, delta: float, S_c: float, law_c: Law) -> tuple[float, float]:
    """Inputs (u1, u2) [V^2] giving F_em* at delta with common mode alpha (u1 + u2) = S_c."""
    d, k = law_c.d, law_c.k
    return (S_c * (d - delta) - f_em_star) / k, (S_c * (d + delta) + f_em_star) / k


@kernel
def raised_stiffness(
    f0: float, delta: float, e: float, S_d: float, law_c: Law
) -> tuple[float, bool]:
    """Smallest S >= S_d with both inputs >= u_min when S replaces S_d ('stiffness' mode);
    returns (S, feasible). u_i 2 alpha d = S slope_i + offset_i."""
    d, floor = law_c.d, law_c.k * law_c.u_min
    slope1, offset1 = d - delta - e, -f0
    slope2, offset2 = d + delta + e, f0
    S = S_d
    if slope1 > 0.0:
        S = pmax(S, (floor - offset1) / slope1)
    if slope2 > 0.0:
        S = pmax(S, (floor - offset2) / slope2)
    ok1 = slope1 > 0.0 or S * slope1 + offset1 >= floor
    ok2 = slope2 > 0.0 or S * slope2 + offset2 >= floor
    return S, ok1 and ok2


@kernel
def law(
    delta: float, e: float, e_dot: float, accel_d: float, f_ve_hat: float, f_dist_hat: float,
    S_d: float, b: float, cap1: float, cap2: float, law_c: Law,
) -> LawOutput:  # fmt: skip
    """Impedance law with admissibility (Eq 25-32, MODEL.md §5) capped at u_i <= cap_i [V^2]."""
    d, u_min, mode = law_c.d, law_c.u_min, int(law_c.mode)
    f0 = -f_ve_hat - law_c.mass * accel_d + b * e_dot + f_dist_hat  # F_em* without S e (Eq 25)
    f_star = f0 + S_d * e
    u1, u2 = split(f_star, delta, S_d, law_c)  # Eq 26-27 (corrected): S_c = S_d
    sigma = pmax(u_min - u1, u_min - u2)  # Eq 31
    S = S_d
    feasible = abs(delta) < d
    if mode == Admissibility.CO_CONTRACTION and feasible and sigma > 0.0:  # raise S_c
        floor = law_c.k * u_min
        S_c = pmax(pmax(S_d, (floor + f_star) / (d - delta)), (floor - f_star) / (d + delta))
        u1, u2 = split(f_star, delta, S_c, law_c)
    elif mode == Admissibility.STIFFNESS and feasible and sigma > 0.0:  # raise S
        S, feasible = raised_stiffness(f0, delta, e, S_d, law_c)
        f_star = f0 + S * e
        u1, u2 = split(f_star, delta, S, law_c)
    elif mode == Admissibility.PAPER_SIGMA and sigma > 0.0:
        u1, u2 = u1 + sigma, u2 + sigma  # Eq 32 as printed (positive feedback!)
    if u1 > cap1 or u2 > cap2:
        feasible = False
    u1 = pmin(pmax(u1, u_min), cap1)
    u2 = pmin(pmax(u2, u_min), cap2)
    return LawOutput(u1, u2, f_star, S, law_c.alpha * (u1 + u2), sigma, not feasible)


@kernel
def input_caps(delta: float, control: Control, film: Film) -> tuple[float, float]:
    """Largest u_i [V^2]: v_max, and field_limit times the stretched film thickness."""
    c1 = pmin(control.v_max, control.field_limit * thickness(film.d + delta, film))
    c2 = pmin(control.v_max, control.field_limit * thickness(film.d - delta, film))
    return c1**2, c2**2


# --- disturbance observer (Eq 33-39, MODEL.md §6) --------------------------------------------
# On the generalised momentum p = m delta'. Continuous form (binding):
#     p_hat' = F_known + F_dist_hat,  F_dist_hat = -L (p_hat - p),
# with F_known = F_int - F_ve_hat - F_em(delta_hat, u_applied), so that
# dF_dist_hat/dt = L (F_dist - F_dist_hat), i.e. F_dist_hat = L / (s + L) F_dist (Eq 36-37).
# Sampled every T, the filter is discretised exactly for the period-average of its input,
#     x_k = (p_k - p_{k-1}) / T - mean(F_known) (the mean F_dist over the period ending at t_k):
#     F_dist_hat_k = phi F_dist_hat_{k-1} + (1 - phi) x_k,  phi = exp(-L T),
# which is L / (s + L) F_dist sampled at t_k (reported as F_dist_hat). The law holds its
# output over the next period, so holding F_dist_hat_k there lags the continuous estimate;
# and the state observer, blind to F_dist, lags the true velocity while F_dist moves (b e' and
# p both use it). With ``predict`` (the default) both use the estimate one period ahead with
# x held, F_dist_hat_{k+1|k} = phi F_dist_hat_k + (1 - phi) x_k, and the observer predicts the
# motion with it. On fig10 with a 20 % film mismatch (test/control/test_dob_continuous.py) this
# brings RMS(delta - delta_ideal) from 28 % to 5 % above the continuous-time DOB (22.7 um);
# the lead doubles the weight of the newest (noisy) sample, so position noise shakes the
# voltages about twice as much from period to period.
# The paper_eq38 variant uses Eq 38 verbatim, F_known = m delta_d'' - b e' - S_d e + F_int.
# While F_dist_hat is also fed back in Eq 25 that counts the compensation twice:
# dF_dist_hat/dt = L (F_dist - 2 F_dist_hat), so only about half the disturbance is removed.
# The DOB's state is DobState, its constants Dob; dob_idle / dob_start / dob_end are all the
# period uses of it.


@kernel
def known_force(
    delta: float, velocity: float, f_ve: float, f_int: float, u1: float, u2: float,
    ref: tuple[float, float, float], S_d: float, b: float, mass: float, dob: Dob, film: Film,
) -> float:  # fmt: skip
    """F_known of the DOB (MODEL.md §6) for inputs u [V^2]; ``paper_eq38``: the paper's Eq 38,
    m delta_d'' - b e' - S_d e + F_int, with ref = (delta_d, delta_d', delta_d'')."""
    if int(dob.variant) == DobVariant.PAPER_EQ38:
        e, e_dot = delta - ref[0], velocity - ref[1]
        return mass * ref[2] - b * e_dot - S_d * e + f_int
    return f_int - f_ve - f_em(delta, u1, u2, film)


@kernel
def dob_update(
    estimate: float, p0: float, known0: float, momentum: float, known: float, h: float,
    phi: float, phi_ahead: float,
) -> tuple[float, float]:  # fmt: skip
    """F_dist_hat after a period of h [s] from p0, F_known0 to p, F_known (Eq 37, exact
    discretisation of L / (s + L) with phi = exp(-L h)), and its prediction one period ahead
    with the period's mean F_dist held (phi_ahead = exp(-L T))."""
    observed = (momentum - p0) / h - 0.5 * (known + known0)
    new = phi * estimate + (1.0 - phi) * observed
    return new, phi_ahead * new + (1.0 - phi_ahead) * observed


@kernel
def dob_start(s: DobState, momentum: float, known: float) -> DobState:
    """Open a period with p [kg m/s] and F_known [N] (with the inputs just chosen)."""
    return DobState(s.estimate, s.applied, momentum, known, True)


@kernel
def dob_end(s: DobState, momentum: float, known: float, h: float, dob: Dob) -> DobState:
    """Close the open period, of length h [s], with p and F_known (same inputs) at its end."""
    if not s.started:
        return s
    phi = dob.phi if h == dob.period else math.exp(-dob.gain * h)
    new, ahead = dob_update(s.estimate, s.p0, s.known0, momentum, known, h, phi, dob.phi)
    return DobState(new, ahead if dob.predict != 0.0 else new, 0.0, 0.0, False)


# --- the control period (Controller.step) ---------------------------------------------------


@kernel
def unexplained_force(
    f_dist: float, f_ve_hat: float, f_ve_true: float, delta: float, u1: float, u2: float,
    f_em_true: float, film: Film,
) -> float:  # fmt: skip
    """F_dist [N]: what the model does not explain in m delta'' = F_int - F_ve_hat
    - F_em_model(delta, u) + F_dist (MODEL.md §6), for the inputs u [V^2] held."""
    return f_dist + (f_ve_hat - f_ve_true) + (f_em(delta, u1, u2, film) - f_em_true)


@kernel
def _report(
    s: ControlState, z: Estimate, position: float, fve: float, S: float, sigma: float,
    infeasible: bool, r_delta: float, c: ControllerConstants,
) -> Report:  # fmt: skip
    e = position - (r_delta if math.isfinite(r_delta) else math.nan)
    f_hat = s.dob.estimate if c.dob.on != 0.0 else 0.0
    return Report(z.delta, z.velocity, z.gamma1, z.gamma2, fve, f_hat, s.S_d, S,
                  c.law.alpha * (s.u1 + s.u2), sigma, s.b, e, 1.0 if infeasible else 0.0,
                  s.V1, s.V2)  # fmt: skip


@kernel
def coast(
    s: ControlState, h: float, r_delta: float, fault: int, c: ControllerConstants
) -> tuple[ControlState, Report, int]:
    """Keep the last output; the estimates run on the model alone (over h [s]; nan: not),
    the DOB restarts."""
    o = s.observer
    if not o.valid:
        o = observer_reset(0.0, c.film)
    elif not math.isnan(h) and int(c.control.observer) != ObserverMode.EXACT:
        o = observer_predict(o, s.u1, s.u2, s.f_int, h, c.law.mass, c.control.observer, c.film)
    s = ControlState(o, dob_idle(), s.V1, s.V2, s.u1, s.u2, s.f_int,
                     s.t_last, s.S_d, s.b)  # fmt: skip
    fve = f_ve_hat(o.z.gamma1, o.z.gamma2, o.z.delta, c.film)
    return s, _report(s, o.z, o.z.delta, fve, s.S_d, 0.0, False, r_delta, c), fault


@kernel
def safe_stop(
    s: ControlState, r_delta: float, fault: int, c: ControllerConstants
) -> tuple[ControlState, Report, int]:
    """0 V and the estimates restart (from rest at 0 until the next valid measurement)."""
    o = ObserverState(s.observer.z, False, s.observer.last_delta, s.observer.prior1,
                      s.observer.prior2)  # fmt: skip
    s = ControlState(o, s.dob, 0.0, 0.0, 0.0, 0.0, s.f_int, s.t_last, s.S_d, s.b)
    return coast(s, math.nan, r_delta, fault, c)


@kernel
def control_period(
    s: ControlState, t: float, delta: float, force: float, ref: tuple[float, float, float],
    S_d: float, b: float, enabled: bool, truth: PlantX, c: ControllerConstants, gains: Gains,
) -> tuple[ControlState, Report, int]:  # fmt: skip
    """One control period (MODEL.md §5-6): measurement (t [s], delta [m], force [N]),
    reference ref = (delta_d, delta_d', delta_d''), impedance (S_d, b); ``truth``: the plant's
    state, used by the ``exact`` observer only. Returns the new state, the report and the
    :class:`Fault` (the period's safe reaction, if any).

    Per period: the observer predicts over the interval with the inputs held since, then folds
    in the measurement; the DOB closes the period before; the law gives u within
    [u_min, v_max^2]; the DOB opens the next period with them.
    """
    film, law_c, ctl = c.film, c.law, c.control
    fault = Fault.NONE.value
    if not (math.isfinite(S_d) and math.isfinite(b) and min(S_d, b) >= 0.0):
        S_d, b, fault = s.S_d, s.b, Fault.IMPEDANCE.value
    s = ControlState(s.observer, s.dob, s.V1, s.V2, s.u1, s.u2, s.f_int, s.t_last, S_d, b)
    r_delta = ref[0]
    if not math.isfinite(t) or t <= s.t_last:
        return coast(s, math.nan, r_delta, Fault.TIME.value, c)
    o, dob_s, h = s.observer, s.dob, t - s.t_last
    if h > MAX_GAP * ctl.period:  # the first measurement, or after a gap: restart
        o = ObserverState(o.z, False, o.last_delta, o.prior1, o.prior2)
        dob_s, h = dob_idle(), math.nan
    s = ControlState(o, dob_s, s.V1, s.V2, s.u1, s.u2, s.f_int, t, S_d, b)
    if not (math.isfinite(delta) and math.isfinite(force)):
        return coast(s, h, r_delta, Fault.MEASUREMENT.value, c)
    if not (math.isfinite(ref[0]) and math.isfinite(ref[1]) and math.isfinite(ref[2])):
        return coast(s, h, r_delta, Fault.REFERENCE.value, c)
    if abs(delta) >= film.d:
        return safe_stop(s, r_delta, Fault.BEYOND_FILMS.value, c)
    if int(ctl.observer) == ObserverMode.EXACT:
        z = Estimate(truth.delta, truth.velocity, truth.gamma1, truth.gamma2, 0.0)
        o = ObserverState(z, True, o.last_delta, o.prior1, o.prior2)
    else:
        if o.valid:  # the inputs held since the last measurement (and the DOB's estimate)
            fed = dob_s.applied if c.dob.on != 0.0 and c.dob.predict != 0.0 else 0.0
            o = observer_predict(o, s.u1, s.u2, s.f_int + fed, h, law_c.mass, ctl.observer,
                                 film)  # fmt: skip
        o = observer_correct(o, delta, h, ctl.period, ctl.observer, gains, film)
    z = o.z
    if not (math.isfinite(z.delta) and math.isfinite(z.velocity) and math.isfinite(z.gamma1)
            and math.isfinite(z.gamma2) and math.isfinite(z.dist)):  # fmt: skip
        return safe_stop(ControlState(o, dob_s, s.V1, s.V2, s.u1, s.u2, s.f_int, t, S_d, b),
                         r_delta, Fault.DIVERGED.value, c)  # fmt: skip
    # position terms use the measured delta (unbiased under model mismatch); the observer
    # supplies delta' and gamma
    fve = f_ve_hat(z.gamma1, z.gamma2, delta, film)
    momentum = law_c.mass * z.velocity
    if c.dob.on != 0.0:
        known = known_force(delta, z.velocity, fve, force, s.u1, s.u2, ref, S_d, b, law_c.mass,
                            c.dob, film)  # fmt: skip
        dob_s = dob_end(dob_s, momentum, known, h, c.dob)
    if not enabled or abs(r_delta) > ctl.travel_limit:
        fault = Fault.DISABLED.value if not enabled else Fault.TRAVEL.value
        out = LawOutput(0.0, 0.0, 0.0, S_d, 0.0, 0.0, enabled)
    else:
        cap1, cap2 = input_caps(delta, ctl, film)
        f_hat = dob_s.applied if c.dob.on != 0.0 else 0.0
        out = law(delta, delta - r_delta, z.velocity - ref[1], ref[2], fve, f_hat, S_d, b,
                  cap1, cap2, law_c)  # fmt: skip
    if not (math.isfinite(out.u1) and math.isfinite(out.u2)):
        return safe_stop(ControlState(o, dob_s, s.V1, s.V2, s.u1, s.u2, force, t, S_d, b),
                         r_delta, Fault.LAW.value, c)  # fmt: skip
    v1, v2 = pmin(math.sqrt(out.u1), ctl.v_max), pmin(math.sqrt(out.u2), ctl.v_max)
    u1, u2 = v1 * v1, v2 * v2  # V * V, not V ** 2: pow() is not correctly rounded
    if c.dob.on != 0.0:
        known = known_force(delta, z.velocity, fve, force, u1, u2, ref, S_d, b, law_c.mass,
                            c.dob, film)  # fmt: skip
        dob_s = dob_start(dob_s, momentum, known)
    s = ControlState(o, dob_s, v1, v2, u1, u2, force, t, S_d, b)
    return s, _report(s, z, delta, fve, out.S, out.sigma, out.infeasible, r_delta, c), fault
