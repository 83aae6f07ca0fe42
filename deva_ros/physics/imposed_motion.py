"""Force needed to impose a motion delta(t) on the output (paper Fig 5; MODEL.md §7).

With m = 0 and the output driven along delta(t), Eq 21 gives the force a load cell must apply:
F = F_ve(delta, gamma) + F_em(delta, V1, V2), with gamma from Eq 14 driven by Fin(delta(t)).
Eq 14 is integrated exactly for Fin linear between samples (first-order hold), by a compiled
recursion (``deva_ros.physics.jit``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError
from deva_ros.physics import kernels
from deva_ros.physics.films import FilmModel
from deva_ros.physics.jit import kernel


def uniform_step(t: NDArray[np.float64], n: int) -> float:
    """The step [s] of a uniform, increasing time grid t of n samples (ConfigError if not)."""
    t = np.asarray(t, dtype=float)
    steps = np.diff(t)
    if len(t) < 2 or n != len(t):
        raise ConfigError("t and delta must be equally long, with at least two samples")
    h = float(steps[0])
    if h <= 0.0 or not np.allclose(steps, h, rtol=1e-9, atol=0.0):
        raise ConfigError("t must be a uniform, increasing time grid")
    return h


def relaxation_states(
    fin: NDArray[np.float64], h: float, rates: Sequence[float], gains: Sequence[float]
) -> list[NDArray[np.float64]]:
    """gamma_k [N] at every sample of Fin [N] (uniform step h [s]) from Eq 14,
    gamma_k' = -v_k gamma_k + B_k Fin, relaxed at Fin[0] (gamma_k = B_k Fin[0] / v_k) and
    integrated exactly for Fin linear between samples; ``rates`` v_k [1/s], ``gains`` B_k."""
    fin = np.ascontiguousarray(fin, dtype=np.float64)
    out = []
    for v, b in zip(rates, gains, strict=True):
        phi, b0, b1 = kernels.gamma_hold(v, b, h)  # the plant's first-order hold of Eq 14
        gamma = np.empty_like(fin)
        _hold_recursion(fin, phi, b0, b1, b * float(fin[0]) / v, gamma)
        out.append(gamma)
    return out


@kernel
def _hold_recursion(fin: NDArray[np.float64], phi: float, b0: float, b1: float, gamma0: float,
                    out: NDArray[np.float64]) -> None:  # fmt: skip
    """gamma[k+1] = phi gamma[k] + b0 Fin[k] + b1 Fin[k+1] from gamma[0] = gamma0 (a relaxed
    state: the recursion runs on Fin - Fin[0] and adds gamma0), written into ``out``."""
    fin0 = fin[0]
    y = 0.0
    out[0] = gamma0
    for k in range(1, fin.shape[0]):
        y = b1 * (fin[k] - fin0) + (b0 * (fin[k - 1] - fin0) + phi * y)
        out[k] = gamma0 + y


def imposed_motion_force(
    films: FilmModel,
    t: NDArray[np.float64],
    delta: NDArray[np.float64],
    v1: float,
    v2: float,
) -> NDArray[np.float64]:
    """Force [N] at each sample of a motion delta [m] on the uniform time grid t [s].

    The films start relaxed at delta[0]; the voltages V1, V2 [V] are held constant.
    """
    delta = np.asarray(delta, dtype=float)
    h = uniform_step(t, len(delta))
    fin = np.asarray(films.f_in(delta))  # an array for an array delta
    f_ve = films.D * fin
    for gamma in relaxation_states(fin, h, films.v_rates, films.B):
        f_ve = f_ve + gamma
    return f_ve + films.f_em(delta, v1 * v1, v2 * v2)
