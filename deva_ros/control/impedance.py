"""Impedance law with admissibility (paper Eq 25-32 as corrected in MODEL.md §5).

Desired electric force (Eq 25, plus the disturbance estimate of §6):
    F_em* = -F_ve_hat - m delta_d'' + b e' + S e + F_dist_hat.
Split into inputs u_i = V_i^2 with a common-mode level S_c = alpha (u1 + u2):
    u1 = [S_c (d - delta) - F_em*] / (2 alpha d),  u2 = [S_c (d + delta) + F_em*] / (2 alpha d),
so that F_em(delta, u1, u2) = F_em* exactly and the error obeys m e'' + b e' + S e = F_int.
"""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("co_contraction", "stiffness", "paper_sigma")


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
        self.alpha, self.d, self.mass = alpha, d, mass
        self.u_min, self.u_max, self.mode = u_min, u_max, mode
        self._k = 2.0 * alpha * d  # 2 alpha d

    def split(self, f_em_star: float, delta: float, S_c: float) -> tuple[float, float]:
        """Inputs (u1, u2) [V^2] giving F_em* at delta with common mode alpha(u1+u2) = S_c."""
        return (
            (S_c * (self.d - delta) - f_em_star) / self._k,
            (S_c * (self.d + delta) + f_em_star) / self._k,
        )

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
        f0 = -f_ve_hat - self.mass * accel_d + b * e_dot + f_dist_hat  # F_em* without S e
        f_star = f0 + S_d * e
        u1, u2 = self.split(f_star, delta, S_d)  # Eq 26-27 (corrected): S_c = S_d
        sigma = max(self.u_min - u1, self.u_min - u2)  # Eq 31
        S = S_d
        feasible = abs(delta) < self.d
        if self.mode == "co_contraction" and feasible and sigma > 0.0:
            S_c = max(S_d, *self._common_mode_bounds(f_star, delta))
            u1, u2 = self.split(f_star, delta, S_c)
        elif self.mode == "stiffness" and feasible and sigma > 0.0:
            S, feasible = self._raised_stiffness(f0, delta, e, S_d)
            f_star = f0 + S * e
            u1, u2 = self.split(f_star, delta, S)
        elif self.mode == "paper_sigma" and sigma > 0.0:
            u1, u2 = u1 + sigma, u2 + sigma  # Eq 32 as printed (positive feedback!)
        cap1, cap2 = (self.u_max, self.u_max) if u_max is None else u_max
        if u1 > cap1 or u2 > cap2:
            feasible = False
        u1 = min(max(u1, self.u_min), cap1)
        u2 = min(max(u2, self.u_min), cap2)
        return LawOutput(u1, u2, f_star, S, self.alpha * (u1 + u2), sigma, not feasible)

    def _common_mode_bounds(self, f_star: float, delta: float) -> tuple[float, float]:
        """Smallest S_c with u1 >= u_min and with u2 >= u_min (for |delta| < d)."""
        floor = self._k * self.u_min
        return (floor + f_star) / (self.d - delta), (floor - f_star) / (self.d + delta)

    def _raised_stiffness(
        self, f0: float, delta: float, e: float, S_d: float
    ) -> tuple[float, bool]:
        """Smallest S >= S_d with both inputs >= u_min when S replaces S_d in the law.

        u1 = [S (d - delta - e) - f0] / (2 alpha d),  u2 = [S (d + delta + e) + f0] / (2 alpha d).
        """
        floor = self._k * self.u_min
        rows = ((self.d - delta - e, -f0), (self.d + delta + e, f0))  # u_i 2 alpha d = S c + o
        S = max([S_d] + [(floor - offset) / slope for slope, offset in rows if slope > 0.0])
        # an input whose coefficient is not positive cannot be raised by S
        return S, all(slope > 0.0 or S * slope + offset >= floor for slope, offset in rows)
