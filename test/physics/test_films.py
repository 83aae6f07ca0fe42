"""Film force laws (MODEL.md §2, §4, §8) and the viscoelastic state space (§3, Eq 5, 14-19)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from deva_ros.physics.films import FilmModel
from deva_ros.physics.params import FilmParams

P = FilmParams()
FILMS = FilmModel(P)
S = P.r_M - P.r_m
L2 = P.lambda_p / P.lambda_r


def f_qs_reference(x: float) -> float:
    """Eq 6 transcribed literally from MODEL.md §2."""
    l1 = L2 * math.sqrt(1.0 + x**2 / S**2)
    i1 = l1**2 + L2**2 + l1**-2 * L2**-2 - 3.0
    w = sum(i * c * i1 ** (i - 1) for i, c in enumerate((P.C1, P.C2, P.C3), start=1))
    return P.xi * P.volume * w * (l1 * L2 - l1**-3 * L2**-1) * x / (S * math.sqrt(x**2 + S**2))


def f_in_reference(delta: float) -> float:
    """Fin(delta) = F_qs(d + delta) - F_qs(d - delta) (MODEL.md §3)."""
    return f_qs_reference(P.d + delta) - f_qs_reference(P.d - delta)


X_GRID = [-0.07, -0.03, -0.02, -0.011, -1e-3, 1e-4, 0.005, 0.02, 0.027, 0.045, 0.08]


# --- static force laws -------------------------------------------------------------------


@pytest.mark.parametrize("x", [*X_GRID, 0.0])
def test_f_qs_matches_eq6(x: float) -> None:
    """F_qs equals the literal Eq 6 for positive, negative and |x| > d."""
    assert FILMS.f_qs(x) == pytest.approx(f_qs_reference(x), rel=1e-12, abs=1e-15)


def test_f_qs_is_odd_and_about_2_4_newton_at_d() -> None:
    """F_qs(-x) = -F_qs(x); F_qs(d) ≈ 2.4 N (MODEL.md §2); F_qs grows with x."""
    xs = np.array(X_GRID)
    np.testing.assert_allclose(FILMS.f_qs(-xs), -FILMS.f_qs(xs), rtol=1e-14, atol=0.0)
    assert FILMS.f_qs(0.0) == 0.0
    assert 2.35 <= FILMS.f_qs(P.d) <= 2.45
    grid = np.linspace(-0.1, 0.1, 401)
    assert np.all(np.diff(FILMS.f_qs(grid)) > 0.0)


def _central_difference(f, x: float, h: float) -> float:  # type: ignore[no-untyped-def]
    """Fourth-order central difference of f at x."""
    return (-f(x + 2 * h) + 8 * f(x + h) - 8 * f(x - h) + f(x - 2 * h)) / (12 * h)


@pytest.mark.parametrize("x", X_GRID)
def test_f_qs_slope_matches_finite_difference(x: float) -> None:
    """dF_qs/dx from f_qs_with_slope equals a finite difference of Eq 6 to 1e-6."""
    fd = _central_difference(f_qs_reference, x, 1e-5)
    assert FILMS.f_qs_with_slope(x)[1] == pytest.approx(fd, rel=1e-6, abs=0.0)


@pytest.mark.parametrize("delta", [-0.05, -0.025, -0.01, -1e-4, 0.0, 3e-3, 0.015, 0.019, 0.03])
def test_f_in_slope_matches_finite_difference(delta: float) -> None:
    """dFin/ddelta from f_in_with_slope equals a finite difference of Fin to 1e-6."""
    fin, slope = FILMS.f_in_with_slope(delta)
    assert fin == pytest.approx(f_in_reference(delta), rel=1e-12, abs=1e-15)
    fd = _central_difference(f_in_reference, delta, 1e-5)
    assert slope == pytest.approx(fd, rel=1e-6, abs=0.0)


def test_f_in_stiffness_at_zero_about_280() -> None:
    """dFin/ddelta at 0 ≈ 280 N/m (MODEL.md §5), = 2 F_qs'(d); Fin is odd."""
    fin0, k0 = FILMS.f_in_with_slope(0.0)
    assert fin0 == 0.0
    assert k0 == pytest.approx(280.0, rel=0.01, abs=0.0)
    k_fd = 2.0 * _central_difference(f_qs_reference, P.d, 1e-5)
    assert k0 == pytest.approx(k_fd, rel=1e-6, abs=0.0)
    ds = np.array([1e-3, 0.01, 0.03])
    np.testing.assert_allclose(FILMS.f_in(-ds), -FILMS.f_in(ds), rtol=1e-13)


