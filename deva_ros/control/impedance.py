"""Impedance law with admissibility (paper Eq 25-32 as corrected in MODEL.md §5).

Desired electric force (Eq 25, plus the disturbance estimate of §6):
    F_em* = -F_ve_hat - m delta_d'' + b e' + S e + F_dist_hat.
Split into inputs u_i = V_i^2 with a common-mode level S_c = alpha (u1 + u2):
    u1 = [S_c (d - delta) - F_em*] / (2 alpha d),  u2 = [S_c (d + delta) + F_em*] / (2 alpha d),
so that F_em(delta, u1, u2) = F_em* exactly and the error obeys m e'' + b e' + S e = F_int.
"""

from __future__ import annotations

from dataclasses import dataclass

from deva_ros.control import kernels

MODES = kernels.LAW_MODES


@dataclass(frozen=True)
class LawOutput:
    """Inputs and the figures the paper plots (SI units; u in V^2)."""

    u1: float
    u2: float
    f_em_star: float  # N, desired electric force F_em*
    S: float  # N/m, stiffness in the law: S_d, or the raised S in 'stiffness' mode
    S_c: float  # N/m, alpha (u1 + u2) of the emitted inputs (the actuator stiffness)
    sigma: float  # V^2, max_i(u_min - u_i) of the unraised inputs (Eq 31)
    infeasible: bool  # no admissible input existed: saturated


class ImpedanceLaw:
    """Eq 25-32 for fixed actuator constants (alpha, d), model mass m and input limits."""

    def __init__(
        self, *, alpha: float, d: float, mass: float, u_min: float, u_max: float, mode: str
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"admissibility: unknown mode {mode!r}")
        self.u_max = u_max
        # LAW of deva_ros.control.kernels (the arithmetic of __call__); 2 alpha d
        self.constants = (alpha, d, mass, u_min, 2.0 * alpha * d, float(MODES.index(mode)))

    def __call__(
        self,
        *,
        delta: float,
        e: float,
        e_dot: float,
        accel_d: float,
        f_ve_hat: float,
        f_dist_hat: float,
        S_d: float,
        b: float,
        u_max: tuple[float, float] | None = None,
    ) -> LawOutput:
        """Inputs for the position delta, error e = delta - delta_d and e' [m, m/s], reference
        acceleration delta_d'' [m/s^2], F_ve_hat and F_dist_hat [N]; ``u_max`` [V^2] caps each
        input below the global limit (e.g. for the breakdown field)."""
        cap1, cap2 = (self.u_max, self.u_max) if u_max is None else u_max
        u1, u2, f_star, S, S_c, sigma, infeasible = kernels.law(
            delta, e, e_dot, accel_d, f_ve_hat, f_dist_hat, S_d, b, cap1, cap2, self.constants
        )
        return LawOutput(u1, u2, f_star, S, S_c, sigma, infeasible != 0.0)
