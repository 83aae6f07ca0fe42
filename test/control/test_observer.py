"""State observer (MODEL.md §5): Kalman gain, convergence from a wrong start, noise."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import scipy.linalg

from deva_ros.control import kernels
from deva_ros.control.observer import kalman_gain, linear_model, observer_gains, placed_gain
from deva_ros.control.params import ControllerParams, ObserverMode
from deva_ros.params import from_mapping
from deva_ros.physics.films import FilmModel
from deva_ros.physics.params import PlantParams
from deva_ros.physics.plant import Plant

FAST_SUPPLY = {"bandwidth_hz": 1e5, "slew_rate": 1e9}
HOLD = 0.004  # m, output held here: gamma = (-0.30, 0.068) N, clearly nonzero
WRONG = (0.0, 0.01, 0.3, 0.3)  # start offsets of delta, delta' [m/s], gamma1, gamma2 [N]


# --- the gain ---------------------------------------------------------------------------------


def riccati_gain(
    phi: np.ndarray, q_d: np.ndarray, r: float, iterations: int = 200_000
) -> np.ndarray:
    """Steady-state measurement-update gain for y = z[0], iterating the Riccati recursion."""
    n = phi.shape[0]
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    p = np.eye(n)
    k = np.zeros((n, 1))
    for _ in range(iterations):
        k_new = p @ h.T / ((h @ p @ h.T).item() + r)
        p_post = (np.eye(n) - k_new @ h) @ p
        p = phi @ p_post @ phi.T + q_d
        if np.allclose(k_new, k, rtol=1e-13, atol=0.0):
            break
        k = k_new
    return k_new.ravel()


@pytest.mark.parametrize(("q", "r", "period"), [(1.0, 1e-6, 1e-3), (0.3, 1e-4, 1e-2)])
def test_kalman_gain_of_double_integrator_matches_riccati_iteration(
    q: float, r: float, period: float
) -> None:
    """x'' = w (white, density q), y = x: the discrete model is Phi = [[1, T], [0, 1]],
    Q_d = q [[T^3/3, T^2/2], [T^2/2, T]]; the steady gain from the recursion matches."""
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    g = np.array([[0.0], [1.0]])
    T = period
    phi = np.array([[1.0, T], [0.0, 1.0]])
    q_d = q * np.array([[T**3 / 3.0, T**2 / 2.0], [T**2 / 2.0, T]])
    want = riccati_gain(phi, q_d, r)
    got = kalman_gain(a, g, np.array([[q]]), r, T)
    assert got == pytest.approx(want, rel=1e-7)


def test_kalman_gain_of_first_order_lag_matches_closed_form() -> None:
    """x' = -v x + w: scalar steady-state Kalman gain K = P / (P + r), P from the quadratic
    P = phi^2 P r / (P + r) + q_d, phi = exp(-v T), q_d = q (1 - phi^2) / (2 v)."""
    v, q, r, T = 4.3, 0.5, 1e-3, 1e-3
    phi = math.exp(-v * T)
    q_d = q * (1.0 - phi * phi) / (2.0 * v)
    # P^2 + P (r - phi^2 r - q_d) - q_d r = 0
    bq = r * (1.0 - phi * phi) - q_d
    p = (-bq + math.sqrt(bq * bq + 4.0 * q_d * r)) / 2.0
    got = kalman_gain(np.array([[-v]]), np.array([[1.0]]), np.array([[q]]), r, T)
    assert got[0] == pytest.approx(p / (p + r), rel=1e-9)


# --- convergence with the model exact -------------------------------------------------------


class Observer:
    """The controller's observer alone (its kernels), estimating z once per period."""

    def __init__(self, params: ControllerParams) -> None:
        self.films, self.params = FilmModel(params.films), params
        self.gains = observer_gains(self.films, params)
        self.state = kernels.initial_state(0.0, 0.0).observer

    def correct(self, delta: float) -> list[float]:
        p = self.params
        self.state = kernels.observer_correct(self.state, delta, p.period, p.period,
                                              float(ObserverMode.of(p.observer)), self.gains,
                                              self.films.constants)  # fmt: skip
        return list(self.state.z)

    def predict(self, u1: float, u2: float, f_int: float) -> None:
        p = self.params
        self.state = kernels.observer_predict(self.state, u1, u2, f_int, p.period, p.mass,
                                              float(ObserverMode.of(p.observer)),
                                              self.films.constants)  # fmt: skip

    def set(self, z: list[float]) -> None:
        self.state = self.state._replace(z=kernels.Estimate(*z))


def holding_inputs(films: FilmModel, delta: float, S_c: float = 50.0) -> tuple[float, float]:
    """u = V^2 with F_em = -Fin(delta) and alpha (u1 + u2) = S_c: rest at delta."""
    k = 2.0 * films.alpha * films.d
    fin = films.f_in(delta)
    return (S_c * (films.d - delta) + fin) / k, (S_c * (films.d + delta) - fin) / k


