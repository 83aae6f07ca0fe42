"""Position encoder and load cell: quantisation and Gaussian noise (both off by default)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deva_ros.params import SensorParams


def quantise(value: float, step: float) -> float:
    """Round to the nearest multiple of step (step 0 leaves the value as it is)."""
    return round(value / step) * step if step > 0.0 else value


class Sensors:
    """Turns the true position [m] and interaction force [N] into measurements."""

    def __init__(self, params: SensorParams) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence from the configured seed."""
        self._rng = np.random.default_rng(self.params.seed)

    def measure(self, delta: float, force: float) -> tuple[float, float]:
        """(measured position [m], measured load-cell force [N])."""
        p = self.params
        if p.position_noise > 0.0:
            delta += p.position_noise * float(self._rng.standard_normal())
        if p.force_noise > 0.0:
            force += p.force_noise * float(self._rng.standard_normal())
        return quantise(delta, p.position_resolution), quantise(force, p.force_resolution)

    def measure_series(
        self, delta: NDArray[np.float64], force: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`measure` of every sample of delta [m] and force [N] (equal lengths), in
        order: the same noise draws, at once."""
        p = self.params
        delta, force = np.array(delta, dtype=float), np.array(force, dtype=float)
        noisy = [s for s in (p.position_noise, p.force_noise) if s > 0.0]
        if noisy:
            draws = self._rng.standard_normal((len(delta), len(noisy)))
            if p.position_noise > 0.0:
                delta += p.position_noise * draws[:, 0]
            if p.force_noise > 0.0:
                force += p.force_noise * draws[:, -1]
        return _quantise(delta, p.position_resolution), _quantise(force, p.force_resolution)


def _quantise(values: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """:func:`quantise` of every value."""
    return np.round(values / step) * step if step > 0.0 else values