@pytest.mark.parametrize(
    ("delta", "v1", "v2"), [(0.0, 6700.0, 0.0), (0.004, 3000.0, 5000.0), (-0.012, 8e3, 2e3)]
)
def test_f_em_is_minus_film1_plus_film2(delta: float, v1: float, v2: float) -> None:
    """Eq 20: F_em = -F_em,1(d + delta, V1) + F_em,2(d - delta, V2), F_em,i = alpha x V^2."""
    alpha = P.chi * math.pi**2 * (P.r_M + P.r_m) ** 2 * P.eps / P.volume
    f1 = FILMS.maxwell(P.d + delta, v1)
    f2 = FILMS.maxwell(P.d - delta, v2)
    assert f1 == pytest.approx(alpha * (P.d + delta) * v1**2, rel=1e-12, abs=0.0)
    f_em = FILMS.f_em(delta, v1**2, v2**2)
    assert f_em == pytest.approx(-f1 + f2, rel=1e-12, abs=1e-15)
    # the expanded form of MODEL.md §4
    expanded = alpha * P.d * (v2**2 - v1**2) - alpha * delta * (v1**2 + v2**2)
    assert f_em == pytest.approx(expanded, rel=1e-12, abs=1e-15)


def test_v1_drives_delta_positive() -> None:
    """Activating film 1 alone gives a negative F_em at delta = 0, i.e. delta moves positive."""
    assert FILMS.f_em(0.0, 6000.0**2, 0.0) < 0.0
    assert FILMS.f_em(0.0, 0.0, 6000.0**2) > 0.0


def test_thickness_and_field() -> None:
    """t(0) = t0/16 ≈ 94 um, t(d) ≈ 76 um, field at 6.7 kV and x = d ≈ 88 MV/m (MODEL.md §8)."""
    assert FILMS.thickness(0.0) == pytest.approx(P.t0 / 16.0, rel=1e-12, abs=0.0)
    assert FILMS.thickness(0.0) == pytest.approx(94e-6, rel=0.01, abs=0.0)
    l1 = L2 * math.sqrt(1.0 + P.d**2 / S**2)
    t_d = P.t0 / (P.lambda_r**2 * l1 * L2)
    assert FILMS.thickness(P.d) == pytest.approx(t_d, rel=1e-12, abs=0.0)
    assert FILMS.thickness(P.d) == pytest.approx(76e-6, rel=0.01, abs=0.0)
    assert FILMS.thickness(-P.d) == pytest.approx(t_d, rel=1e-12, abs=0.0)
    assert 6700.0 / FILMS.thickness(P.d) == pytest.approx(88e6, rel=0.01, abs=0.0)
    # volume is conserved: t * lambda_1 * lambda_2 is the same at every x
    for x in (0.0, 0.01, 0.05):
        l1x, l2x = FILMS.stretches(x)
        flat = P.t0 / P.lambda_r**2
        assert FILMS.thickness(x) * l1x * l2x == pytest.approx(flat, rel=1e-12, abs=0.0)


# --- viscoelastic state space --------------------------------------------------------------


def test_state_space_matrices() -> None:
    """A, B, D from MODEL.md §3: B = -[v1 c1/c0, v2 c2/c0], D = 1/c0."""
    np.testing.assert_allclose(FILMS.v_rates, (P.v1, P.v2), rtol=1e-15)
    np.testing.assert_allclose(FILMS.B, (-P.v1 * P.c1 / P.c0, -P.v2 * P.c2 / P.c0), rtol=1e-14)
    assert abs(FILMS.D * P.c0 - 1.0) < 1e-12


def _rhs_constant(fin: float):  # type: ignore[no-untyped-def]
    """gamma' = A gamma + B Fin for constant Fin."""
    (b1, b2), (v1, v2) = FILMS.B, FILMS.v_rates
    return lambda _t, g: [-v1 * g[0] + b1 * fin, -v2 * g[1] + b2 * fin]


