"""Disturbance observer on the generalised momentum p = m delta' (Eq 33-39, MODEL.md §6).

Continuous form (binding):  p_hat' = F_known + F_dist_hat,  F_dist_hat = -L (p_hat - p),
with F_known = F_int - F_ve_hat - F_em(delta_hat, u_applied), so that
dF_dist_hat/dt = L (F_dist - F_dist_hat), i.e. F_dist_hat = L / (s + L) F_dist (Eq 36-37).

Sampled every T, the filter is discretised exactly for the period-average of its input
F_dist ~ (p_k - p_{k-1}) / T - mean(F_known):
    F_dist_hat_k = phi F_dist_hat_{k-1} + (1 - phi) [(p_k - p_{k-1}) / T - mean(F_known)],
phi = exp(-L T). Its half-sample phase lead cancels the half-sample delay of the average, so
the sampled estimate follows L / (s + L) closely up to and beyond s = jL.

The ``paper_eq38`` variant uses Eq 38 verbatim, F_known = m delta_d'' - b e' - S_d e + F_int.
While F_dist_hat is also fed back in Eq 25 that counts the compensation twice:
dF_dist_hat/dt = L (F_dist - 2 F_dist_hat), so only about half the disturbance is removed.
"""

from __future__ import annotations

import math

from deva_ros.control import kernels

VARIANTS = ("momentum", "paper_eq38")


class DisturbanceObserver:
    """F_dist_hat [N] from successive momenta p [kg m/s] and known forces [N]."""

    def __init__(self, *, gain: float, period: float, variant: str = "momentum") -> None:
        if variant not in VARIANTS:
            raise ValueError(f"dob_variant: unknown variant {variant!r}")
        self.variant = variant
        self.period = period
        self._gain = gain
        self._phi = math.exp(-gain * period)
        self.reset()

    def reset(self) -> None:
        """Forget the past: estimate 0 N, no period started."""
        self.estimate = 0.0
        self._start: tuple[float, float] | None = None  # (p, F_known) at the period's start

    def start_period(self, momentum: float, known: float) -> None:
        """Record p and F_known (with the inputs just chosen) at the start of a period."""
        self._start = (momentum, known)

    def end_period(self, momentum: float, known: float, h: float | None = None) -> float:
        """Close the period, of length h [s] (default: the nominal one), with p and F_known
        (same inputs) at its end; return F_dist_hat."""
        if self._start is not None:
            p0, known0 = self._start
            h = self.period if h is None else h
            phi = self._phi if h == self.period else math.exp(-self._gain * h)
            self.estimate = kernels.dob_update(self.estimate, p0, known0, momentum, known, h, phi)
            self._start = None
        return self.estimate
