"""The force the plant needs along a recorded motion: the model identification fits.

Along the measured delta(t), with the supplies driven by the recorded commands, Eq 21 gives
the interaction force the load cell must have measured:
F_int = m delta'' + F_ve(delta, gamma) + F_em(delta, V1, V2), gamma from Eq 14 driven by
Fin(delta) (MODEL.md §2-4). The motion is the input and the force the output, whatever drove
the motion (a stage, the films under closed-loop control, a push): the model is then an
explicit, stable function of the record, with no integration of the lightly damped free
output, and a noisy force is never fed back in.

Both sides are smoothed by the same Gaussian (SMOOTHING samples): the acceleration comes from
the smoothed second difference of delta (so encoder noise is not amplified), and the same
filter on the load-cell force keeps the equation exact. The fit compares them every
RESIDUAL_STRIDE samples (where the smoothed noise is nearly uncorrelated), away from the ends
and from missing samples.

The parameters enter cheaply: Eq 6 is linear in C1, C2, C3 (the smoothed Fin of each is
computed once), F_em is proportional to chi, the inertial force to m; only the relaxation
(c1, c2, v1, v2, Eq 4 and 14) is filtered again per evaluation, and only where its rate, gain
or Fin changed (a finite-difference Jacobian column moves one parameter).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError
from deva_ros.identify.recording import Recording
from deva_ros.physics.films import FilmModel
from deva_ros.physics.imposed_motion import relaxation_states
from deva_ros.physics.params import PlantParams
from deva_ros.physics.supply import output_series

SMOOTHING = 10.0  # samples: standard deviation of the Gaussian applied to both sides
RESIDUAL_STRIDE = 40  # samples between the residuals fitted (4 standard deviations)
REACH = 40  # samples: the Gaussian's half width (4 standard deviations)
GAMMA_CACHE = 64  # relaxations kept at the residual samples (~0.8 MB; see ForceModel._gammas_at)


@dataclass(frozen=True)
class Parameter:
    """A parameter identification can fit: its key in PlantParams, unit, bounds relative
    to its scale (the starting value, or the default where that is 0), and what shows it."""

    name: str
    key: str
    unit: str
    low: float  # bounds: low * scale .. high * scale (absolute for c1, c2: see ``bounds``)
    high: float
    shows: str  # the experiment that makes it visible (for the report)


PARAMETERS = {p.name: p for p in (
    Parameter("C1", "films.C1", "Pa", 0.0, 10.0,
              "the force-stretch curve: position steps or slow cycles over the stroke"),
    Parameter("C2", "films.C2", "Pa", -10.0, 10.0,
              "a larger stroke (C2, C3 show only at large stretch); within the films' stroke "
              "the three Yeoh terms stay correlated: fit C1 and C3, or hold one"),
    Parameter("C3", "films.C3", "Pa", -10.0, 10.0,
              "a larger stroke: C3 dominates the force at large stretch (|delta| >= 20 mm)"),
    Parameter("c1", "films.c1", "1", -0.45, 0.45,
              "position steps held for several 1/v (seconds): the force relaxing after them"),
    Parameter("c2", "films.c2", "1", -0.45, 0.45,
              "position steps held for several 1/v (seconds): the force relaxing after them"),
    Parameter("v1", "films.v1", "1/s", 0.05, 20.0,
              "motion as fast as the relaxation (0.1-5 Hz, steps and a chirp); a slow sine "
              "shows only the combined creep c1/v1 + c2/v2"),
    Parameter("v2", "films.v2", "1/s", 0.05, 20.0,
              "motion as fast as the relaxation (0.1-5 Hz, steps and a chirp); a slow sine "
              "shows only the combined creep c1/v1 + c2/v2"),
    Parameter("chi", "films.chi", "1", 0.05, 20.0,
              "voltage steps on each film (F_em = alpha d (u2 - u1) - alpha delta (u1 + u2))"),
    Parameter("m", "mass", "kg", 0.0, 20.0,
              "fast motion (a chirp to 5-10 Hz): m shows only through m delta''"),
)}  # fmt: skip
DEFAULT_NAMES = ("C1", "C3", "c1", "c2", "v1", "v2", "chi", "m")
ORDER = tuple(PARAMETERS)  # C1, C2, C3, c1, c2, v1, v2, chi, m


def value_of(plant: PlantParams, name: str) -> float:
    """The parameter's value in a plant parameter set."""
    return float(plant.mass if name == "m" else getattr(plant.films, name))


