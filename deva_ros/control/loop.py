"""The closed loop fused into one compiled kernel: plant and controller, period after period.

``run_periods`` composes the same kernels as ``Plant.step`` (``physics.kernels.advance``) and
``Controller.step`` (``control.kernels``: observer prediction + correction, DOB, impedance law
with the field / v_max caps) in the same order, for the normal path only. Whatever it does not
handle - a fault of the controller (non-finite or absurd measurement, diverged estimate,
non-finite law output), a voltage outside [0, v_max], an irregular measurement interval, a
supply trip, a non-converged plant stage - stops it at that period: the caller then runs the
class path (``sim.closed_loop.ClosedLoop``), which has the safety behaviour.

Rows of ``out`` (one per period, values at t_k, as ``closed_loop.columns_of``): the 12
loop columns, the 15 controller fields (``contract.CONTROLLER_STATE_NAMES``), the 12 plant
fields (``contract.PLANT_STATE_NAMES``), then EXTRA_COLUMNS.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.kernels import (
    Tup,
    correct,
    dob_update,
    f_ve_hat,
    input_caps,
    known_force,
    law,
    pmin,
    predict,
)
from deva_ros.physics.jit import kernel
from deva_ros.physics.kernels import (
    PlantX,
    SupplyState,
    advance,
    env_force,
    f_em,
    f_in,
    supply_command,
    truth,
)

EXTRA_COLUMNS = ("external_force", "plant_command1", "plant_command2", "watchdog1", "watchdog2")
N_COLUMNS = 12 + 15 + 12 + len(EXTRA_COLUMNS)


@kernel
def truth_row(row: NDArray[np.float64], x: PlantX, f_int: float, s1: SupplyState,
              s2: SupplyState, film: Tup) -> tuple[float, float]:  # fmt: skip
    """Write the plant's ground truth (``Plant.state``) into row[27:39]; return (F_ve, F_em)."""
    vals = truth(x, f_int, s1, s2, film)
    for i in range(12):
        row[27 + i] = vals[i]
    return vals.F_ve, vals.F_em


@kernel
def run_periods(
    inputs: NDArray[np.float64], out: NDArray[np.float64], x: Tup, s1: Tup, s2: Tup,
    n_sub: int, plant_c: Tup, film: Tup, env: Tup, sup: Tup, ctrl_c: Tup,
    gain: NDArray[np.float64], cfilm: Tup, law_c: Tup,
) -> int:  # fmt: skip
    """Run the periods of ``inputs`` (rows: delta_d, delta_d', delta_d'', S_d, b, external
    force, disturbance) from the plant state x = (delta, delta', gamma1, gamma2) at t = 0 with
    supply states s1, s2 (``HVSupply.kernel_state``) and a fresh controller; write one row of
    ``out`` per period. Returns the number of periods run: less than len(inputs) where the
    class path must take over.

    plant_c = (m, sub-step h); ctrl_c = (m, T, v_max, field limit, DOB on 1/0,
    L, exp(-L T), Eq 38 variant 1/0); ``gain``: the observer gain for one period.
    """
    p_mass, h_sub = plant_c
    c_mass, period, v_max, field_limit, dob_on, dob_gain, dob_phi, eq38 = ctrl_c
    d_c, alpha_c = cfilm.d, cfilm.alpha
    t, t_last = 0.0, -math.inf
    z = (0.0, 0.0, 0.0, 0.0, 0.0)
    u1, u2, f_int_c, est, p0, known0, started = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    for k in range(inputs.shape[0]):
        row, inp = out[k], inputs[k]
        rd, rv, ra, S_d, b, f_ext, f_dist = inp[0], inp[1], inp[2], inp[3], inp[4], inp[5], inp[6]
        f_int = env_force(x.delta, x.velocity, f_ext, env)[0]  # Plant.set_inputs
        md, mf = x.delta, f_int  # ideal sensors
        fve_true, fem_true = truth_row(row, x, f_int, s1, s2, film)
        # --- Controller.step ---
        if not (math.isfinite(md) and math.isfinite(mf)) or abs(md) >= d_c:
            return k
        h = t - t_last
        if k == 0:
            fin = f_in(md, cfilm)  # StateObserver.reset: at rest, relaxed films
            z = (md, 0.0, cfilm.b1 * fin / cfilm.v1, cfilm.b2 * fin / cfilm.v2, 0.0)
        elif abs(h / period - 1.0) < 0.25:  # the gain of one period
            z = correct(predict(z, u1, u2, f_int_c, h, c_mass, cfilm), md, gain)
        else:
            return k
        t_last = t
        if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])
                and math.isfinite(z[3]) and math.isfinite(z[4])):  # fmt: skip
            return k
        f_int_c = mf
        ref = (rd, rv, ra)
        fve = f_ve_hat(z[2], z[3], md, cfilm)
        if dob_on != 0.0 and started:  # DisturbanceObserver.end_period
            phi = dob_phi if h == period else math.exp(-dob_gain * h)
            known = known_force(eq38 != 0.0, md, z[1], fve, f_int_c, u1, u2, ref, S_d, b,
                                c_mass, cfilm)  # fmt: skip
            est = dob_update(est, p0, known0, c_mass * z[1], known, h, phi)
            started = False
        f_hat = est if dob_on != 0.0 else 0.0
        cap1, cap2 = input_caps(md, v_max, field_limit, cfilm)
        lu1, lu2, _, S, _, sigma, infeasible = law(
            md, md - rd, z[1] - rv, ra, fve, f_hat, S_d, b, cap1, cap2, law_c
        )
        if not (math.isfinite(lu1) and math.isfinite(lu2)) or min(lu1, lu2) < 0.0:
            return k
        v1c, v2c = pmin(math.sqrt(lu1), v_max), pmin(math.sqrt(lu2), v_max)
        if not (0.0 <= v1c <= v_max and 0.0 <= v2c <= v_max):
            return k
        up1, up2 = u1, u2  # held during the period ending now
        u1, u2 = v1c * v1c, v2c * v2c
        if dob_on != 0.0:  # DisturbanceObserver.start_period
            p0 = c_mass * z[1]
            known0 = known_force(eq38 != 0.0, md, z[1], fve, f_int_c, u1, u2, ref, S_d, b,
                                 c_mass, cfilm)  # fmt: skip
            started = True
        # m delta'' = F_int - F_ve_hat - F_em_model(delta, u) + F_dist  (MODEL.md §6)
        unexplained = f_dist + (fve - fve_true) + (f_em(x.delta, up1, up2, cfilm) - fem_true)
        head = (t, md, mf, rd, rv, ra, S_d, b, v1c, v2c, f_dist, unexplained,
                z[0], z[1], z[2], z[3], fve, f_hat, S_d, S, alpha_c * (u1 + u2), sigma, b,
                md - rd, infeasible, v1c, v2c)  # fmt: skip
        for i in range(27):
            row[i] = head[i]
        extra = (f_ext, s1.target, s2.target, s1.watchdog, s2.watchdog)
        for i in range(5):
            row[39 + i] = extra[i]
        # --- Plant.step: command the supplies (HVSupply.command), then advance ---
        if s1.trip_field != 0.0 or s2.trip_field != 0.0:
            return k
        s1, s2 = supply_command(s1, v1c, t, sup), supply_command(s2, v2c, t, sup)
        y = advance(n_sub, h_sub, t, x, s1, s2, p_mass, f_ext, f_dist, film, env, sup)
        if not y.ok or y.s1.trip_field != 0.0 or y.s2.trip_field != 0.0:
            return k
        t, x, s1, s2 = y.t, y.x, y.s1, y.s2
    return inputs.shape[0]
