"""Batch mode: N closed loops (plant + controller) at once, on every core.

The members share the timing of one scenario (duration and control rate) and may differ in
every plant and controller parameter and in their profiles' parameters: a parameter sweep, or
a Monte-Carlo study over model uncertainty::

    members = perturbed(load_scenario("fig10"), n=1000, spread=0.1, seed=1)
    result = run_batch(members, record_every=10)
    result.delta  # (periods / 10, 1000) m, the true output of each member at t_k

Each member runs the fused loop's period (``sim.loop.period``) from the same constants, so
member i equals ``run_closed_loop(members[i])`` (``test/sim/test_batch.py``), for every
admissibility mode, observer and DOB variant, with the contact wall, noisy sensors (each
member's own seeded stream) and faults. The members are spread over the cores by numba's
``prange`` (its threading layer: tbb, omp or workqueue, whichever is installed;
``NUMBA_NUM_THREADS`` caps the threads).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from deva_ros.control.controller import controller_kernel
from deva_ros.control.kernels import Control, ControllerConstants, Dob, Law
from deva_ros.errors import ConfigError, SimulationError
from deva_ros.physics.jit import kernel, parallel_kernel, prange, shared, to_fixed_tuple
from deva_ros.physics.kernels import Env, Film, Sensor, Supply
from deva_ros.physics.plant import FORCE_LIMIT
from deva_ros.scenarios import ClosedLoopScenario, pack_profiles
from deva_ros.sim import loop
from deva_ros.sim.closed_loop import measurement_noise, plant_constants

Arr = NDArray[np.float64]
T = TypeVar("T")
R = TypeVar("R")
RECORDED = ("delta", "velocity", "V1", "V2", "S_c", "F_dist_hat", "infeasible")
NOISE_BUDGET = 1 << 23  # draws held at once (64 MiB): members run in chunks below it
N_FILM, N_ENV, N_SUPPLY, N_SENSOR = (len(t._fields) for t in (Film, Env, Supply, Sensor))
N_LAW, N_CONTROL, N_DOB = (len(t._fields) for t in (Law, Control, Dob))
# where each part starts in a row of flat(PlantConstants), flat(ControllerConstants)
AT_ENV = N_FILM
AT_SUPPLY = AT_ENV + N_ENV
AT_SENSOR = AT_SUPPLY + N_SUPPLY
AT_MASS = AT_SENSOR + N_SENSOR
AT_LAW = N_FILM
AT_CONTROL = AT_LAW + N_LAW
AT_DOB = AT_CONTROL + N_CONTROL


@dataclass(frozen=True)
class BatchResult:
    """Recorded every ``record_every`` periods, at t_k before the step (SI units).

    ``t`` has shape (n,); the others (n, N), one column per member."""

    t: Arr
    delta: Arr  # m, true output
    velocity: Arr  # m/s
    V1: Arr  # V, commands
    V2: Arr
    S_c: Arr  # N/m, alpha (u1 + u2)
    F_dist_hat: Arr  # N
    infeasible: NDArray[np.bool_]


def flat(constants: tuple[object, ...]) -> list[float]:
    """The floats of a named tuple of constants and flat named tuples, in order."""
    out: list[float] = []
    for v in constants:
        if isinstance(v, tuple):
            out.extend(v)
        else:
            out.append(v)  # type: ignore[arg-type]  # the fields that are not tuples are floats
    return out


@kernel
def plant_of(r: Arr) -> loop.PlantConstants:
    """A member's row of ``flat(PlantConstants)`` back as the named tuple."""
    return loop.PlantConstants(
        Film(*to_fixed_tuple(r[:AT_ENV], N_FILM)),
        Env(*to_fixed_tuple(r[AT_ENV:AT_SUPPLY], N_ENV)),
        Supply(*to_fixed_tuple(r[AT_SUPPLY:AT_SENSOR], N_SUPPLY)),
        Sensor(*to_fixed_tuple(r[AT_SENSOR:AT_MASS], N_SENSOR)),
        r[AT_MASS], r[AT_MASS + 1], r[AT_MASS + 2],
    )  # fmt: skip


@kernel
def controller_of(r: Arr) -> ControllerConstants:
    """A member's row of ``flat(ControllerConstants)`` back as the named tuple."""
    return ControllerConstants(
        Film(*to_fixed_tuple(r[:AT_LAW], N_FILM)),
        Law(*to_fixed_tuple(r[AT_LAW:AT_CONTROL], N_LAW)),
        Control(*to_fixed_tuple(r[AT_CONTROL:AT_DOB], N_CONTROL)),
        Dob(*to_fixed_tuple(r[AT_DOB:], N_DOB)),
    )  # fmt: skip


@parallel_kernel
def run_members(
    steps: int, every: int, plants: Arr, controllers: Arr, starts: Arr, gains: Arr,
    profiles: Arr, noise: Arr, out: Arr, stops: NDArray[np.int64],
) -> None:  # fmt: skip
    """Member i (row i of the constants, its gains (GAIN_INTERVALS, 5), its profile table
    and its draws) runs ``steps`` periods from rest; every ``every``-th writes RECORDED into
    out[:, k // every, i]. stops[i] = (Stop, period) where one stopped."""
    for i in prange(plants.shape[0]):
        pc, cc = plant_of(plants[i]), controller_of(controllers[i])
        st = loop.initial_state(starts[i, 0], starts[i, 1], starts[i, 2], pc)
        for k in range(steps):
            st, _inp, _row, rep, tr, _fault, stop = loop.period(st, k, profiles[i], noise[i],
                                                                pc, cc, gains[i])  # fmt: skip
            if stop == loop.Stop.FORCE.value:
                stops[i, 0], stops[i, 1] = stop, k
                break
            if k % every == 0:
                j = k // every
                out[0, j, i], out[1, j, i], out[2, j, i] = tr.delta, tr.delta_dot, rep.V1
                out[3, j, i], out[4, j, i], out[5, j, i] = rep.V2, rep.S_c, rep.F_dist_hat
                out[6, j, i] = rep.infeasible
            if stop != loop.Stop.NONE.value:
                stops[i, 0], stops[i, 1] = stop, k
                break


