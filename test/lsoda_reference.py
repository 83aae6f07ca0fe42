"""Eq 28, m e'' + b e' + S_d e = F_int, integrated by LSODA with the inputs held between
their changes: the project-independent reference of delta_ideal (test_ideal_response.py,
test_dob_continuous.py)."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import odeint

from deva_ros.scenarios import ClosedLoopScenario

Arr = NDArray[np.float64]
INPUTS = ("delta_d", "plant_F_int", "S_d_command", "b_command")  # the columns held piecewise


def segments(keys: Arr) -> list[tuple[int, int]]:
    """Index ranges over which every column of keys (n, k) is constant."""
    change = np.flatnonzero(np.any(np.diff(keys, axis=0) != 0.0, axis=1)) + 1
    return list(itertools.pairwise([0, *change.tolist(), len(keys)]))


def piecewise(rhs: Any, y0: list[float], t: Arr, keys: Arr, max_step: float | None = None) -> Arr:
    """Integrate y' = rhs(t, y, *keys[i]) with LSODA (odeint: the stepping stays in Fortran),
    the inputs held between their changes (at samples of t); returns y at every t, shape
    (n, len(y0)). ``max_step`` [s]: the longest step LSODA may take, by default one period
    of t (for a rhs that also varies with t inside a segment); ``math.inf`` leaves the step
    to LSODA's error control, for a rhs of the state and the held inputs alone."""
    y, h = np.array(y0, dtype=float), float(t[1] - t[0])
    h_max = h if max_step is None else max_step
    out = np.empty((len(t), len(y0)))
    for a, b in segments(keys):
        end = float(t[b]) if b < len(t) else float(t[-1]) + h
        grid = np.append(t[a:b], end)
        args = tuple(float(v) for v in keys[a])
        sol, info = odeint(rhs, y, grid, args=args, rtol=1e-9, atol=1e-12, tfirst=True,
                           hmax=0.0 if h_max == math.inf else h_max, full_output=True)  # fmt: skip
        assert info["message"] == "Integration successful.", info["message"]
        out[a:b] = sol[:-1]
        y = sol[-1]
    return out


def eq28(
    columns: dict[str, Arr], mass: float, delta0: float, velocity0: float,
    reference: ClosedLoopScenario | None = None,
) -> Arr:  # fmt: skip
    """delta [m] of m e'' + b e' + S_d e = F_int (Eq 28) from (delta0, velocity0): the
    reference constant between its steps (delta continuous across them), or ``reference``'s
    delta_d profile evaluated continuously."""
    if reference is None:
        assert not columns["delta_d_dot"].any() and not columns["delta_d_ddot"].any()

    def rhs(t: float, y: Arr, r: float, f: float, S_d: float, b: float) -> list[float]:
        r, r_dot, r_ddot = (r, 0.0, 0.0) if reference is None else reference.delta_d.sample(t)
        return [y[1], r_ddot + (f - b * (y[1] - r_dot) - S_d * (y[0] - r)) / mass]

    keys = np.stack([columns[n] for n in INPUTS], axis=1)
    if reference is not None:  # (the segments are those of F_int, S_d and b)
        keys[:, 0] = 0.0
    max_step = None if reference is not None else math.inf  # (linear in e: LSODA's steps)
    return piecewise(rhs, [delta0, velocity0], columns["t"], keys, max_step)[:, 0]
