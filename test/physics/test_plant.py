"""The integrated plant (MODEL.md §3, §4, §8): accuracy, equilibria, dynamics, sensors, faults."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from deva_ros.errors import ConfigError
from deva_ros.params import from_mapping
from deva_ros.physics.params import FilmParams, PlantParams
from deva_ros.physics.plant import Plant
from deva_ros.physics.supply import Verdict

P = FilmParams()


def make_plant(**data: Any) -> Plant:
    """A plant from a (possibly dotted) parameter mapping."""
    return Plant(from_mapping(PlantParams, data))


def run(
    plant: Plant, dt: float, commands: np.ndarray, force: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step k of dt [s] with commands[k] [V] and force[k] [N]: (t, delta, velocity) after
    each step."""
    rows = []
    for k in range(len(commands)):
        plant.step(dt, (commands[k, 0], commands[k, 1]), force[k])
        rows.append((plant.t, plant.delta, plant.velocity))
    return tuple(np.array(rows).T)  # type: ignore[return-value]


def smoothstep(s: float) -> float:
    """C2 ramp from 0 (s <= 0) to 1 (s >= 1)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def fin_ref(delta: float) -> float:
    """Fin(delta) from Eq 6 written out (independent of films.py)."""
    s, l2 = P.r_M - P.r_m, P.lambda_p / P.lambda_r

    def f_qs(x: float) -> float:
        l1 = l2 * math.sqrt(1.0 + x**2 / s**2)
        i1 = l1**2 + l2**2 + l1**-2 * l2**-2 - 3.0
        w = P.C1 + 2.0 * P.C2 * i1 + 3.0 * P.C3 * i1**2
        return P.xi * P.volume * w * (l1 * l2 - l1**-3 / l2) * x / (s * math.hypot(x, s))

    return f_qs(P.d + delta) - f_qs(P.d - delta)


def f_em_ref(delta: float, v1: float, v2: float) -> float:
    """Eq 20 written out with alpha from Eq 11."""
    alpha = P.chi * math.pi**2 * (P.r_M + P.r_m) ** 2 * P.eps / P.volume
    return alpha * P.d * (v2**2 - v1**2) - alpha * delta * (v1**2 + v2**2)


# --- (a) convergence ---------------------------------------------------------------------


def test_halving_the_physics_step_changes_delta_below_1um() -> None:
    """m = 0.01 kg, 10 s of varying voltages and force: 5 kHz vs 10 kHz differ by < 1e-6 m."""
    dt, n = 1e-3, 10_000
    t = dt * np.arange(n)
    commands = np.column_stack(
        [3000.0 + 2000.0 * np.sin(2 * np.pi * 0.7 * t),
         2500.0 + 1500.0 * np.sin(2 * np.pi * 0.3 * t + 1.0)]
    )  # fmt: skip
    force = 0.2 * np.sin(2 * np.pi * 1.3 * t)
    runs = [
        run(make_plant(mass=0.01, physics_rate_hz=rate), dt, commands, force)[1]
        for rate in (5000.0, 10000.0)
    ]
    assert np.max(np.abs(runs[0])) > 2e-3  # a real motion of millimetres
    assert np.max(np.abs(runs[0] - runs[1])) < 1e-6


# --- (b) equilibrium ---------------------------------------------------------------------


def test_settles_to_force_balance() -> None:
    """Constant V1, V2, F_ext, m = 0.1: delta solves Fin + F_em = F_ext; load cell reads F_int."""
    v1, v2, f_ext = 5000.0, 3000.0, 0.3
    delta_eq = brentq(lambda x: fin_ref(x) + f_em_ref(x, v1, v2) - f_ext, -0.019, 0.019,
                      xtol=1e-15, rtol=1e-15)  # fmt: skip
    assert 1e-3 < delta_eq < 1e-2  # V1 > V2 and F_ext > 0 both push delta positive
    plant = make_plant(mass=0.1, physics_rate_hz=1000.0)
    dt = 0.01
    for k in range(1, 1401):  # 2 s smooth ramp (no ringing), then 12 s of relaxation
        w = smoothstep(k * dt / 2.0)
        meas = plant.step(dt, (v1 * w, v2 * w), f_ext * w)
    s = plant.state
    assert s.voltage == (pytest.approx(v1, rel=1e-12), pytest.approx(v2, rel=1e-12))
    assert abs(s.delta - delta_eq) < 1e-7
    assert abs(s.velocity) < 1e-6
    assert s.f_int == f_ext
    assert meas.force == s.f_int and meas.delta == s.delta
    assert s.f_ve + s.f_em == pytest.approx(s.f_int, abs=1e-5)
    assert s.f_ve == pytest.approx(fin_ref(s.delta), abs=1e-4)  # relaxed: F_ve -> Fin


# --- (c) quasi-static m = 0 --------------------------------------------------------------


def test_massless_plant_is_force_balanced_at_every_step() -> None:
    """m = 0: F_ve + F_em = F_int at every step to 1e-9 N while everything varies."""
    plant = make_plant(mass=0.0)
    dt, worst, moved = 1e-3, 0.0, 0.0
    for k in range(1, 801):
        t = k * dt
        cmd = (4000.0 + 2500.0 * math.sin(5.0 * t), 3000.0 * (1.0 + math.cos(3.0 * t)) / 2.0)
        plant.step(dt, cmd, 0.4 * math.sin(7.0 * t) + (0.5 if t > 0.4 else 0.0))
        s = plant.state
        worst = max(worst, abs(s.f_ve + s.f_em - s.f_int))
        moved = max(moved, abs(s.delta))
    assert moved > 2e-3
    assert worst < 1e-9


# --- (d) m = 1 kg free oscillation -------------------------------------------------------


def test_heavy_load_oscillation_frequency_and_decay() -> None:
    """m = 1 kg, 0.05 N force step: damped oscillation as the linearised QLV model predicts.

    The instantaneous stiffness is k = Fin'(0)/c0 (≈ 337 N/m, omega ≈ 18.4 rad/s). The
    relaxation terms (v1 = 4.3, v2 = 0.7 1/s, well below omega) lower the dynamic stiffness a
    little and add loss, so physics predicts omega_d slightly below sqrt(k/m) (~0.5 %), a slow
    decay, and settling at the relaxed equilibrium Fin(delta) = F.
    """
    m, f_step = 1.0, 0.05
    k0 = (fin_ref(1e-6) - fin_ref(-1e-6)) / 2e-6
    k_inst = k0 / P.c0
    omega_0 = math.sqrt(k_inst / m)
    # characteristic polynomial: m s^2 (s+v1)(s+v2) + k0/c0 [c0 (s+v1)(s+v2) + c1 s (s+v2)
    # + c2 s (s+v1)] = 0
    q = np.polymul([1.0, P.v1], [1.0, P.v2])
    modulus = (
        P.c0 * q
        + P.c1 * np.polymul([1.0, 0.0], [1.0, P.v2])
        + P.c2 * np.polymul([1.0, 0.0], [1.0, P.v1])
    )
    roots = np.roots(np.polyadd(m * np.polymul([1.0, 0.0, 0.0], q), k_inst * modulus))
    assert np.all(roots.real < 0.0)  # stable
    osc = roots[np.argmax(roots.imag)]
    omega_d, decay = osc.imag, -osc.real

    plant = make_plant(mass=m, physics_rate_hz=1000.0)
    dt, n = 1e-3, 8000
    t, delta, v = run(plant, dt, np.zeros((n, 2)), np.full(n, f_step))
    up = np.where((v[:-1] < 0.0) & (v[1:] >= 0.0))[0]
    crossings = t[up] - v[up] * dt / (v[up + 1] - v[up])
    first = np.diff(crossings[:6])  # first five cycles
    omega_meas = 2.0 * math.pi / first.mean()
    assert omega_meas == pytest.approx(omega_0, rel=0.10)  # the requested 10 % check
    assert omega_meas == pytest.approx(omega_d, rel=2e-3)  # what the QLV model predicts
    assert omega_meas < omega_0  # relaxation softens the dynamic stiffness
    # envelope: velocity peaks per cycle decay as exp(-decay t)
    peaks = np.array([np.max(np.abs(v[up[i] : up[i + 1]])) for i in range(len(up) - 1)])
    rate = -np.polyfit(crossings[:-1], np.log(peaks), 1)[0]
    assert rate == pytest.approx(decay, rel=0.05)
    # whole trajectory against the linearised model (solve_ivp), then settling
    (b1, b2), d_gain = (-P.v1 * P.c1 / P.c0, -P.v2 * P.c2 / P.c0), 1.0 / P.c0

    def rhs(_t: float, y: np.ndarray) -> list[float]:
        x, w, g1, g2 = y
        return [w, (f_step - g1 - g2 - d_gain * k0 * x) / m,
                -P.v1 * g1 + b1 * k0 * x, -P.v2 * g2 + b2 * k0 * x]  # fmt: skip

    lin = solve_ivp(rhs, (0.0, t[-1]), [0.0] * 4, t_eval=t, method="DOP853", rtol=1e-10,
                    atol=1e-14).y[0]  # fmt: skip
    amplitude = np.max(np.abs(delta))
    assert np.max(np.abs(delta - lin)) < 2e-3 * amplitude
    delta_static = brentq(lambda x: fin_ref(x) - f_step, -0.01, 0.01, xtol=1e-15)
    last = t > t[-1] - 2 * math.pi / omega_d
    assert np.max(np.abs(delta[last] - delta_static)) < 0.05 * delta_static
    assert np.max(np.abs(v[last])) < 0.05 * np.max(np.abs(v))


# --- (e) contact wall --------------------------------------------------------------------


def test_contact_wall_stops_the_output() -> None:
    """A 4 N push against a wall at +5 mm: penetration from Fin + k_w (delta - x_w) = F."""
    f_ext, x_wall, k_wall = 4.0, 0.005, 1000.0
    plant = make_plant(
        mass=0.1, physics_rate_hz=1000.0,
        environment={"contact_enabled": True, "wall_position": x_wall,
                     "wall_stiffness": k_wall, "wall_damping": 20.0},
    )  # fmt: skip
    delta_eq = brentq(lambda x: fin_ref(x) + k_wall * max(x - x_wall, 0.0) - f_ext, 0.0, 0.019,
                      xtol=1e-15)  # fmt: skip
    assert fin_ref(x_wall) < f_ext  # the force is large enough to reach the wall
    k_film = (fin_ref(x_wall + 1e-6) - fin_ref(x_wall - 1e-6)) / 2e-6
    linear = (f_ext - fin_ref(x_wall)) / (k_wall + k_film)  # film preloaded at the wall
    assert delta_eq - x_wall == pytest.approx(linear, rel=0.01)
    dt = 0.01
    for k in range(1, 801):
        meas = plant.step(dt, None, f_ext * smoothstep(k * dt))
    s = plant.state
    assert abs(s.delta - delta_eq) < 1e-6
    penetration = s.delta - x_wall
    contact = k_wall * penetration + 20.0 * s.velocity  # spring plus damper, while in contact
    assert s.f_int == pytest.approx(f_ext - contact, rel=1e-12)
    assert meas.force == s.f_int
    assert s.f_ve + s.f_em == pytest.approx(s.f_int, abs=1e-5)


# --- (f) sensors -------------------------------------------------------------------------


def test_sensor_defaults_are_exact() -> None:
    """Default sensors report the true delta and F_int."""
    plant = make_plant(initial_delta=1.234567e-3, environment={"external_force": 0.3})
    for _ in range(5):
        meas = plant.step(1e-3, (2000.0, 500.0))
        s = plant.state
        assert (meas.t, meas.delta, meas.force) == (s.t, s.delta, s.f_int)


def _is_multiple(values: np.ndarray, step: float) -> bool:
    """All values are integer multiples of step (up to rounding)."""
    q = values / step
    return bool(np.all(np.abs(q - np.round(q)) < 1e-6))


def test_sensor_quantisation_without_noise() -> None:
    """Resolution only: the nearest multiple of the step."""
    delta0 = 1.2345678e-3
    plant = make_plant(
        initial_delta=delta0, environment={"external_force": 0.73},
        sensors={"position_resolution": 1e-5, "force_resolution": 0.05},
    )  # fmt: skip
    meas = plant.measure()
    assert meas.delta == pytest.approx(1.23e-3, rel=1e-12)
    assert meas.force == pytest.approx(0.75, rel=1e-12)


def test_sensor_noise_statistics_and_quantisation() -> None:
    """Noise std matches the setting (5 %) over many samples; readings sit on the grid."""
    sig_x, res_x, sig_f, res_f = 2e-6, 2e-7, 0.01, 1e-3
    delta0, f0 = 1.5e-3, 0.7
    plant = make_plant(
        initial_delta=delta0, environment={"external_force": f0},
        sensors={"position_noise": sig_x, "position_resolution": res_x,
                 "force_noise": sig_f, "force_resolution": res_f, "seed": 11},
    )  # fmt: skip
    samples = np.array([(m.delta, m.force) for m in (plant.measure() for _ in range(20000))])
    xs, fs = samples[:, 0], samples[:, 1]
    assert _is_multiple(xs, res_x) and _is_multiple(fs, res_f)
    # quantisation adds step^2/12 to the variance (0.08 % here)
    assert np.std(xs) == pytest.approx(math.sqrt(sig_x**2 + res_x**2 / 12), rel=0.05)
    assert np.std(fs) == pytest.approx(math.sqrt(sig_f**2 + res_f**2 / 12), rel=0.05)
    assert abs(np.mean(xs) - delta0) < 5 * sig_x / math.sqrt(len(xs)) + res_x / 2
    assert abs(np.mean(fs) - f0) < 5 * sig_f / math.sqrt(len(fs)) + res_f / 2


def test_sensor_noise_is_reproducible_by_seed() -> None:
    """Same seed: identical readings; another seed: different readings."""
    sensors = {"position_noise": 1e-6, "force_noise": 0.01}
    runs = []
    for seed in (5, 5, 6):
        plant = make_plant(sensors={**sensors, "seed": seed})
        runs.append([plant.step(1e-3, (3000.0, 1000.0), 0.1) for _ in range(50)])
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


# --- (g) inputs, commands and faults ------------------------------------------------------


@pytest.mark.parametrize(
    ("dt", "force", "word"),
    [(0.0, 0.0, "dt"), (-1e-3, 0.0, "dt"), (math.nan, 0.0, "dt"), (math.inf, 0.0, "dt"),
     (1e-3, math.nan, "external_force"), (1e-3, math.inf, "external_force")],
)  # fmt: skip
def test_step_rejects_bad_input(dt: float, force: float, word: str) -> None:
    """step() refuses dt <= 0, non-finite dt and a non-finite external force."""
    plant = make_plant()
    with pytest.raises(ConfigError, match=word):
        plant.step(dt, None, force)
    assert plant.t == 0.0 and plant.delta == 0.0  # nothing advanced


def test_commands_reach_both_supplies() -> None:
    """plant.command sets both supplies; clamping is reported per supply."""
    plant = make_plant()
    verdicts = plant.command(2500.0, 12000.0)
    assert verdicts == (Verdict.ACCEPTED, Verdict.CLAMPED)
    assert plant.state.command == (2500.0, 10000.0)
    assert plant.command(math.nan, -5.0) == (Verdict.NON_FINITE, Verdict.NEGATIVE)
    assert plant.state.command == (2500.0, 10000.0)  # last valid targets kept
    plant.step(0.02, (3000.0, 1500.0))
    assert plant.state.voltage == (pytest.approx(3000.0, rel=1e-9),
                                   pytest.approx(1500.0, rel=1e-9))  # fmt: skip


def test_breakdown_of_supply1_is_reported_and_cleared() -> None:
    """breakdown_field 50 MV/m, V1 = 6 kV: supply1 trips near 50 MV/m, V2 carries on."""
    field = 50e6
    plant = make_plant(supply={"breakdown_field": field})
    h = 1.0 / plant.params.physics_rate_hz
    highest = 0.0
    for _ in range(200):  # 40 ms, one physics step per call
        plant.step(h, (6000.0, 3000.0))
        s = plant.state
        if s.faults:
            break
        thickness = plant.films.thickness(P.d + s.delta)
        assert s.voltage[0] / thickness <= field
        highest = max(highest, s.voltage[0] / thickness)
    s = plant.state
    assert len(s.faults) == 1 and "supply1" in s.faults[0]
    assert highest > field - 2.0e6 * h / 76e-6  # tripped within one step of slewing
    for _ in range(100):
        verdicts = plant.command(6000.0, 3000.0)
        plant.step(h)
    assert verdicts == (Verdict.TRIPPED, Verdict.ACCEPTED)
    s = plant.state
    assert s.voltage[0] == 0.0
    assert s.voltage[1] == pytest.approx(3000.0, rel=1e-9)
    assert s.faults and "supply1" in s.faults[0]
    plant.clear_faults()
    assert plant.state.faults == ()
    for _ in range(100):
        plant.step(h, (2000.0, 3000.0))  # 2 kV is ~26 MV/m: safe
    s = plant.state
    assert s.faults == ()
    assert s.voltage == (pytest.approx(2000.0, rel=1e-9), pytest.approx(3000.0, rel=1e-9))