def _check_members(members: Sequence[ClosedLoopScenario]) -> float:
    """The common control period [s]; ConfigError where the members differ in timing."""
    if not members:
        raise ConfigError("batch: at least one member")
    for name, value in (
        ("duration", lambda m: m.duration),
        ("controller.control_rate_hz", lambda m: m.controller.control_rate_hz),
    ):
        if len({value(m) for m in members}) > 1:
            raise ConfigError(f"batch: all members need the same {name} (one time axis)")
    return members[0].controller.period


def _per_distinct(objects: Sequence[T], build: Callable[[T], R]) -> list[R]:
    """build(o) for each object, computed once per distinct object (by identity: members
    made by ``perturbed`` or ``dataclasses.replace`` share what they do not change)."""
    done: dict[int, R] = {}
    for o in objects:
        if id(o) not in done:
            done[id(o)] = build(o)
    return [done[id(o)] for o in objects]


def _profile_tables(members: Sequence[ClosedLoopScenario]) -> Arr:
    """The members' profile tables, shape (N, 5, width)."""
    keys = [tuple(map(id, m.profiles)) for m in members]
    distinct = {k: m.profiles for k, m in zip(keys, members, strict=True)}
    width = max(len(p.packed) for profiles in distinct.values() for p in profiles)
    tables = {k: pack_profiles(profiles, width) for k, profiles in distinct.items()}
    return np.stack([tables[k] for k in keys])


def run_batch(members: Sequence[ClosedLoopScenario], *, record_every: int = 1) -> BatchResult:
    """Run N closed loops together (see the module docstring); record every
    ``record_every``-th period (memory: 8 bytes x 7 x N per recorded period). Raises as the
    class path would where a member's plant refuses a force or does not converge."""
    period = _check_members(members)
    if record_every < 1:
        raise ConfigError(f"batch: record_every must be >= 1, got {record_every}")
    steps = round(members[0].duration / period)
    n = len(members)
    plants = np.array([flat(plant_constants(m.plant, period)) for m in members])
    controller = [m.controller for m in members]
    controllers = np.array(_per_distinct(controller, lambda p: flat(controller_kernel(p)[0])))
    gains = np.stack(_per_distinct(controller, lambda p: controller_kernel(p)[1]))
    starts = np.array([(m.plant.initial_delta, m.controller.S_d, m.controller.b)
                       for m in members])  # fmt: skip
    profiles = _profile_tables(members)
    stops = np.zeros((n, 2), dtype=np.int64)
    noisy = any(m.plant.sensors.position_noise or m.plant.sensors.force_noise for m in members)
    chunk = max(1, min(n, NOISE_BUDGET // (2 * steps))) if noisy else n
    parts = []
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        noise = np.zeros((hi - lo, steps if noisy else 0, 2))
        for i in range(lo, hi):
            draws = measurement_noise(members[i].plant.sensors, steps)
            noise[i - lo, : len(draws)] = draws
        parts.append(np.zeros((len(RECORDED), math.ceil(steps / record_every), hi - lo)))
        with shared(hi - lo):
            run_members(steps, record_every, plants[lo:hi], controllers[lo:hi], starts[lo:hi],
                        gains[lo:hi], profiles[lo:hi], noise, parts[-1], stops[lo:hi])  # fmt: skip
    out = np.concatenate(parts, axis=2) if len(parts) > 1 else parts[0]
    # the class path's errors (Plant.set_inputs, .step)
    for i in np.flatnonzero(stops[:, 0]).tolist():
        t = stops[i, 1] * period
        if stops[i, 0] == loop.Stop.FORCE:
            raise ConfigError(f"batch member {i}: external_force or disturbance must be finite "
                              f"and within +-{FORCE_LIMIT:g} N, at t = {t:.6f} s")  # fmt: skip
        raise SimulationError(f"batch member {i}: implicit stage did not converge in the "
                              f"period from t = {t:.6f} s")  # fmt: skip
    t = np.arange(0, steps, record_every, dtype=np.float64) * period
    return BatchResult(t, out[0], out[1], out[2], out[3], out[4], out[5], out[6] != 0.0)


def perturbed(
    scenario: ClosedLoopScenario, *, n: int, spread: float, seed: int = 0
) -> list[ClosedLoopScenario]:
    """n copies of ``scenario`` whose *plant* films differ from the controller's model:
    C1, c1 (c2 = 1 - c0 - c1 follows), v1, v2 and chi (so alpha) scaled by independent
    uniform factors in [1 - spread, 1 + spread] (Monte-Carlo over model uncertainty); each
    member's sensors get a seed of their own (its noise, when the sensors are noisy)."""
    rng = np.random.default_rng(seed)
    out = []
    base = scenario.plant.films
    for _ in range(n):
        f = 1.0 + spread * rng.uniform(-1.0, 1.0, 5)
        c1 = base.c1 * f[1]
        films = dataclasses.replace(
            base, C1=base.C1 * f[0], c1=c1, c2=1.0 - base.c0 - c1, v1=base.v1 * f[2],
            v2=base.v2 * f[3], chi=base.chi * f[4],
        )  # fmt: skip
        sensors = dataclasses.replace(scenario.plant.sensors, seed=int(rng.integers(2**31)))
        plant = dataclasses.replace(scenario.plant, films=films, sensors=sensors)
        out.append(dataclasses.replace(scenario, plant=plant))
    return out
