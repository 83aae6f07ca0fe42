"""Forces of the two conical DE films (MODEL.md §2-4; paper Eq 2, 6, 9-21).

Film 1 has cone height x1 = d + delta, film 2 x2 = d - delta. The force laws are the plant's
kernels (``deva_ros.physics.kernels``); they take floats and numpy arrays (element-wise).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from deva_ros.physics import kernels as _kernels
from deva_ros.physics.params import FilmParams

Num = float | NDArray[np.float64]  # scalar or element-wise array
# The kernels are annotated with the floats numba compiles them for; their numpy-compatible
# arithmetic applies element-wise to arrays too, as this module uses them (Num). mypy cannot
# say "float or array, same in and out" for them, so here they are untyped.
kernels: Any = _kernels


class FilmModel:
    """The film model of a parameter set: its kernel constants and the force laws (SI)."""

    def __init__(self, params: FilmParams) -> None:
        self.params = params
        self.constants = c = _kernels.film_constants(params)
        self.d = c.d
        self.alpha = c.alpha  # Eq 11, N/(m V^2)
        # Viscoelastic state space, Eq 14-19 with the labeling fix of MODEL.md §3:
        # gamma_k' = -v_k gamma_k + B_k Fin,  F_ve = gamma_1 + gamma_2 + D Fin
        self.v_rates = (c.v1, c.v2)  # -A
        self.B = (c.b1, c.b2)
        self.D = c.D  # = 1 / c0

    # --- one film --------------------------------------------------------------------------

    def stretches(self, x: Num) -> tuple[Num, float]:
        """(lambda_1, lambda_2) of the film middle surface at cone height x (Eq 6)."""
        c = self.constants
        return c.l2 * (1.0 + (x / c.s) ** 2) ** 0.5, c.l2

    def f_qs_with_slope(self, x: Num) -> tuple[Num, Num]:
        """Quasi-static elastic force F_qs(x) [N] (Eq 6) and its slope dF_qs/dx [N/m]."""
        return cast("tuple[Num, Num]", kernels.f_qs_slope(x, self.constants))

    def f_qs(self, x: Num) -> Num:
        """Quasi-static elastic force of one film at cone height x [N] (Eq 6)."""
        return cast("Num", kernels.f_qs(x, self.constants))

    def maxwell(self, x: Num, voltage: Num) -> Num:
        """Maxwell force of one film F_em,i = alpha x V^2 [N] (Eq 2, 9, 10)."""
        return self.alpha * x * voltage * voltage

    def thickness(self, x: Num) -> Num:
        """Stretched film thickness t = t0 / (lambda_r^2 lambda_1 lambda_2) [m] (MODEL.md §8)."""
        return cast("Num", kernels.thickness(x, self.constants))

    # --- the actuator (both films) ---------------------------------------------------------

    def f_in_with_slope(self, delta: Num) -> tuple[Num, Num]:
        """Fin(delta) = F_qs(d + delta) - F_qs(d - delta) [N] and dFin/ddelta [N/m]."""
        return cast("tuple[Num, Num]", kernels.f_in_slope(delta, self.constants))

    def f_in(self, delta: Num) -> Num:
        """Quasi-static input force of the viscoelastic system Fin(delta) [N] (MODEL.md §3)."""
        return cast("Num", kernels.f_in(delta, self.constants))

    def f_em(self, delta: Num, u1: Num, u2: Num) -> Num:
        """Electric force F_em = alpha d (u2 - u1) - alpha delta (u1 + u2) [N] (Eq 20), u = V^2."""
        return cast("Num", kernels.f_em(delta, u1, u2, self.constants))

    def f_ve(self, gamma1: Num, gamma2: Num, fin: Num) -> Num:
        """Viscoelastic force F_ve = C gamma + D Fin [N] (Eq 15)."""
        return cast("Num", kernels.f_ve(gamma1, gamma2, fin, self.constants))

    def relaxed_gamma(self, fin: Num) -> tuple[Num, Num]:
        """gamma at rest under a constant Fin (gamma' = 0), where F_ve = Fin."""
        return cast("tuple[Num, Num]", kernels.relaxed_gamma(fin, self.constants))

    def relaxation(self, t: Num) -> Num:
        """Reduced relaxation function g(t) = c0 + c1 exp(-v1 t) + c2 exp(-v2 t) (Eq 4)."""
        p = self.params
        return p.c0 + p.c1 * np.exp(-p.v1 * t) + p.c2 * np.exp(-p.v2 * t)

    def gamma_hold_coefficients(self, h: float) -> tuple[tuple[float, float, float], ...]:
        """Exact discretisation of Eq 14 over a step h with Fin linear in time (first-order hold).

        Returns, per state k, (phi_k, b0_k, b1_k) such that
        gamma_k(h) = phi_k gamma_k(0) + b0_k Fin(0) + b1_k Fin(h).
        """
        c = self.constants
        return _kernels.gamma_hold(c.v1, c.b1, h), _kernels.gamma_hold(c.v2, c.b2, h)
