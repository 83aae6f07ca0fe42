"""Pure-float kernels of the controller (compiled by numba when installed, see
``deva_ros.physics.jit``); the arithmetic of ``observer.StateObserver`` term for term."""

from __future__ import annotations

from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import Film, f_em, f_in, f_ve, thickness

Tup = tuple[float, ...]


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
def predict(z: Tup, u1: float, u2: float, f_int: float, h: float, mass: float, film: Film) -> Tup:
    """RK4 over h [s] of z = [delta, delta', gamma1, gamma2, d] with u [V^2] and F_int [N]
    held (d constant)."""
    d0, w0, g10, g20, dist = z
    f = f_int + dist
    a1, b1, c1, e1 = model_rhs(d0, w0, g10, g20, u1, u2, f, mass, film)
    hh = 0.5 * h
    a2, b2, c2, e2 = model_rhs(d0 + hh * a1, w0 + hh * b1, g10 + hh * c1, g20 + hh * e1,
                               u1, u2, f, mass, film)  # fmt: skip
    a3, b3, c3, e3 = model_rhs(d0 + hh * a2, w0 + hh * b2, g10 + hh * c2, g20 + hh * e2,
                               u1, u2, f, mass, film)  # fmt: skip
    a4, b4, c4, e4 = model_rhs(d0 + h * a3, w0 + h * b3, g10 + h * c3, g20 + h * e3,
                               u1, u2, f, mass, film)  # fmt: skip
    s = h / 6.0
    return (
        d0 + s * (a1 + 2.0 * (a2 + a3) + a4),
        w0 + s * (b1 + 2.0 * (b2 + b3) + b4),
        g10 + s * (c1 + 2.0 * (c2 + c3) + c4),
        g20 + s * (e1 + 2.0 * (e2 + e3) + e4),
        dist,
    )


# --- impedance law, observer correction, DOB (MODEL.md §5-6) ------------------------------
# LAW = (alpha, d, m, u_min, 2 alpha d, mode: 0 co_contraction, 1 stiffness, 2 paper_sigma)
LAW_MODES = ("co_contraction", "stiffness", "paper_sigma")


@kernel
def pmax(a: float, b: float) -> float:
    """max(a, b) with Python's semantics (a unless b > a; so NaN handling is the same)."""
    return b if b > a else a


@kernel
def pmin(a: float, b: float) -> float:
    """min(a, b) with Python's semantics (a unless b < a)."""
    return b if b < a else a


@kernel
def split(f_em_star: float, delta: float, S_c: float, law_c: Tup) -> tuple[float, float]:
    """Inputs (u1, u2) [V^2] giving F_em* at delta with common mode alpha (u1 + u2) = S_c."""
    d, k = law_c[1], law_c[4]
    return (S_c * (d - delta) - f_em_star) / k, (S_c * (d + delta) + f_em_star) / k


@kernel
def raised_stiffness(f0: float, delta: float, e: float, S_d: float, law_c: Tup) -> Tup:
    """Smallest S >= S_d with both inputs >= u_min when S replaces S_d ('stiffness' mode);
    returns (S, feasible 1/0). u_i 2 alpha d = S slope_i + offset_i."""
    d, floor = law_c[1], law_c[4] * law_c[3]
    slope1, offset1 = d - delta - e, -f0
    slope2, offset2 = d + delta + e, f0
    S = S_d
    if slope1 > 0.0:
        S = pmax(S, (floor - offset1) / slope1)
    if slope2 > 0.0:
        S = pmax(S, (floor - offset2) / slope2)
    ok1 = slope1 > 0.0 or S * slope1 + offset1 >= floor
    ok2 = slope2 > 0.0 or S * slope2 + offset2 >= floor
    return S, 1.0 if ok1 and ok2 else 0.0


