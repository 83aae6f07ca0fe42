"""Pure-float kernels of the plant: film forces, HV supply response, SDIRK3 sub-steps.

These are the plant's arithmetic with no objects: arguments and results are floats and tuples
of floats, so that numba can compile them (``deva_ros.physics.jit``) and plain Python runs
them unchanged. The expressions are those of ``films.py``, ``supply.py`` and ``environment.py``
term for term (same operation order, so the Python path gives the same bits as the classes).

Constant tuples (built by ``Plant``):
- FILM = (d, s, s^2, lambda_2, 1/lambda_2, lambda_2^2, xi v / s^2, C1, 2 C2, 3 C3, 6 C3, D,
  B1, B2, v1, v2, alpha, alpha d, t0, lambda_r^2), s = r_M - r_m;
- ENV = (constant external force, contact on (1/0), wall side sign, wall position, wall
  stiffness, wall damping);
- SUP = (2 pi f_c, slew rate, linear band slew / (2 pi f_c), watchdog on (1/0), watchdog
  timeout, ramp rate, breakdown check on (1/0), breakdown field);
- a supply's state = (voltage, target, last command time, watchdog active (1/0), tripped (1/0)).
"""

from __future__ import annotations

import math

from deva_ros.physics.jit import kernel

Tup = tuple[float, ...]

# Alexander's SDIRK3: gamma is the root of x^3 - 3x^2 + 3x/2 - 1/6 in (1/6, 1/2).
G = 0.43586652150845899942
C = (G, (1.0 + G) / 2.0, 1.0)
A21 = (1.0 - G) / 2.0
A31 = -(6.0 * G**2 - 16.0 * G + 1.0) / 4.0
A32 = (6.0 * G**2 - 20.0 * G + 5.0) / 4.0
NEWTON_MAX = 30  # Newton iterations per stage before giving up


@kernel
def f_qs_slope(x: float, film: Tup) -> tuple[float, float]:
    """F_qs(x) [N] of one film (Eq 6) and dF_qs/dx [N/m]."""
    s, ss, l2, il2, l2l2, k, C1, C2x2, C3x3, C3x6 = film[1:11]
    q = (1.0 + (x / s) ** 2) ** 0.5  # sqrt(1 + x^2 / (r_M - r_m)^2)
    dq = x / (ss * q)
    l1 = l2 * q
    il1 = 1.0 / l1
    inv = il1 * il1 * il2 * il2
    I1 = l1 * l1 + l2l2 + inv - 3.0  # first invariant minus 3
    W = C1 + C2x2 * I1 + C3x3 * I1 * I1  # sum_i i C_i I1^(i-1)
    T = l1 * l2 - il1 * il1 * il1 * il2
    Gx = x / q
    dl1 = l2 * dq
    dI1 = (2.0 * l1 - 2.0 * inv * il1) * dl1
    dW = (C2x2 + C3x6 * I1) * dI1
    dT = (l2 + 3.0 * il1**4 * il2) * dl1
    dG = (q - x * dq) / (q * q)
    return k * W * T * Gx, k * (dW * T * Gx + W * dT * Gx + W * T * dG)


@kernel
def f_qs(x: float, film: Tup) -> float:
    """F_qs(x) [N] of one film (Eq 6), without the slope."""
    s, l2 = film[1], film[3]
    il2, l2l2, k, C1, C2x2, C3x3 = film[4:10]
    q = (1.0 + (x / s) ** 2) ** 0.5
    l1 = l2 * q
    il1 = 1.0 / l1
    inv = il1 * il1 * il2 * il2
    I1 = l1 * l1 + l2l2 + inv - 3.0
    W = C1 + C2x2 * I1 + C3x3 * I1 * I1
    T = l1 * l2 - il1 * il1 * il1 * il2
    return k * W * T * (x / q)


@kernel
def f_in_slope(delta: float, film: Tup) -> tuple[float, float]:
    """Fin(delta) = F_qs(d + delta) - F_qs(d - delta) [N] and dFin/ddelta [N/m]."""
    f1, k1 = f_qs_slope(film[0] + delta, film)
    f2, k2 = f_qs_slope(film[0] - delta, film)
    return f1 - f2, k1 + k2


@kernel
def f_in(delta: float, film: Tup) -> float:
    """Fin(delta) [N] (MODEL.md §3)."""
    return f_qs(film[0] + delta, film) - f_qs(film[0] - delta, film)


