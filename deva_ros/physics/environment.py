"""The interaction force F_int acting on the actuator output (MODEL.md §4)."""

from __future__ import annotations

from deva_ros.params import EnvironmentParams


class Environment:
    """F_int = constant external force + input force + one-sided contact spring/damper."""

    def __init__(self, params: EnvironmentParams) -> None:
        self.params = params
        self._sign = 1.0 if params.wall_side == "positive" else -1.0
        # ENV of the plant's kernels (deva_ros.physics.kernels)
        self.kernel_constants = (params.external_force, float(params.contact_enabled),
                                 self._sign, params.wall_position, params.wall_stiffness,
                                 params.wall_damping)  # fmt: skip

    def force(self, delta: float, velocity: float, f_input: float) -> tuple[float, float, float]:
        """F_int [N] and its partial derivatives dF/ddelta [N/m], dF/dvelocity [N s/m].

        ``f_input`` is the externally applied force of this instant (e.g. from a topic), added
        to the configured constant one; positive F_int pushes delta positive (Eq 21).
        """
        p = self.params
        f = p.external_force + f_input
        if not p.contact_enabled:
            return f, 0.0, 0.0
        penetration = self._sign * (delta - p.wall_position)
        if penetration <= 0.0:
            return f, 0.0, 0.0
        contact = p.wall_stiffness * penetration + self._sign * p.wall_damping * velocity
        contact = max(contact, 0.0)  # a wall pushes, it never pulls
        if contact == 0.0:
            return f, 0.0, 0.0
        return f - self._sign * contact, -p.wall_stiffness, -p.wall_damping
