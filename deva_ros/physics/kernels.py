"""The plant's arithmetic, written once: film forces, HV supply response, SDIRK3 sub-steps.

Functions of floats and named tuples of floats, so that numba compiles them
(``deva_ros.physics.jit``) and plain Python runs them unchanged. ``FilmModel``,
``Environment``, ``HVSupply``, ``Sensors`` and ``Plant`` hold state and call them; so do the
fused and the batch loops (``deva_ros.sim.loop``). The force laws are branch-free and also
take numpy arrays (element-wise).

Constants (built once per parameter set): :class:`Film`, :class:`Env`, :class:`Supply`,
:class:`Sensor`. State: :class:`PlantX` (the integrator's), :class:`SupplyState` (each
supply's). Results: :class:`Advanced`, :class:`Truth`.

Long because: the plant's compiled arithmetic is one unit of kernels calling kernels; split,
the equations of one model would be scattered.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from deva_ros.physics.jit import kernel
from deva_ros.physics.params import EnvironmentParams, FilmParams, SensorParams, SupplyParams

# Alexander's SDIRK3: gamma is the root of x^3 - 3x^2 + 3x/2 - 1/6 in (1/6, 1/2).
G = 0.43586652150845899942
C = (G, (1.0 + G) / 2.0, 1.0)
A21 = (1.0 - G) / 2.0
A31 = -(6.0 * G**2 - 16.0 * G + 1.0) / 4.0
A32 = (6.0 * G**2 - 20.0 * G + 5.0) / 4.0
NEWTON_MAX = 30  # Newton iterations per stage before giving up


class Film(NamedTuple):
    """Constants of the film model (MODEL.md §1-3); s = r_M - r_m."""

    d: float  # m, half ring spacing: x = d is the OFF-state cone height
    s: float  # m
    ss: float  # m^2, s^2
    l2: float  # lambda_2 = lambda_p / lambda_r
    il2: float  # 1 / lambda_2
    l2l2: float  # lambda_2^2
    k: float  # xi v / s^2 [m]
    C1: float  # Pa, Yeoh constants: C1, 2 C2, 3 C3, 6 C3
    C2x2: float
    C3x3: float
    C3x6: float
    D: float  # 1 / c0 (Eq 19)
    b1: float  # 1/s, B = -[v1 c1 / c0, v2 c2 / c0] (Eq 17)
    b2: float
    v1: float  # 1/s, relaxation rates (A = -diag(v1, v2))
    v2: float
    alpha: float  # N/(m V^2), Eq 11
    alpha_d: float  # N/V^2, alpha d
    t0: float  # m, undeformed thickness
    lr2: float  # lambda_r^2


def film_constants(p: FilmParams) -> Film:
    """The kernels' :class:`Film` of a parameter set."""
    s = p.r_M - p.r_m
    l2 = p.lambda_p / p.lambda_r
    alpha = p.alpha
    return Film(
        d=p.d, s=s, ss=s * s, l2=l2, il2=1.0 / l2, l2l2=l2 * l2, k=p.xi * p.volume / s**2,
        C1=p.C1, C2x2=2.0 * p.C2, C3x3=3.0 * p.C3, C3x6=6.0 * p.C3,
        D=1.0 + (p.c1 + p.c2) / p.c0, b1=-p.v1 * p.c1 / p.c0, b2=-p.v2 * p.c2 / p.c0,
        v1=p.v1, v2=p.v2, alpha=alpha, alpha_d=alpha * p.d, t0=p.t0, lr2=p.lambda_r**2,
    )  # fmt: skip


class Env(NamedTuple):
    """The environment's F_int (MODEL.md §4): constant force and a one-sided wall."""

    force: float  # N, constant external force
    contact: float  # 1: the wall is on
    sign: float  # +1: the wall blocks delta above its position, -1: below
    position: float  # m
    stiffness: float  # N/m
    damping: float  # N s/m