def scale_of(plant: PlantParams, name: str) -> float:
    """The size the fit scales a parameter by: its value, or its default where that is 0."""
    value = abs(value_of(plant, name))
    return value if value > 0.0 else abs(value_of(PlantParams(), name))


def bounds(plant: PlantParams, name: str) -> tuple[float, float]:
    """Box bounds of a parameter. c1, c2: absolute, so that c0 = 1 - c1 - c2 stays > 0."""
    p = PARAMETERS[name]
    if name in ("c1", "c2"):
        return p.low, p.high
    s = scale_of(plant, name)
    return p.low * s, p.high * s


def with_values(plant: PlantParams, values: Mapping[str, float]) -> PlantParams:
    """``plant`` with parameters replaced (c0 = 1 - c1 - c2 follows), validated: an invalid
    set (e.g. c0 > 1, a relaxation that stiffens) is a ConfigError naming the key."""
    films = {n: float(v) for n, v in values.items() if n != "m"}
    if "c1" in films or "c2" in films:
        films["c0"] = 1.0 - films.get("c1", plant.films.c1) - films.get("c2", plant.films.c2)
    try:
        new_films = dataclasses.replace(plant.films, **films)
    except ConfigError as err:
        raise ConfigError(f"films.{err}") from err
    return dataclasses.replace(plant, mass=float(values.get("m", plant.mass)), films=new_films)


def _gaussian() -> NDArray[np.float64]:
    """The smoothing kernel: a Gaussian of SMOOTHING samples over +-REACH, summing to 1."""
    k = np.arange(-REACH, REACH + 1) / SMOOTHING
    g = np.exp(-0.5 * k * k)
    return g / g.sum()


KERNEL = _gaussian()


