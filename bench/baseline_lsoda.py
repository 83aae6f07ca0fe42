"""The benchmarks' baseline plant: the same model (MODEL.md §3-4, §8) integrated by
``scipy.integrate.solve_ivp`` (LSODA), restarted at every control period with the commanded
voltages held (zero-order hold). State [delta, delta', gamma1, gamma2, V1, V2]; the supplies
are first-order with the slew limit, as in ``deva_ros.physics.supply`` (watchdog not modelled:
commands arrive every period)."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from deva_ros.control.controller import Controller
from deva_ros.physics.films import FilmModel
from deva_ros.physics.plant import Measurement
from deva_ros.scenarios import ClosedLoopScenario, scenario_inputs


class LsodaPlant:
    """Ideal sensors, no contact wall; ``step`` integrates one period with targets held."""

    def __init__(self, scenario: ClosedLoopScenario, rtol: float = 1e-6, atol: float = 1e-12):
        p = scenario.plant
        self.films, self.mass = FilmModel(p.films), p.mass
        self.decay = 2.0 * math.pi * p.supply.bandwidth_hz
        self.slew, self.v_max = p.supply.slew_rate, p.supply.v_max
        self.f_const = p.environment.external_force
        fin = self.films.f_in(p.initial_delta)
        self.y = [p.initial_delta, 0.0, *self.films.relaxed_gamma(fin), 0.0, 0.0]
        self.t, self.rtol, self.atol = 0.0, rtol, atol

    def rhs(self, _t: float, y: list[float], v1c: float, v2c: float, f: float) -> list[float]:
        """y' for targets v1c, v2c [V] and net force F_int + F_dist = f [N]."""
        films = self.films
        delta, w, g1, g2, v1, v2 = y
        fin = films.f_in(delta)
        accel = (f - films.f_ve(g1, g2, fin) - films.f_em(delta, v1 * v1, v2 * v2)) / self.mass
        (b1, b2), (r1, r2) = films.B, films.v_rates
        s = self.slew
        dv1 = min(max(self.decay * (v1c - v1), -s), s)
        dv2 = min(max(self.decay * (v2c - v2), -s), s)
        return [w, accel, -r1 * g1 + b1 * fin, -r2 * g2 + b2 * fin, dv1, dv2]

    def step(self, dt: float, command: tuple[float, float], f: float) -> None:
        """Integrate dt [s] with the commands [V] held and the net force f [N]."""
        v1c, v2c = (min(max(v, 0.0), self.v_max) for v in command)
        sol = solve_ivp(self.rhs, (self.t, self.t + dt), self.y, method="LSODA",
                        args=(v1c, v2c, f), rtol=self.rtol, atol=self.atol)  # fmt: skip
        if not sol.success:
            raise RuntimeError(f"LSODA failed at t = {self.t:.6f} s: {sol.message}")
        self.y = list(sol.y[:, -1])
        self.t += dt


def run_lsoda_loop(
    scenario: ClosedLoopScenario, rtol: float = 1e-6, atol: float = 1e-12
) -> np.ndarray:
    """The closed loop of ``ClosedLoop`` with the LSODA plant: delta [m] at each t_k."""
    plant = LsodaPlant(scenario, rtol, atol)
    controller = Controller(scenario.controller)
    period = scenario.controller.period
    steps = round(scenario.duration / period)
    out = np.empty(steps)
    for k in range(steps):
        reference, impedance, f_ext, f_dist = scenario_inputs(scenario, k * period)
        out[k] = delta = plant.y[0]
        measurement = Measurement(plant.t, delta, plant.f_const + f_ext)
        command, _ = controller.step(measurement, reference, impedance)
        plant.step(period, command, plant.f_const + f_ext + f_dist)
    return out
