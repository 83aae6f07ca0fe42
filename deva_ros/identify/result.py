"""What an identification found, as typed values; identify.json is derived from them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import orjson

from deva_ros.analysis.results import json_ready


@dataclass(frozen=True)
class Estimate:
    """One fitted parameter: the value it started from, the estimate, its standard error
    (from the Jacobian at the solution; inf where the data do not depend on it), its
    bounds, in the parameter's unit."""

    name: str
    key: str  # dotted key in the plant parameters (films.C1, mass)
    unit: str
    initial: float
    value: float
    standard_error: float
    lower: float
    upper: float

    @property
    def relative_error(self) -> float:
        """standard_error / |value| (inf at 0)."""
        return self.standard_error / abs(self.value) if self.value else math.inf


@dataclass(frozen=True)
class Finding:
    """Parameters the experiment cannot tell (apart): why, and the experiment that would."""

    parameters: tuple[str, ...]
    reason: str
    suggestion: str


@dataclass(frozen=True)
class Start:
    """One start of the multi-start fit: its starting values, where it ended."""

    initial: dict[str, float]
    cost: float  # half the sum of squared residuals [N^2]
    evaluations: int
    status: int  # scipy.optimize.least_squares' status (> 0: converged)


@dataclass(frozen=True)
class DataUsed:
    """What the fit took from the bag."""

    bag: str
    namespace: str
    topics: dict[str, int]  # topic -> messages read
    samples: int  # grid points of the record
    period: float  # s
    duration: float  # s
    missing_samples: int  # grid points no position message filled (left out with their reach)
    residuals: int  # smoothed force samples fitted
    smoothing_samples: float  # standard deviation of the Gaussian applied to both sides
    residual_stride: int  # samples between the fitted residuals
    command_timing: str  # how commands met the grid: 'log time' or 'order' (recording.py)


@dataclass(frozen=True)
class IdentifyResult:
    """An identification: estimates, their correlation, how well the model fits, what the
    data could not tell, the starts, the data used."""

    success: bool
    message: str
    estimates: tuple[Estimate, ...]
    correlation: tuple[tuple[float, ...], ...]  # in the order of ``estimates``
    residual_rms: float  # N, of the smoothed force residuals fitted
    force_noise: float  # N: the white load-cell noise that would explain residual_rms
    not_identifiable: tuple[Finding, ...]
    starts: tuple[Start, ...]
    data: DataUsed

    def estimate(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON: non-finite numbers as null), field by field (``json_ready`` of
        the whole would call ``to_json``)."""
        return {f.name: json_ready(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def to_json(self) -> str:
        return orjson.dumps(self.to_dict(), option=orjson.OPT_INDENT_2).decode()