def smooth(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """KERNEL applied to a series (beyond the ends: the end values held)."""
    padded = np.pad(np.asarray(values, dtype=np.float64), REACH, mode="edge")
    return np.convolve(padded, KERNEL, mode="valid")


class ForceModel:
    """F_int along a recording's motion for any set of parameter values, smoothed, at the
    residual samples ``at``; ``measured`` is the smoothed load-cell force there."""

    def __init__(self, recording: Recording, base: PlantParams) -> None:
        rec = self.recording = recording
        self.base = base
        n = len(rec.t)
        if n <= 2 * REACH + RESIDUAL_STRIDE:
            raise ConfigError(f"{n} samples: too few for the smoothing ({2 * REACH} at the ends)")
        # Fin = C1 phi1 + C2 phi2 + C3 phi3 (Eq 6 is linear in the C_i), each smoothed once
        unit = {"C1": (1.0, 0.0, 0.0), "C2": (1.0, 1.0, 0.0), "C3": (1.0, 0.0, 1.0)}
        basis = {}
        for name, (c1, c2, c3) in unit.items():
            films = dataclasses.replace(base.films, C1=c1, C2=c2, C3=c3)
            basis[name] = np.asarray(FilmModel(films).f_in(rec.delta))  # (an array)
        basis["C2"] = basis["C2"] - basis["C1"]
        basis["C3"] = basis["C3"] - basis["C1"]
        self.fin_basis = {name: smooth(b) for name, b in basis.items()}
        # F_em / chi (Eq 20, alpha proportional to chi) with the supplies' outputs
        self.voltages = output_series(base.supply, rec.commands, rec.period)
        per_chi = FilmModel(dataclasses.replace(base.films, chi=1.0))
        u1, u2 = self.voltages[:, 0] ** 2, self.voltages[:, 1] ** 2
        self.f_em_per_chi = smooth(np.asarray(per_chi.f_em(rec.delta, u1, u2)))
        self.acceleration = smooth(second_difference(rec.delta) / rec.period**2)
        self.measured_full = smooth(rec.force)
        self.at = residual_samples(rec.missing)
        self.measured = self.measured_full[self.at]
        self.fin_basis_at = {name: b[self.at] for name, b in self.fin_basis.items()}
        self._gammas: dict[tuple[float, ...], NDArray[np.float64]] = {}

    def force_full(
        self, values: Mapping[str, float], at: NDArray[np.int64] | slice = slice(None)
    ) -> NDArray[np.float64]:
        """The smoothed model force [N] at every sample (or at the samples ``at``: the
        relaxation runs over all of them, the sums only there); ``values`` holds every name
        of PARAMETERS (see :meth:`values`)."""
        v = values
        c = (v["C1"], v["C2"], v["C3"])
        c0 = 1.0 - v["c1"] - v["c2"]
        rates = (v["v1"], v["v2"])
        gains = (-v["v1"] * v["c1"] / c0, -v["v2"] * v["c2"] / c0)  # B (Eq 14-19)
        if at is self.at:  # the fit's evaluations: Fin there, its relaxations remembered
            fin_at = self._fin(c, self.fin_basis_at)
            gammas = self._gammas_at(c, rates, gains)
        else:
            fin = self._fin(c, self.fin_basis)
            fin_at = fin[at]
            gammas = [g[at] for g in relaxation_states(fin, self.recording.period, rates, gains)]
        f_ve = (1.0 + (v["c1"] + v["c2"]) / c0) * fin_at  # D Fin (Eq 15)
        for gamma in gammas:
            f_ve = f_ve + gamma
        return f_ve + v["chi"] * self.f_em_per_chi[at] + v["m"] * self.acceleration[at]

    @staticmethod
    def _fin(
        c: tuple[float, float, float], basis: Mapping[str, NDArray[np.float64]]
    ) -> NDArray[np.float64]:
        """Smoothed Fin [N] of (C1, C2, C3) ``c`` from the smoothed basis (Eq 6)."""
        return c[0] * basis["C1"] + c[1] * basis["C2"] + c[2] * basis["C3"]

    def _gammas_at(
        self, c: tuple[float, float, float], rates: tuple[float, ...], gains: tuple[float, ...]
    ) -> list[NDArray[np.float64]]:
        """gamma_k [N] (Eq 14) at the residual samples for the rates v_k, gains B_k and the
        Fin of (C1, C2, C3) ``c``, remembered for the last GAMMA_CACHE (v_k, B_k, c): a
        finite-difference Jacobian moves one parameter at a time, and most of its columns
        leave one relaxation (chi, m: both) as it was. The same numbers, bit for bit."""
        missing = [(r, b) for r, b in zip(rates, gains, strict=True)
                   if (r, b, *c) not in self._gammas]  # fmt: skip
        if missing:
            if len(self._gammas) + len(missing) > GAMMA_CACHE:
                self._gammas.clear()
                missing = list(zip(rates, gains, strict=True))
            fin = self._fin(c, self.fin_basis)
            new = relaxation_states(fin, self.recording.period, *zip(*missing, strict=True))
            for (r, b), gamma in zip(missing, new, strict=True):
                self._gammas[r, b, *c] = gamma[self.at]
        return [self._gammas[r, b, *c] for r, b in zip(rates, gains, strict=True)]

    def force(self, values: Mapping[str, float]) -> NDArray[np.float64]:
        """The smoothed model force [N] at the residual samples."""
        return self.force_full(values, self.at)

    def values(self, fitted: Mapping[str, float] | None = None) -> dict[str, float]:
        """Every parameter's value: the base plant's, with ``fitted`` replacing some."""
        out = {name: value_of(self.base, name) for name in ORDER}
        return out | dict(fitted or {})

    @property
    def noise_gain(self) -> float:
        """RMS of the smoothing applied to unit white noise: a load cell's white noise of
        standard deviation s shows in the residuals as s * noise_gain."""
        return float(np.sqrt(np.sum(KERNEL**2)))


def second_difference(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(x[k+1] - 2 x[k] + x[k-1]) at every sample (the ends repeat their neighbours')."""
    out = np.empty_like(x)
    out[1:-1] = x[2:] - 2.0 * x[1:-1] + x[:-2]
    out[0], out[-1] = out[1], out[-2]
    return out


def residual_samples(missing: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Every RESIDUAL_STRIDE-th sample, REACH samples away from the ends and from missing
    samples (where the smoothing would mix in interpolated values)."""
    n = len(missing)
    near = np.convolve(missing.astype(float), np.ones(2 * REACH + 1), mode="same") > 0.0
    candidates = np.arange(REACH, n - REACH, RESIDUAL_STRIDE)
    return candidates[~near[candidates]]