@functools.lru_cache(maxsize=256)
def env_constants(p: EnvironmentParams) -> Env:
    """The kernels' :class:`Env` of a parameter set."""
    sign = 1.0 if p.wall_side == "positive" else -1.0
    return Env(p.external_force, float(p.contact_enabled), sign, p.wall_position,
               p.wall_stiffness, p.wall_damping)  # fmt: skip


class Supply(NamedTuple):
    """Constants of one HV supply (MODEL.md §8)."""

    decay: float  # 1/s, 2 pi f_c
    slew: float  # V/s
    band: float  # V, slew / decay: beyond this error the slew limit holds
    watchdog: float  # 1: the watchdog is on
    timeout: float  # s, command age that fires it
    ramp: float  # V/s, its ramp-down rate (at most the slew rate)
    check: float  # 1: breakdown check on
    field: float  # V/m, breakdown field
    v_max: float  # V, output limit


@functools.lru_cache(maxsize=256)
def supply_constants(p: SupplyParams) -> Supply:
    """The kernels' :class:`Supply` of a parameter set."""
    decay = 2.0 * math.pi * p.bandwidth_hz
    return Supply(decay, p.slew_rate, p.slew_rate / decay, float(p.watchdog_enabled),
                  p.watchdog_timeout, min(p.watchdog_ramp_rate, p.slew_rate),
                  float(p.breakdown_check), p.breakdown_field, p.v_max)  # fmt: skip


class SupplyState(NamedTuple):
    """One supply now; a breakdown trip is latched while ``trip_field`` > 0."""

    voltage: float  # V, output
    target: float  # V, last valid command after clamping
    last: float  # s, time of that command (-inf: none yet)
    watchdog: float  # 1 while the watchdog holds / ramps the output to 0 V
    trip_field: float  # V/m, field V / t that tripped it (0: healthy)
    trip_voltage: float  # V, output at the trip


class Sensor(NamedTuple):
    """Encoder and load cell: noise standard deviations and resolutions (0: ideal)."""

    position_noise: float  # m
    force_noise: float  # N
    position_resolution: float  # m
    force_resolution: float  # N


@functools.lru_cache(maxsize=256)
def sensor_constants(p: SensorParams) -> Sensor:
    """The kernels' :class:`Sensor` of a parameter set."""
    return Sensor(p.position_noise, p.force_noise, p.position_resolution, p.force_resolution)


class PlantX(NamedTuple):
    """The integrator's state."""

    delta: float  # m
    velocity: float  # m/s
    gamma1: float  # N, viscoelastic internal state (Eq 14)
    gamma2: float


class Advanced(NamedTuple):
    """Result of :func:`advance`: on a failed stage, the state of the last completed
    sub-step (``ok`` False)."""

    ok: bool
    t: float  # s
    x: PlantX
    s1: SupplyState
    s2: SupplyState
    f_int: float  # N, F_int at the end (with the input force held)


class Truth(NamedTuple):
    """Ground truth of the plant (the plant_state vector: ``contract.PLANT_STATE_NAMES``)."""

    delta: float  # m
    delta_dot: float  # m/s
    gamma1: float  # N
    gamma2: float  # N
    F_ve: float  # N, viscoelastic force
    F_em: float  # N, electric force (Eq 20)
    F_int: float  # N, interaction force
    V1: float  # V, supply outputs
    V2: float
    E1: float  # V/m, field V_i / t_i in each film
    E2: float
    fault: float  # 1 while a supply is tripped


# --- films (Eq 2-21) ------------------------------------------------------------------------


