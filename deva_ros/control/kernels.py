"""Pure-float kernels of the controller (compiled by numba when installed, see
``deva_ros.physics.jit``); the arithmetic of ``observer.StateObserver`` term for term."""

from __future__ import annotations

from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import Tup, f_in


@kernel
def model_rhs(
    delta: float, velocity: float, g1: float, g2: float, u1: float, u2: float, f: float,
    mass: float, film: Tup,
) -> tuple[float, float, float, float]:  # fmt: skip
    """Model right-hand side z' for F_int = f [N] and inputs u [V^2] (Eq 14, 21)."""
    D, b1, b2, v1, v2, alpha = film[11:17]
    fin = f_in(delta, film)
    f_em = alpha * (film[0] * (u2 - u1) - delta * (u1 + u2))  # Eq 20
    accel = (f - (g1 + g2 + D * fin) - f_em) / mass
    return velocity, accel, -v1 * g1 + b1 * fin, -v2 * g2 + b2 * fin


@kernel
def predict(z: Tup, u1: float, u2: float, f_int: float, h: float, mass: float, film: Tup) -> Tup:
    """RK4 over h [s] of z = [delta, delta', gamma1, gamma2, d] with u [V^2] and F_int [N]
    held (d constant)."""
    d0, w0, g10, g20, dist = z
    f = f_int + dist
    a1, b1, c1, e1 = model_rhs(d0, w0, g10, g20, u1, u2, f, mass, film)
    hh = 0.5 * h
    a2, b2, c2, e2 = model_rhs(d0 + hh * a1, w0 + hh * b1, g10 + hh * c1, g20 + hh * e1,
                               u1, u2, f, mass, film)  # fmt: skip
    a3, b3, c3, e3 = model_rhs(d0 + hh * a2, w0 + hh * b2, g10 + hh * c2, g20 + hh * e2,
                               u1, u2, f, mass, film)  # fmt: skip
    a4, b4, c4, e4 = model_rhs(d0 + h * a3, w0 + h * b3, g10 + h * c3, g20 + h * e3,
                               u1, u2, f, mass, film)  # fmt: skip
    s = h / 6.0
    return (
        d0 + s * (a1 + 2.0 * (a2 + a3) + a4),
        w0 + s * (b1 + 2.0 * (b2 + b3) + b4),
        g10 + s * (c1 + 2.0 * (c2 + c3) + c4),
        g20 + s * (e1 + 2.0 * (e2 + e3) + e4),
        dist,
    )
