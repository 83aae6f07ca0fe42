"""Impedance law with admissibility (paper Eq 25-32 as corrected in MODEL.md §5).

Desired electric force (Eq 25, plus the disturbance estimate of §6):
    F_em* = -F_ve_hat - m delta_d'' + b e' + S e + F_dist_hat.
Split into inputs u_i = V_i^2 with a common-mode level S_c = alpha (u1 + u2):
    u1 = [S_c (d - delta) - F_em*] / (2 alpha d),  u2 = [S_c (d + delta) + F_em*] / (2 alpha d),
so that F_em(delta, u1, u2) = F_em* exactly and the error obeys m e'' + b e' + S e = F_int.
"""

from __future__ import annotations

from deva_ros.control import kernels
from deva_ros.control.kernels import LawOutput
from deva_ros.params import Admissibility

__all__ = ["ImpedanceLaw", "LawOutput"]


class ImpedanceLaw:
    """Eq 25-32 for fixed actuator constants (alpha, d), model mass m and input limits."""

    def __init__(
        self, *, alpha: float, d: float, mass: float, u_min: float, u_max: float, mode: str
    ) -> None:
        if mode not in Admissibility.choices():
            raise ValueError(f"admissibility: unknown mode {mode!r}")
        self.u_max = u_max
        self.constants = kernels.Law(alpha, d, mass, u_min, 2.0 * alpha * d,
                                     float(Admissibility.of(mode)))  # fmt: skip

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
        return kernels.law(
            delta, e, e_dot, accel_d, f_ve_hat, f_dist_hat, S_d, b, cap1, cap2, self.constants
        )