@kernel
def law(
    delta: float, e: float, e_dot: float, accel_d: float, f_ve_hat: float, f_dist_hat: float,
    S_d: float, b: float, cap1: float, cap2: float, law_c: Tup,
) -> Tup:  # fmt: skip
    """Impedance law with admissibility (Eq 25-32, MODEL.md §5) capped at u_i <= cap_i [V^2].

    Returns (u1, u2, F_em*, S, S_c, sigma, infeasible 1/0)."""
    alpha, d, mass, u_min, k, mode = law_c
    f0 = -f_ve_hat - mass * accel_d + b * e_dot + f_dist_hat  # F_em* without S e (Eq 25)
    f_star = f0 + S_d * e
    u1, u2 = split(f_star, delta, S_d, law_c)  # Eq 26-27 (corrected): S_c = S_d
    sigma = pmax(u_min - u1, u_min - u2)  # Eq 31
    S = S_d
    feasible = abs(delta) < d
    if mode == 0.0 and feasible and sigma > 0.0:  # raise the co-contraction S_c
        floor = k * u_min
        S_c = pmax(pmax(S_d, (floor + f_star) / (d - delta)), (floor - f_star) / (d + delta))
        u1, u2 = split(f_star, delta, S_c, law_c)
    elif mode == 1.0 and feasible and sigma > 0.0:  # raise the stiffness S
        S, ok = raised_stiffness(f0, delta, e, S_d, law_c)
        feasible = ok != 0.0
        f_star = f0 + S * e
        u1, u2 = split(f_star, delta, S, law_c)
    elif mode == 2.0 and sigma > 0.0:
        u1, u2 = u1 + sigma, u2 + sigma  # Eq 32 as printed (positive feedback!)
    if u1 > cap1 or u2 > cap2:
        feasible = False
    u1 = pmin(pmax(u1, u_min), cap1)
    u2 = pmin(pmax(u2, u_min), cap2)
    return u1, u2, f_star, S, alpha * (u1 + u2), sigma, 0.0 if feasible else 1.0


@kernel
def input_caps(delta: float, v_max: float, field_limit: float, film: Film) -> tuple[float, float]:
    """Largest u_i [V^2]: v_max, and field_limit times the stretched film thickness."""
    c1 = pmin(v_max, field_limit * thickness(film.d + delta, film))
    c2 = pmin(v_max, field_limit * thickness(film.d - delta, film))
    return c1**2, c2**2


@kernel
def correct(z: Tup, delta_measured: float, gain: Tup) -> Tup:
    """Fold the measured delta into z = [delta, delta', gamma1, gamma2, d] with gain L."""
    innovation = delta_measured - z[0]
    return (z[0] + gain[0] * innovation, z[1] + gain[1] * innovation,
            z[2] + gain[2] * innovation, z[3] + gain[3] * innovation,
            z[4] + gain[4] * innovation)  # fmt: skip


@kernel
def f_ve_hat(g1: float, g2: float, delta: float, film: Film) -> float:
    """F_ve_hat = C gamma_hat + D Fin(delta) [N] (Eq 15)."""
    return f_ve(g1, g2, f_in(delta, film), film)


@kernel
def known_force(
    eq38: bool, delta: float, velocity: float, f_ve: float, f_int: float, u1: float,
    u2: float, ref: Tup, S_d: float, b: float, mass: float, film: Film,
) -> float:  # fmt: skip
    """F_known of the DOB (MODEL.md §6) for inputs u [V^2]; ``eq38``: the paper's Eq 38,
    m delta_d'' - b e' - S_d e + F_int, with ref = (delta_d, delta_d', delta_d'')."""
    if eq38:
        e, e_dot = delta - ref[0], velocity - ref[1]
        return mass * ref[2] - b * e_dot - S_d * e + f_int
    return f_int - f_ve - f_em(delta, u1, u2, film)


@kernel
def dob_update(
    estimate: float, p0: float, known0: float, momentum: float, known: float, h: float,
    phi: float,
) -> float:  # fmt: skip
    """F_dist_hat after a period of h [s] from p0, F_known0 to p, F_known (Eq 37, exact
    discretisation of L / (s + L) with phi = exp(-L h))."""
    observed = (momentum - p0) / h - 0.5 * (known + known0)
    return phi * estimate + (1.0 - phi) * observed