@kernel
def thickness(x: float, film: Tup) -> float:
    """Stretched film thickness t0 / (lambda_r^2 lambda_1 lambda_2) [m] at cone height x."""
    l2 = film[3]
    l1 = l2 * (1.0 + (x / film[1]) ** 2) ** 0.5
    return film[18] / (film[19] * l1 * l2)


@kernel
def env_force(delta: float, velocity: float, f_input: float, env: Tup) -> Tup:
    """F_int [N], dF_int/ddelta [N/m], dF_int/ddelta' [N s/m] (environment.py)."""
    f = env[0] + f_input
    if env[1] == 0.0:
        return f, 0.0, 0.0
    sign = env[2]
    penetration = sign * (delta - env[3])
    if penetration <= 0.0:
        return f, 0.0, 0.0
    contact = max(env[4] * penetration + sign * env[5] * velocity, 0.0)  # pushes, never pulls
    if contact == 0.0:
        return f, 0.0, 0.0
    return f - sign * contact, -env[4], -env[5]


@kernel
def supply_response(v0: float, target: float, tau: float, sup: Tup) -> float:
    """Output [V] tau [s] after v0 of V' = clip(2 pi f_c (target - V), +-slew_rate)."""
    decay, slew, band = sup[0], sup[1], sup[2]
    error = target - v0
    excess = abs(error) - band  # above the linear band the slew limit holds
    if excess > 0.0:
        t_slew = excess / slew
        if tau <= t_slew:
            return v0 + math.copysign(slew * tau, error)
        error = math.copysign(band, error)
        tau -= t_slew
    return target - error * math.exp(-decay * tau)


@kernel
def supply_after(
    v0: float, target: float, active: float, tau: float, fire: float, sup: Tup
) -> float:
    """Output [V] tau [s] into a step: the response, then the watchdog ramp once it fires."""
    if active != 0.0:
        return max(0.0, v0 - sup[5] * tau)
    if tau <= fire:
        return supply_response(v0, target, tau, sup)
    return max(0.0, supply_response(v0, target, fire, sup) - sup[5] * (tau - fire))


@kernel
def supply_stages(h: float, t_end: float, state: Tup, sup: Tup) -> Tup:
    """Advance one supply by h [s] to t_end [s]: the outputs [V] at the three SDIRK stage
    times (the last is the new output) and the new watchdog flag."""
    v0, target, last, active, tripped = state
    if tripped != 0.0:
        return 0.0, 0.0, 0.0, active
    fire = math.inf  # time into the step at which the watchdog fires
    if sup[3] != 0.0 and active == 0.0:
        fire = max(0.0, last + sup[4] - (t_end - h))
    va = supply_after(v0, target, active, C[0] * h, fire, sup)
    vb = supply_after(v0, target, active, C[1] * h, fire, sup)
    vc = supply_after(v0, target, active, h, fire, sup)
    return va, vb, vc, 1.0 if fire < h else active


@kernel
def solve_stage(
    r: Tup, hg: float, u1: float, u2: float, guess: float, mass: float, forces: Tup,
    film: Tup, env: Tup,
) -> Tup:  # fmt: skip
    """Solve X = r + hg f(X) for X = (delta, delta', gamma1, gamma2) by Newton in delta.

    Inside the stage  gamma_k = (r_gk + hg B_k Fin) / (1 + hg v_k),  w = (delta - r_d) / hg,
    and the residual  m (delta - r_d - hg r_w) / hg^2 - F(delta) = 0  with the net force
    F = F_int + F_dist - F_ve - F_em. ``forces`` = (f_input, f_dist) [N]. Returns
    (delta, delta', gamma1, gamma2, converged 1/0).
    """
    f_input, f_dist = forces
    D, b1, b2, v1, v2, alpha = film[11:17]
    q1, q2 = 1.0 / (1.0 + hg * v1), 1.0 / (1.0 + hg * v2)
    rd, rw, rg1, rg2 = r
    alpha_u = alpha * (u1 + u2)
    f_em0 = film[17] * (u2 - u1)
    inertia = mass / (hg * hg)
    delta, step, fin, kin, ok = guess, 0.0, 0.0, 0.0, 0.0
    for _ in range(NEWTON_MAX):
        fin, kin = f_in_slope(delta, film)
        g1 = (rg1 + hg * b1 * fin) * q1
        g2 = (rg2 + hg * b2 * fin) * q2
        w = (delta - rd) / hg
        f_int, k_int, c_int = env_force(delta, w, f_input, env)
        net = f_int + f_dist - (g1 + g2 + D * fin) - (f_em0 - delta * alpha_u)
        residual = inertia * (delta - rd - hg * rw) - net
        slope_ve = hg * (b1 * q1 + b2 * q2) * kin + D * kin
        jac = inertia - (k_int + c_int / hg - slope_ve + alpha_u)
        step = residual / jac
        delta -= step
        if abs(step) <= 1e-15 + 1e-13 * abs(delta):
            ok = 1.0
            break
    fin -= kin * step  # Fin at the converged delta, to O(step^2)
    g1 = (rg1 + hg * b1 * fin) * q1
    g2 = (rg2 + hg * b2 * fin) * q2
    return delta, (delta - rd) / hg, g1, g2, ok


