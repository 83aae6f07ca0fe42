"""Impedance law with admissibility (MODEL.md §5): Eq 28 in closed loop and the three modes."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import odeint

from deva_ros.control import kernels
from deva_ros.control.kernels import LawOutput
from deva_ros.control.params import Admissibility
from deva_ros.physics.films import FilmModel
from deva_ros.physics.params import FilmParams

FILMS = FilmModel(FilmParams())
ALPHA, D = FILMS.alpha, FILMS.d
U_MIN, U_MAX = 1.0, 1.0e8  # (1 V)^2, (10 kV)^2
FLOOR = 2.0 * ALPHA * D * U_MIN  # 2 alpha d u_min [N]


def make_law(mode: str, mass: float = 0.01) -> Callable[..., LawOutput]:
    """The law's kernel with the default film constants and input limits, called by keyword:
    law(delta=, e=, e_dot=, accel_d=, f_ve_hat=, f_dist_hat=, S_d=, b=[, u_max=(cap1, cap2)])."""
    c = kernels.Law(ALPHA, D, mass, U_MIN, 2.0 * ALPHA * D, float(Admissibility.of(mode)))

    def law(*, u_max: tuple[float, float] = (U_MAX, U_MAX), **kw: float) -> LawOutput:
        return kernels.law(kw["delta"], kw["e"], kw["e_dot"], kw["accel_d"], kw["f_ve_hat"],
                           kw["f_dist_hat"], kw["S_d"], kw["b"], *u_max, c)  # fmt: skip

    return law


def f_em_eq20(delta: float, u1: float, u2: float) -> float:
    """Eq 20 written out: alpha d (u2 - u1) - alpha delta (u1 + u2) [N]."""
    return ALPHA * D * (u2 - u1) - ALPHA * delta * (u1 + u2)


def eq26_27(
    delta: float,
    delta_d: float,
    e_dot: float,
    a_d: float,
    f_ve: float,
    f_dist: float,
    S_d: float,
    b: float,
    m: float,
) -> tuple[float, float]:
    """The unraised inputs of MODEL.md §5, Eq 26-27 as written out there."""
    k = 2.0 * ALPHA * D
    rest = f_ve + m * a_d - b * e_dot - f_dist
    u1 = (rest + S_d * (D - 2.0 * delta + delta_d)) / k
    u2 = (-rest + S_d * (D + 2.0 * delta - delta_d)) / k
    return u1, u2


# --- Eq 28 in a continuous closed loop --------------------------------------------------------


def closed_form_error(
    t: np.ndarray, m: float, b: float, S: float, F: float, e0: float, v0: float
) -> np.ndarray:
    """e(t) of m e'' + b e' + S e = F (overdamped), e(0) = e0, e'(0) = v0."""
    disc = math.sqrt(b * b - 4.0 * m * S)
    r1, r2 = (-b + disc) / (2.0 * m), (-b - disc) / (2.0 * m)
    ess = F / S
    c2 = (v0 - r1 * (e0 - ess)) / (r2 - r1)
    c1 = e0 - ess - c2
    return ess + c1 * np.exp(r1 * t) + c2 * np.exp(r2 * t)


@pytest.mark.parametrize(
    ("b", "S_d", "amplitude", "raised"),
    [(10.0, 50.0, 0.0015, False), (50.0, 50.0, 0.0015, False),
     (10.0, 12.5, 0.006, True), (50.0, 12.5, 0.006, True)],
)  # fmt: skip
def test_control_in_plant_model_gives_eq28(
    b: float, S_d: float, amplitude: float, raised: bool
) -> None:
    """m = 0.01 kg, exact state, co_contraction: e(t) obeys m e'' + b e' + S_d e = F_int to
    1e-4 of max |e|, also while the co-contraction raise S_c > S_d is active."""
    m, f_int, e0, v0 = 0.01, 0.05, -0.001, 0.01
    w = 2.0 * math.pi * 1.0  # delta_d = A sin(w t)
    law = make_law("co_contraction", mass=m)
    (b1, b2), (v1, v2) = FILMS.B, FILMS.v_rates

    def control(t: float, x: np.ndarray) -> LawOutput:
        delta, vel, g1, g2 = x
        dd, dd1, dd2 = (amplitude * math.sin(w * t), amplitude * w * math.cos(w * t),
                        -amplitude * w * w * math.sin(w * t))  # fmt: skip
        f_ve = g1 + g2 + FILMS.D * FILMS.f_in(delta)  # exact state: F_ve_hat = F_ve
        return law(delta=delta, e=delta - dd, e_dot=vel - dd1, accel_d=dd2, f_ve_hat=f_ve,
                   f_dist_hat=0.0, S_d=S_d, b=b)  # fmt: skip

    def rhs(t: float, x: np.ndarray) -> list[float]:
        delta, vel, g1, g2 = x
        fin = FILMS.f_in(delta)
        f_ve = g1 + g2 + FILMS.D * fin
        out = control(t, x)
        acc = (f_int - f_ve - f_em_eq20(delta, out.u1, out.u2)) / m
        return [vel, acc, -v1 * g1 + b1 * fin, -v2 * g2 + b2 * fin]

    delta0 = e0  # delta_d(0) = 0
    x0 = [delta0, amplitude * w + v0, *FILMS.relaxed_gamma(FILMS.f_in(delta0))]
    t_eval = np.linspace(0.0, 1.0, 501)
    x, info = odeint(rhs, x0, t_eval, rtol=1e-10, atol=[1e-13, 1e-11, 1e-12, 1e-12],
                     tfirst=True, full_output=True, mxstep=100_000)  # fmt: skip
    assert info["message"] == "Integration successful.", info["message"]
    e = x[:, 0] - amplitude * np.sin(w * t_eval)
    ref = closed_form_error(t_eval, m, b, S_d, f_int, e0, v0)
    assert np.max(np.abs(e - ref)) < 1e-4 * np.max(np.abs(ref))
    outs = [control(t, xk) for t, xk in zip(t_eval, x, strict=True)]
    assert not any(out.infeasible for out in outs)
    share = np.mean([out.S_c > S_d * (1.0 + 1e-9) for out in outs])
    if raised:
        assert share > 0.3  # the raise really was active for much of the run
    else:
        assert share == 0.0


# --- per-call algebra of the three modes --------------------------------------------------

DELTA = st.floats(-0.018, 0.018)
CALL = st.fixed_dictionaries(
    {
        "delta": DELTA,
        "delta_d": DELTA,
        "e_dot": st.floats(-0.05, 0.05),
        "accel_d": st.floats(-2.0, 2.0),
        "f_ve_hat": st.floats(-4.0, 4.0),
        "f_dist_hat": st.floats(-0.5, 0.5),
        "S_d": st.floats(0.0, 200.0),
        "b": st.floats(0.0, 50.0),
    }
)


def call(law: Callable[..., LawOutput], c: dict[str, float]) -> LawOutput:
    """The law for one sampled call (e = delta - delta_d)."""
    return law(delta=c["delta"], e=c["delta"] - c["delta_d"], e_dot=c["e_dot"],
               accel_d=c["accel_d"], f_ve_hat=c["f_ve_hat"], f_dist_hat=c["f_dist_hat"],
               S_d=c["S_d"], b=c["b"])  # fmt: skip


def f_star_of(c: dict[str, float], S: float, m: float = 0.01) -> float:
    """Eq 25 + F_dist_hat with stiffness S."""
    e = c["delta"] - c["delta_d"]
    return -c["f_ve_hat"] - m * c["accel_d"] + c["b"] * c["e_dot"] + S * e + c["f_dist_hat"]


def scale(c: dict[str, float]) -> float:
    """Size of the forces in a call [N], for rounding tolerances."""
    return 1.0 + abs(c["f_ve_hat"]) + abs(c["f_dist_hat"]) + c["S_d"] * D + 0.05 * c["b"]


def unraised(c: dict[str, float], m: float = 0.01) -> tuple[float, float]:
    """Eq 26-27 inputs of a call."""
    return eq26_27(c["delta"], c["delta_d"], c["e_dot"], c["accel_d"], c["f_ve_hat"],
                   c["f_dist_hat"], c["S_d"], c["b"], m)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(CALL)
def test_co_contraction_keeps_f_em_star_with_the_smallest_common_mode(c: dict[str, float]) -> None:
    """S_c = max(S_d, (2 alpha d u_min + F*)/(d - delta), (2 alpha d u_min - F*)/(d + delta))
    when a raise is needed; F_em = F_em*; one input at u_min; sigma from Eq 26-27."""
    out = call(make_law("co_contraction"), c)
    f_star = f_star_of(c, c["S_d"])
    tol = 1e-12 * scale(c)
    assert out.f_em_star == pytest.approx(f_star, abs=tol)
    assert c["S_d"] == out.S
    u1_0, u2_0 = unraised(c)
    sigma = max(U_MIN - u1_0, U_MIN - u2_0)
    assert out.sigma == pytest.approx(sigma, abs=1e-9 * (1.0 + abs(u1_0) + abs(u2_0)))
    assert min(out.u1, out.u2) >= U_MIN and max(out.u1, out.u2) <= U_MAX
    if out.infeasible:  # only the 10 kV cap can make |delta| < d infeasible
        assert max(out.u1, out.u2) == U_MAX
        return
    assert f_em_eq20(c["delta"], out.u1, out.u2) == pytest.approx(f_star, abs=tol)
    if out.sigma > 0.0:
        delta = c["delta"]
        S_c = max(c["S_d"], (FLOOR + f_star) / (D - delta), (FLOOR - f_star) / (D + delta))
        assert out.S_c == pytest.approx(S_c, rel=1e-9)
        assert min(out.u1, out.u2) == pytest.approx(U_MIN, abs=1e-6)
    else:
        assert out.S_c == pytest.approx(c["S_d"], rel=1e-9, abs=1e-12)
        assert (out.u1, out.u2) == pytest.approx((u1_0, u2_0), rel=1e-12, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(CALL)
def test_stiffness_mode_follows_the_raised_stiffness(c: dict[str, float]) -> None:
    """F_em(u) = -F_ve_hat - m a_d + b e' + S e + F_dist_hat with the returned S; S > S_d only
    when an unraised input is below u_min, and then S is the smallest that lifts both."""
    out = call(make_law("stiffness"), c)
    u1_0, u2_0 = unraised(c)
    assert min(out.u1, out.u2) >= U_MIN and max(out.u1, out.u2) <= U_MAX
    if min(u1_0, u2_0) >= U_MIN:
        assert c["S_d"] == out.S
    if out.infeasible:
        return
    S = out.S
    assert f_em_eq20(c["delta"], out.u1, out.u2) == pytest.approx(
        f_star_of(c, S), abs=1e-12 * (scale(c) + S * D)
    )
    assert out.S_c == pytest.approx(S, rel=1e-9)  # the split uses S as its common mode
    if c["S_d"] < S:
        assert out.sigma > 0.0
        assert min(out.u1, out.u2) == pytest.approx(U_MIN, abs=1e-6 * (1.0 + S))
        # a slightly smaller S would put an input below u_min
        S_less = S * (1.0 - 1e-6)
        c_less = {**c, "S_d": S_less}
        assert min(unraised(c_less)) < U_MIN


@settings(max_examples=300, deadline=None)
@given(CALL)
def test_paper_sigma_adds_positive_feedback_force(c: dict[str, float]) -> None:
    """Eq 32 as printed: u_i + sigma changes F_em by exactly -2 alpha sigma delta."""
    out = call(make_law("paper_sigma"), c)
    f_star = f_star_of(c, c["S_d"])
    u1_0, u2_0 = unraised(c)
    sigma = max(U_MIN - u1_0, U_MIN - u2_0)
    assert out.sigma == pytest.approx(sigma, abs=1e-9 * (1.0 + abs(u1_0) + abs(u2_0)))
    if out.infeasible:
        return
    added = f_em_eq20(c["delta"], out.u1, out.u2) - f_star
    tol = 1e-12 * scale(c) + 1e-9 * ALPHA * abs(sigma)
    if sigma > 0.0:
        assert (out.u1, out.u2) == pytest.approx((u1_0 + sigma, u2_0 + sigma), rel=1e-12, abs=1e-6)
        assert added == pytest.approx(-2.0 * ALPHA * sigma * c["delta"], abs=tol)
    else:
        assert added == pytest.approx(0.0, abs=tol)


def test_admissible_call_gives_exactly_eq26_27() -> None:
    """At delta = 1 mm with S_d = 50 no raise is needed: u from Eq 26-27, F_em = F_em*."""
    c = {"delta": 0.001, "delta_d": 0.0005, "e_dot": 0.002, "accel_d": 0.3, "f_ve_hat": 0.3,
         "f_dist_hat": 0.02, "S_d": 50.0, "b": 10.0}  # fmt: skip
    u_ref = unraised(c)
    f_star = f_star_of(c, 50.0)
    for mode in ("co_contraction", "stiffness", "paper_sigma"):
        out = call(make_law(mode), c)
        assert not out.infeasible
        assert out.sigma < 0.0
        assert (out.u1, out.u2) == pytest.approx(u_ref, rel=1e-12)
        assert f_em_eq20(c["delta"], out.u1, out.u2) == pytest.approx(f_star, rel=1e-12)
        assert out.S == 50.0 and out.S_c == pytest.approx(50.0, rel=1e-12)


def test_co_contraction_raise_example_puts_u2_at_u_min() -> None:
    """S_d = 12.5 N/m at delta = 4 mm: F* ~ -1.3 N needs S_c > S_d; u2 = u_min exactly."""
    c = {"delta": 0.004, "delta_d": 0.004, "e_dot": 0.0, "accel_d": 0.0,
         "f_ve_hat": FILMS.f_in(0.004), "f_dist_hat": 0.0, "S_d": 12.5, "b": 10.0}  # fmt: skip
    out = call(make_law("co_contraction"), c)
    f_star = -FILMS.f_in(0.004)
    S_c = (FLOOR - f_star) / (D + 0.004)
    assert S_c > 12.5 * 3
    assert out.S_c == pytest.approx(S_c, rel=1e-12)
    assert out.u2 == pytest.approx(U_MIN, abs=1e-6)
    assert f_em_eq20(0.004, out.u1, out.u2) == pytest.approx(f_star, rel=1e-12)
    assert out.sigma > 0.0 and not out.infeasible


@pytest.mark.parametrize("mode", ["co_contraction", "stiffness", "paper_sigma"])
@pytest.mark.parametrize("delta", [0.02, -0.02, 0.025, -0.03])
def test_infeasible_outside_the_travel(mode: str, delta: float) -> None:
    """|delta| >= d: no admissible input exists; flagged, inputs still within the limits."""
    out = make_law(mode)(delta=delta, e=0.0, e_dot=0.0, accel_d=0.0,
                         f_ve_hat=FILMS.f_in(delta), f_dist_hat=0.0, S_d=50.0, b=10.0)  # fmt: skip
    assert out.infeasible
    assert min(out.u1, out.u2) >= U_MIN and max(out.u1, out.u2) <= U_MAX


@pytest.mark.parametrize("mode", ["co_contraction", "stiffness", "paper_sigma"])
def test_infeasible_when_a_cap_is_exceeded(mode: str) -> None:
    """A demand above V_max^2 (or a per-input cap) saturates at the cap and is flagged."""
    law = make_law(mode)
    # delta = e = 0, S_d = 200: F* = -F_ve_hat, u1 = (S_d d + F_ve_hat) / (2 alpha d) and
    # u2 = (S_d d - F_ve_hat) / (2 alpha d) > 0: no raise; F_ve_hat = 1 N gives u1 ~ 8.4e7 V^2
    kw = {"delta": 0.0, "e": 0.0, "e_dot": 0.0, "accel_d": 0.0, "f_dist_hat": 0.0,
          "S_d": 200.0, "b": 10.0}  # fmt: skip
    u1_want = (200.0 * D + 1.0) / (2.0 * ALPHA * D)
    assert 6e7 < u1_want < U_MAX
    ok = law(f_ve_hat=1.0, **kw)
    assert not ok.infeasible and ok.u1 == pytest.approx(u1_want, rel=1e-12)
    capped = law(f_ve_hat=1.0, u_max=(6e7, U_MAX), **kw)
    assert capped.infeasible and capped.u1 == 6e7
    over = law(f_ve_hat=3.0, **kw)  # u1 ~ 1.2e8 > (10 kV)^2
    assert over.infeasible and over.u1 == U_MAX
    assert over.u2 >= U_MIN


@settings(max_examples=200, deadline=None)
@given(CALL, st.sampled_from(["co_contraction", "stiffness", "paper_sigma"]),
       st.floats(1e6, 1e8), st.floats(1e6, 1e8))  # fmt: skip
def test_inputs_always_within_limits(
    c: dict[str, float], mode: str, cap1: float, cap2: float
) -> None:
    """Whatever the call, u_min <= u_i <= cap_i, and exceeding a cap is flagged."""
    law = make_law(mode)
    free = call(law, c)
    out = law(delta=c["delta"], e=c["delta"] - c["delta_d"], e_dot=c["e_dot"],
              accel_d=c["accel_d"], f_ve_hat=c["f_ve_hat"], f_dist_hat=c["f_dist_hat"],
              S_d=c["S_d"], b=c["b"], u_max=(cap1, cap2))  # fmt: skip
    assert U_MIN <= out.u1 <= cap1 and U_MIN <= out.u2 <= cap2
    if free.u1 > cap1 or free.u2 > cap2:
        assert out.infeasible
