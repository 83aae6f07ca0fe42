"""Position encoder and load cell: quantisation and Gaussian noise (both off by default)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from deva_ros.physics import kernels
from deva_ros.physics.jit import direct
from deva_ros.physics.params import SensorParams

_measure = direct(kernels.measure)


class Sensors:
    """Turns the true position [m] and interaction force [N] into measurements."""

    def __init__(self, params: SensorParams) -> None:
        self.params = params
        self.constants = kernels.sensor_constants(params)
        self._noisy = params.position_noise > 0.0 or params.force_noise > 0.0
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence from the configured seed."""
        self._rng = np.random.default_rng(self.params.seed)

    def draws(self, n: int) -> NDArray[np.float64]:
        """The standard-normal draws of the next n measurements, shape (n, 2) (position,
        force; 0 for a channel without noise): what n calls of :meth:`measure` would use."""
        out = np.zeros((n, 2))
        c = self.constants
        noisy = [i for i, std in enumerate((c.position_noise, c.force_noise)) if std > 0.0]
        if noisy:  # one stream, position before force within each measurement
            out[:, noisy] = self._rng.standard_normal(n * len(noisy)).reshape(n, len(noisy))
        return out

    def measure(self, delta: float, force: float) -> tuple[float, float]:
        """(measured position [m], measured load-cell force [N])."""
        noise = self.draws(1)[0].tolist() if self._noisy else (0.0, 0.0)
        return _measure(float(delta), float(force), noise[0], noise[1], self.constants)

    def measure_series(
        self, delta: NDArray[np.float64], force: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`measure` of every sample of delta [m] and force [N] (equal lengths), in
        order: the same noise draws (:meth:`draws`), at once."""
        c = self.constants
        noise = self.draws(len(delta))
        delta = np.asarray(delta, dtype=float) + c.position_noise * noise[:, 0]
        force = np.asarray(force, dtype=float) + c.force_noise * noise[:, 1]
        return _quantise(delta, c.position_resolution), _quantise(force, c.force_resolution)


def _quantise(values: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """:func:`~deva_ros.physics.kernels.quantise` of every value (half to even)."""
    return np.rint(values / step) * step if step > 0.0 else values
