"""Scenarios: YAML files in ``config/scenarios/`` that say what to simulate.

Each file has a ``kind`` that selects its parameter set; every other key is a parameter of that
kind (dotted ``--set`` overrides reach any of them, e.g. ``plant.films.C1``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from deva_ros.config_files import with_overrides
from deva_ros.control.controller import Impedance, Reference
from deva_ros.control.params import ControllerParams
from deva_ros.errors import ConfigError
from deva_ros.params import Validated, from_mapping, non_negative, param, positive, read_yaml
from deva_ros.physics.jit import direct, kernel
from deva_ros.physics.params import PlantParams

PACKAGE = "deva_ros"


def config_dir() -> Path:
    """The package's config folder: the source tree's, else the installed share/deva_ros one."""
    source = Path(__file__).resolve().parent.parent / "config"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE)) / "config"
    except (ImportError, LookupError) as err:
        raise ConfigError(
            "cannot find the deva_ros config folder (package not installed?)"
        ) from err


def scenario_names() -> list[str]:
    """Names of the scenarios shipped in config/scenarios/."""
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def scenario_path(name_or_path: str) -> Path:
    """Resolve a scenario name (``fig5``) or a path to a scenario YAML file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"{path}: no such scenario file")
        return path
    shipped = config_dir() / "scenarios" / f"{name_or_path}.yaml"
    if not shipped.is_file():
        names = ", ".join(scenario_names()) or "none"
        raise ConfigError(f"unknown scenario {name_or_path!r} (shipped: {names})")
    return shipped


@dataclass(frozen=True)
class ForcePositionScenario(Validated):
    """Open-loop force-position cycles with the motion imposed (paper Fig 5, MODEL.md §7).

    For every frequency and every voltage set (v1[i], v2[i]) the output follows
    delta = amplitude sin(2 pi f t) from relaxed films, with m = 0 and F_int the load-cell force.
    """

    kind: str = param("force_position", "", "scenario kind", choices=("force_position",))
    description: str = param("", "", "what the scenario shows")
    amplitude: float = positive(0.04, "m", "amplitude A of the imposed sine")
    # positive()'s, spelled out (its default is annotated float)
    frequencies_hz: tuple[float, ...] = param(
        (0.001, 0.5), "Hz", "cycle frequencies", low=0.0, low_open=True
    )
    v1: tuple[float, ...] = param((0.0, 6700.0, 0.0), "V", "V1 of each voltage set", low=0.0)
    v2: tuple[float, ...] = param((0.0, 0.0, 6700.0), "V", "V2 of each voltage set", low=0.0)
    cycles: int = param(5, "", "full cycles per curve", low=1)
    samples_per_cycle: int = param(2000, "", "samples per cycle", low=16)
    plant: PlantParams = field(default_factory=PlantParams)

    def check(self) -> None:
        if not self.frequencies_hz or not self.v1:
            raise ConfigError("frequencies_hz, v1, v2: need at least one entry each")
        if len(self.v1) != len(self.v2):
            raise ConfigError("v2: must have as many entries as v1 (one pair per voltage set)")

    @property
    def voltage_sets(self) -> list[tuple[float, float]]:
        """The (V1, V2) pairs [V]."""
        return list(zip(self.v1, self.v2, strict=True))