@kernel
def sdirk_step(x0: Tup, h: float, va: Tup, vb: Tup, mass: float, forces: Tup, film: Tup,
               env: Tup) -> Tup:  # fmt: skip
    """One SDIRK3 step of length h [s] from x0 = (delta, delta', gamma1, gamma2), with the
    supply outputs va, vb [V] at the stage times; returns (x, converged 1/0)."""
    hg = h * G
    d0, w0, g10, g20 = x0
    X = solve_stage(x0, hg, va[0] * va[0], vb[0] * vb[0], d0, mass, forces, film, env)
    k1 = ((X[0] - d0) / hg, (X[1] - w0) / hg, (X[2] - g10) / hg, (X[3] - g20) / hg)
    a = h * A21
    r = (d0 + a * k1[0], w0 + a * k1[1], g10 + a * k1[2], g20 + a * k1[3])
    Y = solve_stage(r, hg, va[1] * va[1], vb[1] * vb[1], X[0], mass, forces, film, env)
    k2 = ((Y[0] - r[0]) / hg, (Y[1] - r[1]) / hg, (Y[2] - r[2]) / hg, (Y[3] - r[3]) / hg)
    a, b = h * A31, h * A32
    r = (d0 + a * k1[0] + b * k2[0], w0 + a * k1[1] + b * k2[1],
         g10 + a * k1[2] + b * k2[2], g20 + a * k1[3] + b * k2[3])  # fmt: skip
    Z = solve_stage(r, hg, va[2] * va[2], vb[2] * vb[2], Y[0], mass, forces, film, env)
    return Z[0], Z[1], Z[2], Z[3], X[4] * Y[4] * Z[4]


@kernel
def breakdown(voltage: float, thick: float, sup: Tup) -> float:
    """The field V / t [V/m] if it exceeds the breakdown field (a trip), else 0."""
    if sup[6] == 0.0:
        return 0.0
    field = voltage / thick
    return field if field > sup[7] else 0.0


@kernel
def advance(
    n: int, h: float, t0: float, x: Tup, s1: Tup, s2: Tup, mass: float, forces: Tup,
    film: Tup, env: Tup, sup: Tup,
) -> Tup:  # fmt: skip
    """n SDIRK3 sub-steps of h [s] from time t0 [s], state x and supply states s1, s2.

    Returns (converged 1/0, t, delta, delta', gamma1, gamma2, then per supply: voltage,
    watchdog active, tripped, and the field [V/m] and voltage [V] of a trip in this call).
    On a failed stage the state is that of the last completed sub-step.
    """
    d = film[0]
    v1, tg1, last1, wd1, tr1 = s1
    v2, tg2, last2, wd2, tr2 = s2
    trip = [0.0, 0.0, 0.0, 0.0]  # field, voltage of a new trip, per supply
    t, ok = t0, 1.0
    for i in range(1, n + 1):
        t_end = t0 + i * h
        a1, b1, c1, wd1 = supply_stages(h, t_end, (v1, tg1, last1, wd1, tr1), sup)
        a2, b2, c2, wd2 = supply_stages(h, t_end, (v2, tg2, last2, wd2, tr2), sup)
        v1, v2 = c1, c2
        y = sdirk_step(x, h, (a1, b1, c1), (a2, b2, c2), mass, forces, film, env)
        if y[4] == 0.0:
            ok = 0.0
            break
        x, t = (y[0], y[1], y[2], y[3]), t_end
        if tr1 == 0.0:
            field = breakdown(v1, thickness(d + x[0], film), sup)
            if field > 0.0:
                trip[0], trip[1], tr1, v1 = field, v1, 1.0, 0.0
        if tr2 == 0.0:
            field = breakdown(v2, thickness(d - x[0], film), sup)
            if field > 0.0:
                trip[2], trip[3], tr2, v2 = field, v2, 1.0, 0.0
    return (ok, t, x[0], x[1], x[2], x[3], v1, wd1, tr1, trip[0], trip[1],
            v2, wd2, tr2, trip[2], trip[3])  # fmt: skip
