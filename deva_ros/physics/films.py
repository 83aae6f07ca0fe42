"""Forces of the two conical DE films (MODEL.md §2-4; paper Eq 2, 6, 9-21).

Film 1 has cone height x1 = d + delta, film 2 x2 = d - delta. All force laws are odd in x and
written with arithmetic operators only, so they accept Python floats (fast in the scalar
integrator) and numpy arrays (batch use) alike.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from deva_ros.params import FilmParams

Num = float | NDArray[np.float64]  # scalar or element-wise array


class FilmModel:
    """Pre-computed constants of the film model plus the force laws (SI units)."""

    def __init__(self, params: FilmParams) -> None:
        p = self.params = params
        self.d = p.d
        self.alpha = p.alpha  # Eq 11, N/(m V^2)
        self._s = p.r_M - p.r_m
        self._l2 = p.lambda_p / p.lambda_r  # lambda_2, latitudinal stretch
        self._k = p.xi * p.volume / self._s**2  # xi v / (r_M - r_m)^2
        self._C = (p.C1, p.C2, p.C3)
        # Viscoelastic state space, Eq 14-19 with the labeling fix of MODEL.md §3:
        # gamma_k' = -v_k gamma_k + B_k Fin,  F_ve = gamma_1 + gamma_2 + D Fin
        self.v_rates = (p.v1, p.v2)  # -A
        self.B = (-p.v1 * p.c1 / p.c0, -p.v2 * p.c2 / p.c0)
        self.D = 1.0 + (p.c1 + p.c2) / p.c0  # = 1 / c0

    # --- one film --------------------------------------------------------------------------

    def stretches(self, x: Num) -> tuple[Num, float]:
        """(lambda_1, lambda_2) of the film middle surface at cone height x (Eq 6)."""
        l1 = self._l2 * (1.0 + (x / self._s) ** 2) ** 0.5
        return l1, self._l2

    def f_qs_with_slope(self, x: Num) -> tuple[Num, Num]:
        """Quasi-static elastic force F_qs(x) [N] (Eq 6) and its slope dF_qs/dx [N/m]."""
        s, l2 = self._s, self._l2
        C1, C2, C3 = self._C
        q = (1.0 + (x / s) ** 2) ** 0.5  # sqrt(1 + x^2 / (r_M - r_m)^2)
        dq = x / (s * s * q)
        l1 = l2 * q
        il1 = 1.0 / l1
        il2 = 1.0 / l2
        inv = il1 * il1 * il2 * il2
        I1 = l1 * l1 + l2 * l2 + inv - 3.0  # first invariant minus 3
        W = C1 + 2.0 * C2 * I1 + 3.0 * C3 * I1 * I1  # sum_i i C_i I1^(i-1)
        T = l1 * l2 - il1 * il1 * il1 * il2  # lambda_1 lambda_2 - lambda_1^-3 lambda_2^-1
        G = x / q  # x / sqrt(1 + x^2/s^2); F = k W T G / s
        dl1 = l2 * dq
        dI1 = (2.0 * l1 - 2.0 * inv * il1) * dl1
        dW = (2.0 * C2 + 6.0 * C3 * I1) * dI1
        dT = (l2 + 3.0 * il1**4 * il2) * dl1
        dG = (q - x * dq) / (q * q)
        k = self._k
        force = k * W * T * G
        slope = k * (dW * T * G + W * dT * G + W * T * dG)
        return force, slope

    def f_qs(self, x: Num) -> Num:
        """Quasi-static elastic force of one film at cone height x [N] (Eq 6)."""
        return self.f_qs_with_slope(x)[0]

    def maxwell(self, x: Num, voltage: Num) -> Num:
        """Maxwell force of one film F_em,i = alpha x V^2 [N] (Eq 2, 9, 10)."""
        return self.alpha * x * voltage * voltage

    def thickness(self, x: Num) -> Num:
        """Stretched film thickness t = t0 / (lambda_r^2 lambda_1 lambda_2) [m] (MODEL.md §8)."""
        l1, l2 = self.stretches(x)
        return self.params.t0 / (self.params.lambda_r**2 * l1 * l2)

    # --- the actuator (both films) ---------------------------------------------------------

    def f_in_with_slope(self, delta: Num) -> tuple[Num, Num]:
        """Fin(delta) = F_qs(d + delta) - F_qs(d - delta) [N] and dFin/ddelta [N/m]."""
        f1, k1 = self.f_qs_with_slope(self.d + delta)
        f2, k2 = self.f_qs_with_slope(self.d - delta)
        return f1 - f2, k1 + k2

    def f_in(self, delta: Num) -> Num:
        """Quasi-static input force of the viscoelastic system Fin(delta) [N] (MODEL.md §3)."""
        return self.f_in_with_slope(delta)[0]

    def f_em(self, delta: Num, u1: Num, u2: Num) -> Num:
        """Electric force F_em = alpha d (u2 - u1) - alpha delta (u1 + u2) [N] (Eq 20), u = V^2."""
        return self.alpha * (self.d * (u2 - u1) - delta * (u1 + u2))

    def f_ve(self, gamma1: Num, gamma2: Num, fin: Num) -> Num:
        """Viscoelastic force F_ve = C gamma + D Fin [N] (Eq 15)."""
        return gamma1 + gamma2 + self.D * fin

    def relaxed_gamma(self, fin: Num) -> tuple[Num, Num]:
        """gamma at rest under a constant Fin (gamma' = 0), where F_ve = Fin."""
        (b1, b2), (v1, v2) = self.B, self.v_rates
        return b1 * fin / v1, b2 * fin / v2

    def relaxation(self, t: Num) -> Num:
        """Reduced relaxation function g(t) = c0 + c1 exp(-v1 t) + c2 exp(-v2 t) (Eq 4)."""
        p = self.params
        return p.c0 + p.c1 * np.exp(-p.v1 * t) + p.c2 * np.exp(-p.v2 * t)

    def gamma_hold_coefficients(self, h: float) -> tuple[tuple[float, float, float], ...]:
        """Exact discretisation of Eq 14 over a step h with Fin linear in time (first-order hold).

        Returns, per state k, (phi_k, b0_k, b1_k) such that
        gamma_k(h) = phi_k gamma_k(0) + b0_k Fin(0) + b1_k Fin(h).
        """
        coeffs = []
        for v, b in zip(self.v_rates, self.B, strict=True):
            phi, k0, k1 = hold_coefficients(v, h)
            coeffs.append((phi, b * (k0 - k1), b * k1))
        return tuple(coeffs)


def hold_coefficients(rate: float, h: float) -> tuple[float, float, float]:
    """(phi, k0, k1) of x' = -rate x + w(t) over a step h [s] with w linear in time:
    x(h) = phi x(0) + (k0 - k1) w(0) + k1 w(h), phi = exp(-rate h)."""
    v = rate
    phi = math.exp(-v * h)
    k0 = -math.expm1(-v * h) / v  # int_0^h e^{-v(h-tau)} dtau
    x = v * h
    if x < 1e-2:  # series of 1/v - k0/(v h): the difference cancels for small v h
        k1 = h * (0.5 - x / 6.0 + x * x / 24.0 - x**3 / 120.0 + x**4 / 720.0)
    else:
        k1 = 1.0 / v - k0 / x  # int_0^h e^{-v(h-tau)} tau/h dtau
    return phi, k0, k1
