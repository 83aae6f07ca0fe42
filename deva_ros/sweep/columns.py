"""The columns of a sweep's table: names, units and meanings of the per-member metrics
(computed by ``metrics``; light to import: ``sweep --help`` lists them)."""

from __future__ import annotations

from dataclasses import dataclass

DIVERGE_WINDOW = 0.1  # s: diverged once half of the samples in such a window are infeasible


@dataclass(frozen=True)
class Metric:
    """One column of the table."""

    name: str
    unit: str
    description: str


METRICS = (
    Metric("stable", "", "not diverged (see diverged_at)"),
    Metric("predicted_stable", "", "the stability check before the run predicts a stable "
           "sampled loop (deva_ros.control.margins: the controller's model, the plant's supply "
           "lag, over the S_d and b profiles' range)"),
    Metric("spectral_radius", "1", "the check's fast spectral radius (< 1: stable; > 0.98: "
           "a small margin)"),
    Metric("diverged_at", "s", "first time the loop lost control: half of the samples of a "
           f"{DIVERGE_WINDOW:g} s window infeasible (no admissible input: saturated), |delta| "
           ">= d, or a non-finite value; empty when stable"),
    Metric("rms_error", "m", "RMS of e = delta - delta_d"),
    Metric("max_error", "m", "max |e|"),
    Metric("rms_dev_ideal", "m", "RMS of delta - delta_ideal, the response that obeys Eq 28"),
    Metric("max_dev_ideal", "m", "max |delta - delta_ideal|"),
    Metric("ss_worst_rel_error", "1", "worst |e_ss - F_int/S_d| / |F_int/S_d| over the "
           "settled segments (steady state of Eq 28); the ss_error_t* columns give each"),
    Metric("raised_fraction", "1", "fraction of samples with S_c > S_d (co-contraction raise)"),
    Metric("S_c_max", "N/m", "largest S_c = alpha (u1 + u2)"),
    Metric("V_min", "V", "smallest commanded voltage (V1, V2)"),
    Metric("V_max", "V", "largest commanded voltage (V1, V2)"),
    Metric("u_min_fraction", "1", "fraction of samples with an input at u_min"),
    Metric("v_max_fraction", "1", "fraction of samples with an input at V_max"),
    Metric("infeasible_fraction", "1", "fraction of samples flagged infeasible"),
    Metric("field_max", "V/m", "largest commanded field V / t (t: the plant's stretched "
           "film thickness at the sample)"),
    Metric("breakdown_trip", "", "field_max reached the plant's breakdown field (the supply "
           "trips; with breakdown_check on)"),
    Metric("bT_over_m", "1", "sampled-data figure b T / m (largest b, plant m): the loop is "
           "stable only for roughly b T / m < 2 (MODEL.md §5)"),
)  # fmt: skip
SEGMENT_PREFIX = "ss_error_t"  # + segment start [s]: e_ss - F_int / S_d [m], empty: not settled
FAILURE = "failure"  # the batch path's error for a member it could not run (else empty)