@kernel
def f_qs_slope(x: float, film: Film) -> tuple[float, float]:
    """F_qs(x) [N] of one film (Eq 6) and dF_qs/dx [N/m]."""
    l2, il2 = film.l2, film.il2
    q = (1.0 + (x / film.s) ** 2) ** 0.5  # sqrt(1 + x^2 / (r_M - r_m)^2)
    dq = x / (film.ss * q)
    l1 = l2 * q
    il1 = 1.0 / l1
    inv = il1 * il1 * il2 * il2
    I1 = l1 * l1 + film.l2l2 + inv - 3.0  # first invariant minus 3
    W = film.C1 + film.C2x2 * I1 + film.C3x3 * I1 * I1  # sum_i i C_i I1^(i-1)
    T = l1 * l2 - il1 * il1 * il1 * il2  # lambda_1 lambda_2 - lambda_1^-3 lambda_2^-1
    Gx = x / q
    dl1 = l2 * dq
    dI1 = (2.0 * l1 - 2.0 * inv * il1) * dl1
    dW = (film.C2x2 + film.C3x6 * I1) * dI1
    dT = (l2 + 3.0 * il1**4 * il2) * dl1
    dG = (q - x * dq) / (q * q)
    return film.k * W * T * Gx, film.k * (dW * T * Gx + W * dT * Gx + W * T * dG)


@kernel
def f_qs(x: float, film: Film) -> float:
    """F_qs(x) [N] of one film (Eq 6), without the slope."""
    l2, il2 = film.l2, film.il2
    q: float = (1.0 + (x / film.s) ** 2) ** 0.5
    l1 = l2 * q
    il1 = 1.0 / l1
    inv = il1 * il1 * il2 * il2
    I1 = l1 * l1 + film.l2l2 + inv - 3.0
    W = film.C1 + film.C2x2 * I1 + film.C3x3 * I1 * I1
    T = l1 * l2 - il1 * il1 * il1 * il2
    return film.k * W * T * (x / q)


@kernel
def f_in_slope(delta: float, film: Film) -> tuple[float, float]:
    """Fin(delta) = F_qs(d + delta) - F_qs(d - delta) [N] and dFin/ddelta [N/m]."""
    f1, k1 = f_qs_slope(film.d + delta, film)
    f2, k2 = f_qs_slope(film.d - delta, film)
    return f1 - f2, k1 + k2


@kernel
def f_in(delta: float, film: Film) -> float:
    """Fin(delta) [N] (MODEL.md §3)."""
    return f_qs(film.d + delta, film) - f_qs(film.d - delta, film)


@kernel
def thickness(x: float, film: Film) -> float:
    """Stretched film thickness t0 / (lambda_r^2 lambda_1 lambda_2) [m] at cone height x."""
    l1: float = film.l2 * (1.0 + (x / film.s) ** 2) ** 0.5
    return film.t0 / (film.lr2 * l1 * film.l2)


@kernel
def f_em(delta: float, u1: float, u2: float, film: Film) -> float:
    """F_em = alpha d (u2 - u1) - alpha delta (u1 + u2) [N] (Eq 20), u = V^2."""
    return film.alpha * (film.d * (u2 - u1) - delta * (u1 + u2))


@kernel
def f_ve(gamma1: float, gamma2: float, fin: float, film: Film) -> float:
    """F_ve = C gamma + D Fin [N] (Eq 15)."""
    return gamma1 + gamma2 + film.D * fin


@kernel
def relaxed_gamma(fin: float, film: Film) -> tuple[float, float]:
    """gamma at rest under a constant Fin (gamma' = 0), where F_ve = Fin."""
    return film.b1 * fin / film.v1, film.b2 * fin / film.v2


@kernel
def gamma_hold(v: float, b: float, h: float) -> tuple[float, float, float]:
    """Exact discretisation of gamma' = -v gamma + b Fin over h [s] with Fin linear in time
    (first-order hold): (phi, b0, b1) with gamma(h) = phi gamma(0) + b0 Fin(0) + b1 Fin(h)."""
    phi = math.exp(-v * h)
    k0 = -math.expm1(-v * h) / v  # int_0^h e^{-v(h-tau)} dtau
    x = v * h
    if x < 1e-2:  # series of 1/v - k0/(v h): the difference cancels for small v h
        k1 = h * (0.5 - x / 6.0 + x * x / 24.0 - x**3 / 120.0 + x**4 / 720.0)
    else:
        k1 = 1.0 / v - k0 / x  # int_0^h e^{-v(h-tau)} tau/h dtau
    return phi, b * (k0 - k1), b * k1


