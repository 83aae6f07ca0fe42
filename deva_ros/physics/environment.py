"""The interaction force F_int acting on the actuator output (MODEL.md §4)."""

from __future__ import annotations

from deva_ros.physics import kernels
from deva_ros.physics.jit import direct
from deva_ros.physics.params import EnvironmentParams

_env_force = direct(kernels.env_force)


class Environment:
    """F_int = constant external force + input force + one-sided contact spring/damper."""

    def __init__(self, params: EnvironmentParams) -> None:
        self.params = params
        self.constants = kernels.env_constants(params)

    def force(self, delta: float, velocity: float, f_input: float) -> tuple[float, float, float]:
        """F_int [N] and its partial derivatives dF/ddelta [N/m], dF/dvelocity [N s/m].

        ``f_input`` is the externally applied force of this instant (e.g. from a topic), added
        to the configured constant one; positive F_int pushes delta positive (Eq 21).
        """
        f, k, c = _env_force(float(delta), float(velocity), float(f_input), self.constants)
        return f, k, c