@functools.cache
def run_held(observer: str, seconds: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Plant at rest at HOLD with fixed voltages; observer started WRONG after its first
    correct(). Returns (gamma error at the end, true gamma, velocity error at the end): run
    once per observer, shared by the tests that read it (read only)."""
    plant = Plant(from_mapping(PlantParams, {"initial_delta": HOLD, "supply": FAST_SUPPLY}))
    params = ControllerParams(observer=observer)
    obs = Observer(params)
    u = holding_inputs(obs.films, HOLD)
    volts = (math.sqrt(u[0]), math.sqrt(u[1]))
    meas = plant.measure()
    z = obs.correct(meas.delta)
    s = plant.state
    truth = (s.delta, s.velocity, *s.gamma)
    obs.set([x + dx for x, dx in zip(truth, WRONG, strict=True)] + [0.0])
    for _ in range(round(seconds / params.period)):
        obs.predict(*u, meas.force)
        meas = plant.step(params.period, volts)
        z = obs.correct(meas.delta)
    s = plant.state
    assert abs(s.delta - HOLD) < 1e-5  # the output really was held
    gamma = np.array(s.gamma)
    err = np.array(z[2:4]) - gamma
    err.flags.writeable = gamma.flags.writeable = False  # (shared)
    return err, gamma, z[1] - s.velocity


def test_kalman_position_and_velocity_converge_from_a_wrong_start() -> None:
    """From 0.01 m/s (and 0.3 N gamma) off, the velocity error is < 1 % of it after 1 s."""
    _, _, v_err = run_held("kalman")
    assert math.isfinite(v_err)
    assert abs(v_err) < 1e-4


def test_open_loop_gamma_error_decays_at_the_relaxation_rates() -> None:
    """The open-loop copy of Eq 14 driven by the measured delta forgets a gamma error
    exactly as exp(-v_k t): 0.3 N -> 0.3 exp(-4.3) and 0.3 exp(-0.7) N after 1 s."""
    err, _, _ = run_held("open_loop")
    p = FilmModel(ControllerParams().films).params
    want = [0.3 * math.exp(-p.v1 * 1.0), 0.3 * math.exp(-p.v2 * 1.0)]
    assert err == pytest.approx(want, rel=2e-3)


def test_observer_gamma_converges_to_1_percent_in_1_s() -> None:
    """MODEL.md §5 full-state observer (default, pole placement): |gamma_hat - gamma| < 1 %
    of |gamma| after 1 s."""
    err, gamma, _ = run_held("luenberger")
    assert np.linalg.norm(err) < 0.01 * np.linalg.norm(gamma)


def test_observer_gamma_much_better_than_open_loop_baseline() -> None:
    """Same wrong start: the open-loop copy keeps >= 10x the observer's gamma error at 1 s."""
    err_k, _, _ = run_held("luenberger")
    err_o, _, _ = run_held("open_loop")
    assert np.linalg.norm(err_o) > 10.0 * np.linalg.norm(err_k)


# --- sensor noise ---------------------------------------------------------------------------


NOISE = 1e-5  # m, position noise std of the plant's encoder


def velocity_errors(**controller: float | str) -> tuple[np.ndarray, np.ndarray]:
    """2 s of a 1 Hz, 3 mm motion with position noise: (observer error, finite-difference
    error) of the velocity over the last 1.5 s [m/s]."""
    plant = Plant(from_mapping(PlantParams, {"sensors": {"position_noise": NOISE, "seed": 3}}))
    params = from_mapping(ControllerParams, controller)
    obs = Observer(params)
    T = params.period
    meas = plant.measure()
    errors, fd = [], []
    last = meas.delta
    for k in range(2000):
        u = holding_inputs(obs.films, 0.003 * math.sin(2.0 * math.pi * k * T))
        z = obs.correct(meas.delta)
        s = plant.state
        if k >= 500:
            errors.append(z[1] - s.velocity)
            fd.append((meas.delta - last) / T - s.velocity)
        last = meas.delta
        obs.predict(*u, meas.force)
        meas = plant.step(T, (math.sqrt(u[0]), math.sqrt(u[1])))
    return np.array(errors), np.array(fd)


def test_noisy_velocity_estimate_is_finite_and_unbiased() -> None:
    """Default observer, 10 um noise: the errors stay finite and average out."""
    err, fd = velocity_errors()
    assert np.all(np.isfinite(err))
    assert np.std(fd) == pytest.approx(NOISE * math.sqrt(2.0) / 1e-3, rel=0.1)  # the baseline
    assert abs(np.mean(err)) < 0.1 * np.std(err)


def test_velocity_estimate_with_matched_noise_model_beats_finite_difference() -> None:
    """With the measurement noise in the model (position_noise = 10 um), the estimate is
    smoother than the finite difference noise * sqrt(2) / T = 0.0141 m/s."""
    err, fd = velocity_errors(position_noise=NOISE)
    assert np.std(err) < 0.7 * np.std(fd)


def test_luenberger_velocity_estimate_much_smaller_than_finite_difference() -> None:
    """MODEL.md §5: the pole-placed observer gives delta' from noisy positions with a std
    below 1/3 of the finite difference's (the default Kalman, tuned for a 1 um encoder, does
    not: see the matched-noise test above)."""
    err, fd = velocity_errors(observer="luenberger")
    assert np.std(err) < np.std(fd) / 3.0


def test_luenberger_gain_places_the_error_poles() -> None:
    """The a posteriori error dynamics (I - L H) Phi have exactly the requested eigenvalues."""
    params = ControllerParams()
    films = FilmModel(params.films)
    a, _ = linear_model(films, params.mass, params.S_d)
    poles = -params.observer_bandwidth * np.linspace(1.0, 2.0, a.shape[0])
    gain = placed_gain(a, params.period, poles)
    phi = scipy.linalg.expm(a * params.period)
    h = np.zeros((1, a.shape[0]))
    h[0, 0] = 1.0
    closed = (np.eye(a.shape[0]) - np.outer(gain, h)) @ phi
    got = np.sort(np.linalg.eigvals(closed).real)
    np.testing.assert_allclose(got, np.sort(np.exp(poles * params.period)), rtol=1e-9)