# --- environment, sensors -------------------------------------------------------------------


@kernel
def env_force(delta: float, velocity: float, f_input: float, env: Env) -> tuple[float, ...]:
    """F_int [N], dF_int/ddelta [N/m], dF_int/ddelta' [N s/m]: the constant force, the input
    force of this instant and the wall (it pushes, it never pulls); positive F_int pushes
    delta positive (Eq 21)."""
    f = env.force + f_input
    if env.contact == 0.0:
        return f, 0.0, 0.0
    sign = env.sign
    penetration = sign * (delta - env.position)
    if penetration <= 0.0:
        return f, 0.0, 0.0
    contact = max(env.stiffness * penetration + sign * env.damping * velocity, 0.0)
    if contact == 0.0:
        return f, 0.0, 0.0
    return f - sign * contact, -env.stiffness, -env.damping


@kernel
def quantise(value: float, step: float) -> float:
    """Round to the nearest multiple of step (half to even; step 0 leaves the value)."""
    return np.rint(value / step) * step if step > 0.0 else value


@kernel
def measure(
    delta: float, force: float, noise_delta: float, noise_force: float, sensor: Sensor
) -> tuple[float, float]:
    """(measured position [m], measured force [N]) with standard-normal draws for the noise."""
    if sensor.position_noise > 0.0:
        delta += sensor.position_noise * noise_delta
    if sensor.force_noise > 0.0:
        force += sensor.force_noise * noise_force
    return quantise(delta, sensor.position_resolution), quantise(force, sensor.force_resolution)


# --- HV supplies (MODEL.md §8) --------------------------------------------------------------


@kernel
def supply_command(s: SupplyState, value: float, t: float, sup: Supply) -> SupplyState:
    """A valid (finite, >= 0) command [V] received at t [s]: clamped to v_max, the watchdog
    released; a tripped supply ignores it."""
    if s.trip_field > 0.0:
        return s
    return SupplyState(s.voltage, min(value, sup.v_max), t, 0.0, 0.0, 0.0)


@kernel
def supply_response(v0: float, target: float, tau: float, sup: Supply) -> float:
    """Output [V] tau [s] after v0 of V' = clip(2 pi f_c (target - V), +-slew_rate)."""
    error = target - v0
    excess = abs(error) - sup.band  # above the linear band the slew limit holds
    if excess > 0.0:
        t_slew = excess / sup.slew
        if tau <= t_slew:
            return v0 + math.copysign(sup.slew * tau, error)
        error = math.copysign(sup.band, error)
        tau -= t_slew
    return target - error * math.exp(-sup.decay * tau)


@kernel
def supply_after(
    v0: float, target: float, active: float, tau: float, fire: float, sup: Supply
) -> float:
    """Output [V] tau [s] into a step: the response, then the watchdog ramp once it fires."""
    if active != 0.0:
        return max(0.0, v0 - sup.ramp * tau)
    if tau <= fire:
        return supply_response(v0, target, tau, sup)
    return max(0.0, supply_response(v0, target, fire, sup) - sup.ramp * (tau - fire))


@kernel
def watchdog_fire(h: float, t_end: float, s: SupplyState, sup: Supply) -> float:
    """Time [s] into a step of h ending at t_end at which the watchdog fires (inf: never)."""
    if sup.watchdog != 0.0 and s.watchdog == 0.0:
        return max(0.0, s.last + sup.timeout - (t_end - h))
    return math.inf