def test_step_response_is_relaxation_function() -> None:
    """Step of Fin from gamma = 0: F_ve(t) = g(t)/c0 Fin, jumps to Fin/c0, relaxes to Fin."""
    fin = 1.7
    t = np.linspace(0.0, 20.0, 201)
    sol = solve_ivp(_rhs_constant(fin), (0, 20), [0.0, 0.0], t_eval=t, rtol=1e-12, atol=1e-14)
    f_ve = FILMS.f_ve(sol.y[0], sol.y[1], fin)
    g = P.c0 + P.c1 * np.exp(-P.v1 * t) + P.c2 * np.exp(-P.v2 * t)  # Eq 4 written out
    np.testing.assert_allclose(FILMS.relaxation(t), g, rtol=1e-14)
    np.testing.assert_allclose(f_ve, g / P.c0 * fin, rtol=1e-9)
    assert f_ve[0] == pytest.approx(fin / P.c0, rel=1e-12, abs=0.0)
    assert f_ve[-1] == pytest.approx(fin, rel=1e-6, abs=0.0)
    assert FILMS.relaxation(0.0) == pytest.approx(1.0, rel=1e-14, abs=0.0)


def _delta(t: float) -> float:
    """A smooth history with delta(0) = 0: ramp plus two sines [m]."""
    return (
        2e-3 * t + 6e-3 * math.sin(2.1 * t) + 3e-3 * math.sin(7.3 * t + 0.4) - 3e-3 * math.sin(0.4)
    )


def _delta_dot(t: float) -> float:
    """d delta / dt [m/s]."""
    return 2e-3 + 6e-3 * 2.1 * math.cos(2.1 * t) + 3e-3 * 7.3 * math.cos(7.3 * t + 0.4)


def test_state_space_equals_qlv_convolution() -> None:
    """Eq 5: F_ve(t) = int_0^t g(t - tau) d/dtau [Fin(delta(tau)) / c0] dtau, from gamma = 0."""
    assert _delta(0.0) == 0.0
    (b1, b2), (v1, v2) = FILMS.B, FILMS.v_rates

    def rhs(t: float, g: np.ndarray) -> list[float]:
        fin = f_in_reference(_delta(t))
        return [-v1 * g[0] + b1 * fin, -v2 * g[1] + b2 * fin]

    times = [0.3, 1.1, 2.5, 3.7, 5.0]
    sol = solve_ivp(rhs, (0, 5.0), [0.0, 0.0], method="DOP853", t_eval=times, rtol=1e-13,
                    atol=1e-16)  # fmt: skip
    for k, t in enumerate(times):
        f_ve = FILMS.f_ve(sol.y[0, k], sol.y[1, k], FILMS.f_in(_delta(t)))

        def integrand(tau: float, t: float = t) -> float:
            slope = FILMS.f_in_with_slope(_delta(tau))[1]
            return float(FILMS.relaxation(t - tau)) * slope * _delta_dot(tau) / P.c0

        conv, _ = quad(integrand, 0.0, t, epsabs=1e-15, epsrel=1e-11, limit=400)
        assert f_ve == pytest.approx(conv, rel=1e-6, abs=0.0), t
        assert abs(conv) > 0.05  # a meaningful force, not a trivially small one


# 1e-7, 1e-6: v h tiny (1/v - k0/(v h) would cancel); 2.3e-3, 2.4e-3: v1 h on both sides of 0.01
@pytest.mark.parametrize("h", [1e-7, 1e-6, 1e-4, 2e-4, 1e-3, 2.3e-3, 2.4e-3, 0.05, 1.0, 10.0])
def test_gamma_hold_is_exact_for_linear_input(h: float) -> None:
    """gamma_k(h) for Fin(t) = a + b t equals the exact variation-of-constants solution."""
    gamma0, fin_a, fin_b = (0.3, -0.2), 1.3, -2.0
    fin_h = fin_a + fin_b * h
    for (phi, b0, b1), v, b, g0 in zip(
        FILMS.gamma_hold_coefficients(h), FILMS.v_rates, FILMS.B, gamma0, strict=True
    ):
        forced, _ = quad(lambda tau, v=v: math.exp(-v * (h - tau)) * (fin_a + fin_b * tau), 0, h,
                         epsabs=0.0, epsrel=1e-13)  # fmt: skip
        exact = math.exp(-v * h) * g0 + b * forced
        assert phi * g0 + b0 * fin_a + b1 * fin_h == pytest.approx(exact, rel=1e-12, abs=1e-300)
        # a pure ramp from zero isolates the first-order-hold weight b1
        ramp, _ = quad(lambda tau, v=v: math.exp(-v * (h - tau)) * tau, 0, h, epsabs=0.0,
                       epsrel=1e-13)  # fmt: skip
        assert b1 * h == pytest.approx(b * ramp, rel=1e-12, abs=0.0)