@dataclass(frozen=True)
class Profile(Validated):
    """A signal of time: offset + steps (abrupt or min-jerk ramps) + sine.

    value(t) = offset + sum_i (step_values[i] - step_values[i-1]) s((t - step_times[i]) / ramp)
               + sine_amplitude sin(2 pi sine_frequency_hz t + sine_phase),
    with step_values[-1] = 0 and s the min-jerk blend 10 x^3 - 15 x^4 + 6 x^5 (a unit step when
    ramp_time = 0). Units are those of the quantity the profile drives.
    """

    offset: float = param(0.0, "", "constant part")
    step_times: tuple[float, ...] = param((), "s", "times of the steps, increasing", low=0.0)
    step_values: tuple[float, ...] = param((), "", "value of the step part from each time on")
    ramp_time: float = non_negative(0.0, "s", "min-jerk ramp duration of each step (0 = abrupt)")
    sine_amplitude: float = param(0.0, "", "sine amplitude")
    sine_frequency_hz: float = non_negative(0.0, "Hz", "sine frequency")
    sine_phase: float = param(0.0, "rad", "sine phase at t = 0")

    def check(self) -> None:
        if len(self.step_times) != len(self.step_values):
            raise ConfigError("step_values: must have one value per entry of step_times")
        if any(b <= a for a, b in zip(self.step_times, self.step_times[1:], strict=False)):
            raise ConfigError("step_times: must be strictly increasing")
        gaps = [b - a for a, b in zip(self.step_times, self.step_times[1:], strict=False)]
        if self.ramp_time > 0.0 and gaps and self.ramp_time > min(gaps):
            raise ConfigError("ramp_time: must not exceed the shortest gap between steps")

    @functools.cached_property
    def packed(self) -> NDArray[np.float64]:
        """The profile as :func:`profile_sample` reads it: PROFILE_HEAD, the step times, the
        step values."""
        head = (
            self.offset,
            self.ramp_time,
            self.sine_amplitude,
            2.0 * math.pi * self.sine_frequency_hz,
            self.sine_phase,
            len(self.step_times),
        )
        return np.array([*head, *self.step_times, *self.step_values], dtype=float)

    def sample(self, t: float) -> tuple[float, float, float]:
        """(value, first derivative, second derivative) at time t [s]; steps with
        ramp_time = 0 contribute no derivative."""
        return profile_sample(self.packed, t)

    def sample_array(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`sample` at every time of ``t`` [s]: shape (3, len(t)) for (value, first,
        second derivative)."""
        return profile_samples(self.packed, np.asarray(t, dtype=float))


PROFILE_HEAD = ("offset", "ramp_time", "sine_amplitude", "omega", "sine_phase", "steps")


@kernel
def profile_sample(p: NDArray[np.float64], t: float) -> tuple[float, float, float]:
    """A packed :class:`Profile` (``Profile.packed``) at t [s]: value, first and second
    derivative."""
    offset, ramp, amplitude, omega, phase = p[0], p[1], p[2], p[3], p[4]
    n, first_step = int(p[5]), len(PROFILE_HEAD)
    value, first, second = offset, 0.0, 0.0
    previous = 0.0
    for i in range(n):
        t_i, v_i = p[first_step + i], p[first_step + n + i]
        if t < t_i:
            break
        jump, previous = v_i - previous, v_i
        x = (t - t_i) / ramp if ramp > 0.0 else 1.0
        if x >= 1.0:
            value += jump
            continue
        value += jump * x**3 * (10.0 - 15.0 * x + 6.0 * x * x)  # min-jerk blend
        first += jump * 30.0 * x * x * (1.0 - x) ** 2 / ramp
        second += jump * 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / ramp**2
    if amplitude != 0.0:
        wt = omega * t + phase
        value += amplitude * math.sin(wt)
        first += amplitude * omega * math.cos(wt)
        second -= amplitude * omega * omega * math.sin(wt)
    return value, first, second


@kernel
def profile_samples(p: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`profile_sample` at every time of t [s]: shape (3, len(t))."""
    out = np.empty((3, t.shape[0]))
    for k in range(t.shape[0]):
        out[0, k], out[1, k], out[2, k] = profile_sample(p, t[k])
    return out


class Inputs(NamedTuple):
    """A closed-loop scenario's profiles at one time."""

    delta_d: float  # m
    delta_d_dot: float  # m/s
    delta_d_ddot: float  # m/s^2
    S_d: float  # N/m
    b: float  # N s/m
    external_force: float  # N, part of F_int
    disturbance: float  # N, unmeasured


PROFILES = ("delta_d", "S_d", "b", "external_force", "disturbance")  # rows of profile_table


@kernel
def inputs_at(profiles: NDArray[np.float64], t: float) -> Inputs:
    """The :class:`Inputs` at t [s] of a profile table (``ClosedLoopScenario.profile_table``)."""
    reference = profile_sample(profiles[0], t)
    return Inputs(reference[0], reference[1], reference[2], profile_sample(profiles[1], t)[0],
                  profile_sample(profiles[2], t)[0], profile_sample(profiles[3], t)[0],
                  profile_sample(profiles[4], t)[0])  # fmt: skip


def pack_profiles(profiles: list[Profile], width: int) -> NDArray[np.float64]:
    """Packed profiles as the rows of one table, zero-padded to ``width`` columns."""
    table = np.zeros((len(profiles), width))
    for row, profile in zip(table, profiles, strict=True):
        row[: len(profile.packed)] = profile.packed
    return table


@dataclass(frozen=True)
class ClosedLoopScenario(Validated):
    """Plant and controller in closed loop, driven by reference, impedance and force profiles
    (paper Figs 6-10). ``controller`` holds the controller's model: make it differ from
    ``plant`` to study model mismatch."""

    kind: str = param("closed_loop", "", "scenario kind", choices=("closed_loop",))
    description: str = param("", "", "what the scenario shows")
    duration: float = positive(10.0, "s", "simulated time")
    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    delta_d: Profile = field(default_factory=Profile)  # m, reference position
    S_d: Profile = field(default_factory=lambda: Profile(offset=50.0))  # N/m
    b: Profile = field(default_factory=lambda: Profile(offset=10.0))  # N s/m
    external_force: Profile = field(default_factory=Profile)  # N, part of F_int (measured)
    disturbance: Profile = field(default_factory=Profile)  # N, unmeasured force on the output

    @property
    def profiles(self) -> list[Profile]:
        """The profiles in the order of PROFILES."""
        return [getattr(self, name) for name in PROFILES]

    @functools.cached_property
    def profile_table(self) -> NDArray[np.float64]:
        """The packed profiles (rows: PROFILES), as :func:`inputs_at` reads them."""
        return pack_profiles(self.profiles, max(len(p.packed) for p in self.profiles))


_inputs_at = direct(inputs_at)  # the per-period call of the class path and the reference node


def scenario_inputs(
    scenario: ClosedLoopScenario, t: float
) -> tuple[Reference, Impedance, float, float]:
    """Reference, impedance, external force [N] and disturbance [N] of a scenario at t [s]."""
    i = _inputs_at(scenario.profile_table, float(t))
    return (Reference(i.delta_d, i.delta_d_dot, i.delta_d_ddot), Impedance(i.S_d, i.b),
            i.external_force, i.disturbance)  # fmt: skip


@dataclass(frozen=True)
class Chirp(Validated):
    """A logarithmic sine sweep from f_start to f_end over [start, end], faded in and out:
    value(t) = amplitude sin^2(pi tau / D) sin(2 pi f_start (e^(k tau) - 1) / k) on the
    interval (tau = t - start, D = end - start, k = ln(f_end / f_start) / D), 0 elsewhere.
    Units are those of the quantity it drives."""

    amplitude: float = param(0.0, "", "peak amplitude (0: no sweep)")
    f_start: float = positive(0.1, "Hz", "frequency at the start")
    f_end: float = positive(10.0, "Hz", "frequency at the end")
    start: float = non_negative(0.0, "s", "start of the sweep")
    end: float = non_negative(0.0, "s", "end of the sweep")

    def check(self) -> None:
        if self.amplitude and self.end <= self.start:
            raise ConfigError("end: must be later than start")

    def sample_array(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """(value, first, second derivative) at every time of ``t`` [s]: shape (3, len(t))."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((3, len(t)))
        on = (t > self.start) & (t < self.end)
        if not self.amplitude or not on.any():
            return out
        span = self.end - self.start
        tau = t[on] - self.start
        k = math.log(self.f_end / self.f_start) / span
        w0 = 2.0 * math.pi * self.f_start
        phase = w0 * np.expm1(k * tau) / k if k else w0 * tau
        w = w0 * np.exp(k * tau)  # phase', and phase'' = k w
        a = math.pi / span  # window sin^2(a tau) and its derivatives
        win, win1, win2 = (
            np.sin(a * tau) ** 2,
            a * np.sin(2 * a * tau),
            2 * a * a * np.cos(2 * a * tau),
        )
        s, c = np.sin(phase), np.cos(phase)
        amp = self.amplitude
        out[0, on] = amp * win * s
        out[1, on] = amp * (win1 * s + win * w * c)
        out[2, on] = amp * (win2 * s + 2.0 * win1 * w * c + win * (k * w * c - w * w * s))
        return out


@dataclass(frozen=True)
class ImposedMotionScenario(Validated):
    """Open loop with the motion imposed and the supplies commanded (an identification
    experiment, MODEL.md §7-8): a stage drives the output along ``delta`` + ``chirp`` while
    the supplies follow the commands ``V1``, ``V2``; the load cell measures the force that
    takes, F_int = m delta'' + F_ve + F_em (Eq 21). Measurements and commands at
    ``sample_rate_hz``; the films start relaxed; the plant's environment plays no part."""

    kind: str = param("imposed_motion", "", "scenario kind", choices=("imposed_motion",))
    description: str = param("", "", "what the scenario shows")
    duration: float = positive(60.0, "s", "simulated time")
    sample_rate_hz: float = param(
        1000.0, "Hz", "rate of the measurements and voltage commands", low=1.0, high=20000.0
    )
    plant: PlantParams = field(default_factory=PlantParams)
    delta: Profile = field(default_factory=Profile)  # m, imposed position (steps need ramps)
    chirp: Chirp = field(default_factory=Chirp)  # m, added to delta
    V1: Profile = field(default_factory=Profile)  # V, command of supply 1
    V2: Profile = field(default_factory=Profile)  # V, command of supply 2

    def check(self) -> None:
        if self.delta.step_times and self.delta.ramp_time == 0.0:
            raise ConfigError("delta.ramp_time: an imposed motion needs ramps (> 0) between steps")


Scenario = ForcePositionScenario | ClosedLoopScenario | ImposedMotionScenario
KINDS: dict[str, type[Any]] = {
    "force_position": ForcePositionScenario,
    "closed_loop": ClosedLoopScenario,
    "imposed_motion": ImposedMotionScenario,
}


def scenario_from_mapping(data: Mapping[str, Any], source: str = "scenario") -> Scenario:
    """Build the scenario of the mapping's ``kind``; errors name the source and key."""
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{source}: kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    try:
        scenario: Scenario = from_mapping(KINDS[kind], data)
        return scenario
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err


def load_scenario(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario by name or path and apply dotted-key overrides (validated)."""
    path = scenario_path(name_or_path)
    scenario = scenario_from_mapping(read_yaml(path), str(path))
    if overrides:
        try:
            scenario = with_overrides(scenario, overrides)
        except ConfigError as err:
            raise ConfigError(f"--set {err}") from err
    return scenario