@kernel
def supply_stages(h: float, t_end: float, s: SupplyState, sup: Supply) -> tuple[float, ...]:
    """Advance one supply by h [s] to t_end [s]: the outputs [V] at the three SDIRK stage
    times (the last is the new output) and the new watchdog flag."""
    if s.trip_field > 0.0:
        return 0.0, 0.0, 0.0, s.watchdog
    fire = watchdog_fire(h, t_end, s, sup)
    va = supply_after(s.voltage, s.target, s.watchdog, C[0] * h, fire, sup)
    vb = supply_after(s.voltage, s.target, s.watchdog, C[1] * h, fire, sup)
    vc = supply_after(s.voltage, s.target, s.watchdog, h, fire, sup)
    return va, vb, vc, 1.0 if fire < h else s.watchdog


@kernel
def breakdown(s: SupplyState, thick: float, sup: Supply) -> SupplyState:
    """Latch a trip (output 0 V) if V / t exceeds the breakdown field (t: thickness [m])."""
    if sup.check == 0.0 or s.trip_field > 0.0:
        return s
    field = s.voltage / thick
    if field > sup.field:
        return SupplyState(0.0, s.target, s.last, s.watchdog, field, s.voltage)
    return s


# --- output dynamics (Eq 21), SDIRK3 ----------------------------------------------------------


@kernel
def solve_stage(
    r: PlantX, hg: float, u1: float, u2: float, guess: float, mass: float, f_input: float,
    f_dist: float, film: Film, env: Env,
) -> tuple[PlantX, bool]:  # fmt: skip
    """Solve X = r + hg f(X) for X by Newton in delta; returns (X, converged).

    Inside the stage  gamma_k = (r_gk + hg B_k Fin) / (1 + hg v_k),  w = (delta - r_d) / hg,
    and the residual  m (delta - r_d - hg r_w) / hg^2 - F(delta) = 0  with the net force
    F = F_int + F_dist - F_ve - F_em (``f_input``: the input part of F_int, ``f_dist``: the
    unmeasured disturbance [N]).
    """
    b1, b2, D = film.b1, film.b2, film.D
    q1, q2 = 1.0 / (1.0 + hg * film.v1), 1.0 / (1.0 + hg * film.v2)
    alpha_u = film.alpha * (u1 + u2)
    f_em0 = film.alpha_d * (u2 - u1)
    inertia = mass / (hg * hg)
    delta, step, fin, kin, ok = guess, 0.0, 0.0, 0.0, False
    for _ in range(NEWTON_MAX):
        fin, kin = f_in_slope(delta, film)
        g1 = (r.gamma1 + hg * b1 * fin) * q1
        g2 = (r.gamma2 + hg * b2 * fin) * q2
        w = (delta - r.delta) / hg
        f_int, k_int, c_int = env_force(delta, w, f_input, env)
        net = f_int + f_dist - (g1 + g2 + D * fin) - (f_em0 - delta * alpha_u)
        residual = inertia * (delta - r.delta - hg * r.velocity) - net
        slope_ve = hg * (b1 * q1 + b2 * q2) * kin + D * kin
        jac = inertia - (k_int + c_int / hg - slope_ve + alpha_u)
        step = residual / jac
        delta -= step
        if abs(step) <= 1e-15 + 1e-13 * abs(delta):
            ok = True
            break
    fin -= kin * step  # Fin at the converged delta, to O(step^2)
    g1 = (r.gamma1 + hg * b1 * fin) * q1
    g2 = (r.gamma2 + hg * b2 * fin) * q2
    return PlantX(delta, (delta - r.delta) / hg, g1, g2), ok


