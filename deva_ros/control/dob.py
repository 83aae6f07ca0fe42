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

from deva_ros.control import kernels
from deva_ros.params import DobVariant


class DisturbanceObserver:
    """F_dist_hat [N] from successive momenta p [kg m/s] and known forces [N] (the kernels'
    DOB, as ``Controller`` runs it)."""

    def __init__(self, *, gain: float, period: float, variant: str = "momentum") -> None:
        if variant not in DobVariant.choices():
            raise ValueError(f"dob_variant: unknown variant {variant!r}")
        self.constants = kernels.dob_constants(gain, period, DobVariant.of(variant))
        self.reset()

    def reset(self) -> None:
        """Forget the past: estimate 0 N, no period started."""
        self.state = kernels.DobState(0.0, 0.0, 0.0, False)

    @property
    def estimate(self) -> float:
        """F_dist_hat [N]."""
        return self.state.estimate

    def start_period(self, momentum: float, known: float) -> None:
        """Record p and F_known (with the inputs just chosen) at the start of a period."""
        self.state = kernels.dob_start(self.state, momentum, known)

    def end_period(self, momentum: float, known: float, h: float | None = None) -> float:
        """Close the period, of length h [s] (default: the nominal one), with p and F_known
        (same inputs) at its end; return F_dist_hat."""
        h = self.constants.period if h is None else h
        self.state = kernels.dob_end(self.state, momentum, known, h, self.constants)
        return self.state.estimate
