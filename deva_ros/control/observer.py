"""State observer for [delta, delta', gamma1, gamma2] (paper Eq 22-24, MODEL.md §5): the
gains designed here; the prediction and correction are ``control.kernels.observer_predict``
and ``observer_correct``.

Model (the controller's own, possibly mismatched):
    delta'' = (F_int - F_ve(delta, gamma) - F_em(delta, u)) / m,  gamma' = A gamma + B Fin(delta).

Modes:
- ``kalman`` (default): predict with the nonlinear model (RK4 over one control period, inputs
  held), correct with a steady-state Kalman gain. The state is augmented with d, a slowly
  varying force the model does not explain: without it a model mismatch leaves a constant
  innovation that biases the velocity estimate (and so b e' and the DOB's momentum). The gain
  solves the discrete algebraic Riccati equation of the model linearised at delta = 0 with
  the co-contraction alpha (u1 + u2) = S_d, for white force noise on delta''
  (``force_noise``), on each gamma (``gamma_noise``), a random walk of d
  (``disturbance_noise``) and white position noise (``position_noise``). Being a full-state
  design it also corrects gamma, which the open-loop copy can only forget at the slow rates
  v1, v2.
- ``open_loop``: the minimal baseline of MODEL.md §5: gamma from an exact (first-order-hold)
  copy of Eq 14 driven by the *measured* delta, and a Kalman filter on [delta, delta', d].
- ``exact``: the plant's ground truth is copied in (offline analysis of the law only).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from deva_ros.control.kernels import GAIN_INTERVALS
from deva_ros.control.params import ControllerParams, ObserverMode
from deva_ros.physics.films import FilmModel


def linear_model(films: FilmModel, mass: float, S_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, G) of the model linearised at delta = 0, with the state
    z = [delta, delta', gamma1, gamma2, d]: z' = A z + G w. d is a slowly varying force the
    model does not explain (a random walk), so that the velocity estimate stays unbiased under
    model mismatch; w = [force on delta'' (N), gamma1, gamma2 (N/s), d (N/s)]."""
    k_in = films.f_in_with_slope(0.0)[1]
    (b1, b2), (v1, v2) = films.B, films.v_rates
    inv_m = 1.0 / mass
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [(S_c - films.D * k_in) * inv_m, 0.0, -inv_m, -inv_m, inv_m],
            [b1 * k_in, 0.0, -v1, 0.0, 0.0],
            [b2 * k_in, 0.0, 0.0, -v2, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    g = np.zeros((5, 4))
    g[1, 0] = inv_m
    g[2, 1] = g[3, 2] = g[4, 3] = 1.0
    return a, g


def kalman_gain(
    a: np.ndarray, g: np.ndarray, q: np.ndarray, r: float, period: float
) -> np.ndarray:
    """Steady-state (a posteriori) Kalman gain for y = z[0], sampled every ``period`` s.

    The process noise w (spectral densities q) is discretised exactly (Van Loan).
    """
    n = a.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -a
    block[:n, n:] = g @ q @ g.T
    block[n:, n:] = a.T
    e = scipy.linalg.expm(block * period)
    phi = e[n:, n:].T
    q_d = phi @ e[:n, n:]
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    p = scipy.linalg.solve_discrete_are(phi.T, h.T, q_d, np.array([[r]]))
    gain: np.ndarray = (p @ h.T / (h @ p @ h.T + r)).ravel()  # (scipy is untyped)
    return gain


def placed_gain(a: np.ndarray, period: float, poles: np.ndarray) -> np.ndarray:
    """A posteriori observer gain L placing the eigenvalues of (I - L H) Phi at exp(poles T),
    with Phi = exp(A T) and y = z[0] (Luenberger design by pole placement)."""
    from scipy.signal import place_poles  # (on demand: scipy.signal takes ~1 s to import)

    phi = scipy.linalg.expm(a * period)
    h = np.zeros((1, a.shape[0]))
    h[0, 0] = 1.0
    placed = place_poles(phi.T, (h @ phi).T, np.exp(poles * period))
    gain: np.ndarray = placed.gain_matrix.ravel()  # (scipy is untyped)
    return gain


def observer_gains(
    films: FilmModel, params: ControllerParams, intervals: int = GAIN_INTERVALS
) -> np.ndarray:
    """Steady-state gains L for measurement intervals of 1 .. ``intervals`` periods (real-time
    measurements may arrive late or be lost; the nearest multiple's gain is used): shape
    (intervals, 5), the columns in the order of z (``open_loop``: 0 for gamma)."""
    mode = ObserverMode.of(params.observer)
    a, g = linear_model(films, params.mass, params.S_d)
    q = np.diag([params.force_noise, params.gamma_noise, params.gamma_noise,
                 params.disturbance_noise]) ** 2  # fmt: skip
    if mode == ObserverMode.OPEN_LOOP:  # Kalman on [delta, delta', d]; gamma from measurements
        keep = [0, 1, 4]
        a, g, q = a[np.ix_(keep, keep)], g[np.ix_(keep, [0, 3])], q[np.ix_([0, 3], [0, 3])]
    poles = -params.observer_bandwidth * np.linspace(1.0, 2.0, a.shape[0])
    gains = np.zeros((intervals, 5))
    for n in range(1, intervals + 1):
        if mode == ObserverMode.LUENBERGER:
            gain = placed_gain(a, n * params.period, poles)
        else:
            gain = kalman_gain(a, g, q, params.position_noise**2, n * params.period)
        gains[n - 1, [0, 1, 4] if mode == ObserverMode.OPEN_LOOP else slice(None)] = gain
    return gains