@kernel
def sdirk_step(
    x0: PlantX, h: float, va: tuple[float, float, float], vb: tuple[float, float, float],
    mass: float, f_input: float, f_dist: float, film: Film, env: Env,
) -> tuple[PlantX, bool]:  # fmt: skip
    """One SDIRK3 step of length h [s] with the supply outputs va, vb [V] at the stage
    times; returns (x, converged)."""
    hg, (d0, w0, g10, g20) = h * G, x0
    X, ok1 = solve_stage(x0, hg, va[0] * va[0], vb[0] * vb[0], d0, mass, f_input, f_dist,
                         film, env)  # fmt: skip
    k1 = ((X[0] - d0) / hg, (X[1] - w0) / hg, (X[2] - g10) / hg, (X[3] - g20) / hg)
    a = h * A21
    r = PlantX(d0 + a * k1[0], w0 + a * k1[1], g10 + a * k1[2], g20 + a * k1[3])
    Y, ok2 = solve_stage(r, hg, va[1] * va[1], vb[1] * vb[1], X.delta, mass, f_input, f_dist,
                         film, env)  # fmt: skip
    k2 = ((Y[0] - r[0]) / hg, (Y[1] - r[1]) / hg, (Y[2] - r[2]) / hg, (Y[3] - r[3]) / hg)
    a, b = h * A31, h * A32
    r = PlantX(d0 + a * k1[0] + b * k2[0], w0 + a * k1[1] + b * k2[1],
               g10 + a * k1[2] + b * k2[2], g20 + a * k1[3] + b * k2[3])  # fmt: skip
    Z, ok3 = solve_stage(r, hg, va[2] * va[2], vb[2] * vb[2], Y.delta, mass, f_input, f_dist,
                         film, env)  # fmt: skip
    return Z, ok1 and ok2 and ok3


@kernel
def advance(
    n: int, h: float, t0: float, x: PlantX, s1: SupplyState, s2: SupplyState, mass: float,
    f_input: float, f_dist: float, film: Film, env: Env, sup: Supply,
) -> Advanced:  # fmt: skip
    """n SDIRK3 sub-steps of h [s] from time t0 [s], with the input and disturbance forces
    [N] held; a supply trips (latched) where V / t exceeds the breakdown field."""
    t, ok = t0, True
    for i in range(1, n + 1):
        t_end = t0 + i * h
        a1, b1, c1, w1 = supply_stages(h, t_end, s1, sup)
        a2, b2, c2, w2 = supply_stages(h, t_end, s2, sup)
        s1 = SupplyState(c1, s1.target, s1.last, w1, s1.trip_field, s1.trip_voltage)
        s2 = SupplyState(c2, s2.target, s2.last, w2, s2.trip_field, s2.trip_voltage)
        y, ok = sdirk_step(x, h, (a1, b1, c1), (a2, b2, c2), mass, f_input, f_dist, film, env)
        if not ok:
            break
        x, t = y, t_end
        s1 = breakdown(s1, thickness(film.d + x.delta, film), sup)
        s2 = breakdown(s2, thickness(film.d - x.delta, film), sup)
    return Advanced(ok, t, x, s1, s2, env_force(x.delta, x.velocity, f_input, env)[0])


@kernel
def truth(x: PlantX, f_int: float, s1: SupplyState, s2: SupplyState, film: Film) -> Truth:
    """The plant's ground truth at state x with F_int [N] and the supplies' outputs."""
    v1, v2 = s1.voltage, s2.voltage
    fault = 1.0 if s1.trip_field > 0.0 or s2.trip_field > 0.0 else 0.0
    return Truth(
        x.delta, x.velocity, x.gamma1, x.gamma2,
        f_ve(x.gamma1, x.gamma2, f_in(x.delta, film), film), f_em(x.delta, v1 * v1, v2 * v2, film),
        f_int, v1, v2, v1 / thickness(film.d + x.delta, film),
        v2 / thickness(film.d - x.delta, film), fault,
    )  # fmt: skip


@kernel
def at_rest(delta: float, film: Film) -> PlantX:
    """At rest at delta [m] with relaxed films."""
    g1, g2 = relaxed_gamma(f_in(delta, film), film)
    return PlantX(delta, 0.0, g1, g2)
