"""Least-squares fit of the chosen parameters to a recording, and what it cannot tell.

scipy.optimize.least_squares (trust region reflective) fits the smoothed load-cell force
(``model.ForceModel``) in parameters scaled by their starting values, inside box bounds
(``model.bounds``). The problem is linear in C1-C3, chi and m and nearly so in c1, c2; the
relaxation rates are not: when v1 or v2 is fitted the fit starts from the base values and
from rates 3 times slower and faster, and keeps the best. The two relaxation terms are
interchangeable ((c1, v1) with (c2, v2)); the estimate is reported with v1 > v2, the paper's
order. Standard errors come from the Jacobian at the solution (central differences) and the
residual variance; a parameter whose standard error exceeds its value, or a pair whose
estimates correlate beyond 0.99, is reported as not identifiable from the experiment.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from deva_ros.errors import ConfigError
from deva_ros.identify.model import (
    DEFAULT_NAMES,
    PARAMETERS,
    RESIDUAL_STRIDE,
    SMOOTHING,
    ForceModel,
    bounds,
    scale_of,
    value_of,
)
from deva_ros.identify.recording import Recording
from deva_ros.identify.result import DataUsed, Estimate, Finding, IdentifyResult, Start
from deva_ros.physics.params import PlantParams

CORRELATION_LIMIT = 0.99  # |correlation| beyond this: the pair is not told apart
RATE_FACTORS = (1.0 / 3.0, 3.0)  # extra starts of the relaxation rates, times the base
TOLERANCE = 1e-12  # least_squares' ftol, xtol, gtol
MAX_EVALUATIONS = 400  # per start
SINGULAR = 1e-10  # singular values of J below this times the largest: no information


def parse_names(text: str | None) -> tuple[str, ...]:
    """The parameters of ``--params`` (comma-separated) in the canonical order."""
    if text is None:
        return DEFAULT_NAMES
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise ConfigError(f"--params: {', '.join(unknown) or 'none given'}: choose from "
                          + ",".join(PARAMETERS))  # fmt: skip
    return tuple(n for n in PARAMETERS if n in names)


class Problem:
    """The residual function of a fit in scaled parameters x = value / scale."""

    def __init__(self, model: ForceModel, names: Sequence[str]) -> None:
        self.model, self.names = model, tuple(names)
        base = model.base
        self.scale = np.array([scale_of(base, n) for n in self.names])
        box = np.array([bounds(base, n) for n in self.names])
        self.lower, self.upper = box[:, 0] / self.scale, box[:, 1] / self.scale
        self.x0 = np.array([value_of(base, n) for n in self.names]) / self.scale

    def values(self, x: NDArray[np.float64]) -> dict[str, float]:
        return self.model.values(dict(zip(self.names, (x * self.scale).tolist(), strict=True)))

    def residuals(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Model minus measured smoothed force [N] at the residual samples."""
        return self.model.force(self.values(x)) - self.model.measured

    def jacobian(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """d residuals / d x by central differences (steps of 1e-6 relative)."""
        columns = []
        for i in range(len(x)):
            step = 1e-6 * max(abs(x[i]), 1e-3)
            up, down = x.copy(), x.copy()
            up[i] += step
            down[i] -= step
            columns.append((self.residuals(up) - self.residuals(down)) / (2.0 * step))
        return np.column_stack(columns)

    def starts(self) -> list[NDArray[np.float64]]:
        """The base values, then the fitted rates RATE_FACTORS times slower and faster (each
        combination of the two rates)."""
        rates = [i for i, n in enumerate(self.names) if n in ("v1", "v2")]
        out = [self.x0]
        for factors in itertools.product(RATE_FACTORS, repeat=len(rates)) if rates else ():
            x = self.x0.copy()
            for i, f in zip(rates, factors, strict=True):
                x[i] = min(max(x[i] * f, self.lower[i]), self.upper[i])
            out.append(x)
        return out


def fit(model: ForceModel, names: Sequence[str]) -> IdentifyResult:
    """Fit ``names`` to the model's recording, starting from (and holding the rest at) the
    values of its base plant."""
    from scipy.optimize import least_squares

    problem = Problem(model, names)
    if len(model.at) <= len(problem.names):
        raise ConfigError(f"{len(model.at)} force samples to fit: too few for "
                          f"{len(problem.names)} parameters")  # fmt: skip
    starts, best = [], None
    for x0 in problem.starts():
        found = least_squares(
            problem.residuals, x0, bounds=(problem.lower, problem.upper), method="trf",
            ftol=TOLERANCE, xtol=TOLERANCE, gtol=TOLERANCE, max_nfev=MAX_EVALUATIONS,
        )  # fmt: skip
        starts.append(Start(_named(problem, x0), float(found.cost), int(found.nfev),
                            int(found.status)))  # fmt: skip
        if best is None or found.cost < best.cost:
            best = found
    assert best is not None
    x = _canonical(problem, best.x)
    return _result(problem, x, best, starts)


def _named(problem: Problem, x: NDArray[np.float64]) -> dict[str, float]:
    return dict(zip(problem.names, (x * problem.scale).tolist(), strict=True))


def _canonical(problem: Problem, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """The same model with v1 > v2: (c1, v1) and (c2, v2) swapped where they were fitted
    the other way round (only when all four are fitted: else the swap changes the model)."""
    names = problem.names
    if not all(n in names for n in ("c1", "c2", "v1", "v2")):
        return x
    value = x * problem.scale
    i = {n: names.index(n) for n in ("c1", "c2", "v1", "v2")}
    if value[i["v1"]] >= value[i["v2"]]:
        return x
    swapped = value.copy()
    swapped[i["c1"]], swapped[i["c2"]] = value[i["c2"]], value[i["c1"]]
    swapped[i["v1"]], swapped[i["v2"]] = value[i["v2"]], value[i["v1"]]
    return swapped / problem.scale


def _result(
    problem: Problem, x: NDArray[np.float64], best: object, starts: list[Start]
) -> IdentifyResult:
    model, names = problem.model, problem.names
    residuals = problem.residuals(x)
    n, p = len(residuals), len(names)
    variance = float(residuals @ residuals) / max(n - p, 1)
    cov = _covariance(problem.jacobian(x), variance) * np.outer(problem.scale, problem.scale)
    se = np.sqrt(np.abs(np.diag(cov)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    value = x * problem.scale
    estimates = tuple(
        Estimate(name, PARAMETERS[name].key, PARAMETERS[name].unit, value_of(model.base, name),
                 float(value[i]), float(se[i]), *bounds(model.base, name))
        for i, name in enumerate(names)
    )  # fmt: skip
    rms = math.sqrt(float(residuals @ residuals) / n)
    rec = model.recording
    data = DataUsed(
        bag=str(rec.bag), namespace=rec.namespace, topics=rec.messages, samples=len(rec.t),
        period=rec.period, duration=rec.duration, missing_samples=int(rec.missing.sum()),
        residuals=n, smoothing_samples=SMOOTHING, residual_stride=RESIDUAL_STRIDE,
        command_timing=rec.command_timing,
    )  # fmt: skip
    status = int(getattr(best, "status", 0))
    return IdentifyResult(
        success=status > 0,
        message=str(getattr(best, "message", "")),
        estimates=estimates,
        correlation=tuple(tuple(float(c) for c in row) for row in corr),
        residual_rms=rms,
        force_noise=rms / model.noise_gain,
        not_identifiable=findings(estimates, corr),
        starts=tuple(starts),
        data=data,
    )


def _covariance(jac: NDArray[np.float64], variance: float) -> NDArray[np.float64]:
    """variance (J^T J)^-1 by the SVD of J; directions the data do not reach (singular
    values below SINGULAR times the largest) give the parameters in them infinite variance."""
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    keep = s > SINGULAR * s[0] if len(s) and s[0] > 0 else np.zeros(len(s), dtype=bool)
    v = vt.T
    cov = (v[:, keep] / s[keep] ** 2) @ v[:, keep].T * variance
    blind = np.any(np.abs(v[:, ~keep]) > 1e-6, axis=1)
    cov[blind, :] = np.nan
    cov[:, blind] = np.nan
    cov[blind, blind] = np.inf
    return cov


def findings(estimates: Sequence[Estimate], corr: NDArray[np.float64]) -> tuple[Finding, ...]:
    """Parameters with a standard error above their value; pairs correlated beyond
    CORRELATION_LIMIT; each with what would show it."""
    out = []
    for e in estimates:
        if not e.standard_error <= abs(e.value):  # (inf and NaN too)
            se = "inf" if not math.isfinite(e.standard_error) else f"{e.standard_error:.3g}"
            out.append(Finding((e.name,), f"standard error {se} {e.unit} exceeds the value "
                               f"{e.value:.4g} {e.unit}", PARAMETERS[e.name].shows))  # fmt: skip
    for i, j in itertools.combinations(range(len(estimates)), 2):
        c = corr[i, j]
        if math.isfinite(c) and abs(c) > CORRELATION_LIMIT:
            a, b = estimates[i].name, estimates[j].name
            shows = dict.fromkeys((PARAMETERS[a].shows, PARAMETERS[b].shows))
            out.append(Finding((a, b), f"correlation {c:+.4f}: this experiment does not tell "
                               f"{a} from {b}", "; ".join(shows)))  # fmt: skip
    return tuple(out)


def identify(recording: Recording, base: PlantParams, names: Sequence[str]) -> IdentifyResult:
    """Fit ``names`` to a recording, starting from (and holding the rest at) ``base``."""
    return fit(ForceModel(recording, base), names)
