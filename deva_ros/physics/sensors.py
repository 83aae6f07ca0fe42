"""Position encoder and load cell: quantisation and Gaussian noise (both off by default)."""

from __future__ import annotations

import numpy as np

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
