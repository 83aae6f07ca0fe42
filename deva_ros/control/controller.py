"""The controller: observer + impedance law + disturbance observer, once per control period.

Per period k (measurement y_k at t_k; the voltages chosen are held until t_{k+1}):
1. the observer predicts over t_k - t_{k-1} with the inputs held since, then folds in y_k;
2. the DOB closes period k-1 and gives F_dist_hat_k (when on);
3. the impedance law (MODEL.md §5) gives u_k = V_k^2 within [u_min, v_max^2];
4. the observer and the DOB start period k with u_k.
Invalid inputs never produce an invalid output: see :meth:`Controller.step`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from deva_ros.control import kernels
from deva_ros.control.kernels import MAX_GAP, Fault
from deva_ros.control.observer import observer_gains
from deva_ros.control.params import ControllerParams, ObserverMode
from deva_ros.control.state import STATE_FIELDS, ControllerState
from deva_ros.physics.films import FilmModel
from deva_ros.physics.jit import direct
from deva_ros.physics.kernels import PlantX
from deva_ros.physics.plant import Measurement, PlantState

__all__ = ["MAX_GAP", "STATE_FIELDS", "Controller", "ControllerState", "Fault", "Impedance",
           "Reference"]  # fmt: skip


@dataclass(frozen=True)
class Reference:
    """Desired trajectory sample: delta_d [m], delta_d' [m/s], delta_d'' [m/s^2]."""

    delta: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


@dataclass(frozen=True)
class Impedance:
    """Desired impedance: stiffness S_d [N/m] and damping b [N s/m]."""

    S_d: float
    b: float


NO_TRUTH = PlantX(math.nan, math.nan, math.nan, math.nan)
_control_period = direct(kernels.control_period)  # the per-period call


@functools.lru_cache(maxsize=64)
def controller_kernel(p: ControllerParams) -> tuple[kernels.ControllerConstants, kernels.Gains]:
    """The kernels' constants and observer gains of a parameter set (one Riccati solve per
    distinct set; the gains are shared, never written)."""
    return kernels.controller_constants(p), observer_gains(FilmModel(p.films), p)


class Controller:
    """Runs at ``params.control_rate_hz``; call :meth:`step` once per period. The period is
    ``control.kernels.control_period``; this class holds its state."""

    def __init__(self, params: ControllerParams) -> None:
        self.params = params
        self.films = FilmModel(params.films)
        self.constants, self.gains = controller_kernel(params)
        self.reset()

    def reset(self) -> None:
        """Forget all estimates; output 0 V until the next valid period."""
        self.state = kernels.initial_state(self.params.S_d, self.params.b)

    def reconfigure(self, params: ControllerParams) -> None:
        """New parameters (gains, limits, modes) keeping the estimates and the output; the
        DOB restarts and the impedance is the new parameters'."""
        s = self.state
        self.__init__(params)  # type: ignore[misc]  # re-init on purpose: gains from the new params
        self.state = kernels.ControlState(s.observer, self.state.dob, s.V1, s.V2, s.u1, s.u2,
                                          s.f_int, s.t_last, params.S_d, params.b)  # fmt: skip

    @property
    def command(self) -> tuple[float, float]:
        """The voltages (V1, V2) [V] held."""
        return self.state.V1, self.state.V2

    @property
    def impedance(self) -> Impedance:
        """The impedance in force (the last valid one)."""
        return Impedance(self.state.S_d, self.state.b)

    @property
    def applied_inputs(self) -> tuple[float, float]:
        """u = V^2 [V^2] of the output currently held."""
        return self.state.u1, self.state.u2

    def step(
        self,
        measurement: Measurement,
        reference: Reference,
        impedance: Impedance | None = None,
        truth: PlantState | None = None,
        *,
        enabled: bool = True,
    ) -> tuple[tuple[float, float], ControllerState]:
        """One control period: returns the voltages (V1, V2) [V] to hold, and the report.

        Safe reactions (the reason is in ``ControllerState.fault``):
        - non-finite measurement or reference: the last output is kept, estimates coast;
        - a measured |delta| >= d (no film geometry can be there: a sensor fault) or a law
          output that is not finite (e.g. an absurd reference velocity): 0 V, estimates
          restart;
        - |delta_d| beyond ``travel_limit``: 0 V;
        - non-finite or negative S_d or b: refused, the last valid impedance is kept.
        - not ``enabled``: 0 V (the estimates keep running).
        ``truth`` is needed only by the ``exact`` observer (offline analysis).
        """
        if truth is None and ObserverMode.of(self.params.observer) == ObserverMode.EXACT:
            raise ValueError("observer 'exact' needs the plant's ground truth")
        x = NO_TRUTH if truth is None else PlantX(*map(float, (truth.delta, truth.velocity,
                                                                *truth.gamma)))  # fmt: skip
        imp = impedance or Impedance(self.state.S_d, self.state.b)
        ref = (float(reference.delta), float(reference.velocity), float(reference.acceleration))
        args = (float(measurement.delta), float(measurement.force), ref, float(imp.S_d),
                float(imp.b), bool(enabled), x, self.constants, self.gains)  # fmt: skip
        try:
            self.state, report, fault = _control_period(self.state, float(measurement.t), *args)
        except ArithmeticError:  # (Python kernels only) a diverging estimate overflowed
            stop = kernels.safe_stop(self.state, reference.delta, Fault.DIVERGED, self.constants)
            self.state, report, fault = stop
        return self.command, controller_state(measurement.t, report, fault, reference.delta)


def controller_state(
    t: float, report: kernels.Report, fault: int, reference_delta: float
) -> ControllerState:
    """The report of the period at t [s] as a :class:`ControllerState`."""
    r = report
    text = Fault(fault).text.format(delta=reference_delta)  # (with the refused reference)
    return ControllerState(t, r.delta_hat, r.delta_dot_hat, r.gamma1_hat, r.gamma2_hat,
                           r.F_ve_hat, r.F_dist_hat, r.S_d, r.S, r.S_c, r.sigma, r.b, r.e,
                           r.infeasible != 0.0, r.V1, r.V2, text)  # fmt: skip
