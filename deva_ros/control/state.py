"""What the controller reports each period (dataclasses only: the message contract and the
tools import it without the compiled kernels)."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class ControllerState:
    """What the controller reports each period (SI units; sigma in V^2)."""

    t: float
    delta_hat: float
    delta_dot_hat: float
    gamma1_hat: float
    gamma2_hat: float
    F_ve_hat: float
    F_dist_hat: float
    S_d: float
    S: float  # stiffness used in the law (raised in 'stiffness' mode)
    S_c: float  # alpha (u1 + u2): co-contraction, raised by admissibility
    sigma: float
    b: float
    e: float
    infeasible: bool
    V1: float
    V2: float
    fault: str  # why the last input was refused ('' when all is well)


STATE_FIELDS = tuple(f.name for f in fields(ControllerState) if f.name not in ("t", "fault"))
