"""The controller: observer + impedance law + disturbance observer, once per control period.

Per period k (measurement y_k at t_k; the voltages chosen are held until t_{k+1}):
1. the observer predicts over t_k - t_{k-1} with the inputs held since, then folds in y_k;
2. the DOB closes period k-1 and gives F_dist_hat_k (when on);
3. the impedance law (MODEL.md §5) gives u_k = V_k^2 within [u_min, v_max^2];
4. the observer and the DOB start period k with u_k.
Invalid inputs never produce an invalid output: see :meth:`Controller.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from deva_ros.control import kernels
from deva_ros.control.dob import DisturbanceObserver
from deva_ros.control.impedance import ImpedanceLaw, LawOutput
from deva_ros.control.observer import GAIN_INTERVALS, StateObserver
from deva_ros.params import ControllerParams
from deva_ros.physics.films import FilmModel
from deva_ros.physics.plant import Measurement, PlantState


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


@dataclass(frozen=True)
class ControllerState:
    """What the controller reports each period (SI units; sigma in V^2)."""

    t: float
    delta_hat: float
    delta_dot_hat: float
    gamma1_hat: float
    gamma2_hat: float
    F_ve_hat: float
    F_dist_hat: float
    S_d: float
    S: float  # stiffness used in the law (raised in 'stiffness' mode)
    S_c: float  # alpha (u1 + u2): co-contraction, raised by admissibility
    sigma: float
    b: float
    e: float
    infeasible: bool
    V1: float
    V2: float
    fault: str  # why the last input was refused ('' when all is well)


MAX_GAP = GAIN_INTERVALS  # periods without a measurement after which the estimates restart
STATE_FIELDS = tuple(f.name for f in fields(ControllerState) if f.name not in ("t", "fault"))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Controller:
    """Runs at ``params.control_rate_hz``; call :meth:`step` once per period."""

    def __init__(self, params: ControllerParams) -> None:
        self.params = params
        self.films = FilmModel(params.films)
        self._film = self.films.constants
        self.law = ImpedanceLaw(
            alpha=self.films.alpha,
            d=self.films.d,
            mass=params.mass,
            u_min=params.u_min,
            u_max=params.v_max**2,
            mode=params.admissibility,
        )
        self.observer = StateObserver(self.films, params)
        self.dob = DisturbanceObserver(
            gain=params.dob_gain, period=params.period, variant=params.dob_variant
        )
        self.reset()

    def reset(self) -> None:
        """Forget all estimates; output 0 V until the next valid period."""
        self.observer.z = None
        self.dob.reset()
        self.impedance = Impedance(self.params.S_d, self.params.b)
        self.command = (0.0, 0.0)  # V, the last output
        self._u = (0.0, 0.0)  # V^2 applied during the current period
        self._f_int = 0.0
        self._t_last: float | None = None  # s, time of the last measurement used

    def reconfigure(self, params: ControllerParams) -> None:
        """New parameters (gains, limits, modes) keeping the estimates and the output."""
        kept = (self.observer.z, self.command, self._u, self._f_int, self._t_last)
        self.__init__(params)  # type: ignore[misc]
        self.observer.z, self.command, self._u, self._f_int, self._t_last = kept

    @property
    def applied_inputs(self) -> tuple[float, float]:
        """u = V^2 [V^2] of the output currently held."""
        return self._u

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
        fault = ""
        if impedance is not None:
            if _finite(impedance.S_d, impedance.b) and min(impedance.S_d, impedance.b) >= 0.0:
                self.impedance = impedance
            else:
                fault = "impedance refused: S_d and b must be finite and >= 0"
        if not math.isfinite(measurement.t) or (
            self._t_last is not None and measurement.t <= self._t_last
        ):
            return self._coast(None, measurement.t, reference, "measurement time not increasing")
        h = self._interval(measurement.t)
        if not _finite(measurement.delta, measurement.force):
            return self._coast(h, measurement.t, reference, "non-finite measurement")
        if not _finite(reference.delta, reference.velocity, reference.acceleration):
            return self._coast(h, measurement.t, reference, "non-finite reference")
        if abs(measurement.delta) >= self.films.d:
            return self._safe_stop(measurement.t, reference, "measured delta beyond the films")
        try:
            z = self._estimate(measurement, truth, h)
        except (OverflowError, ZeroDivisionError):  # a diverging estimate overflowed
            z = [math.nan] * 5
        if not _finite(*z):
            return self._safe_stop(measurement.t, reference, "estimate diverged: restarted, 0 V")
        self._f_int = measurement.force
        # position terms use the measured delta (unbiased under model mismatch); the observer
        # supplies delta' and gamma
        x = [measurement.delta, z[1], z[2], z[3]]
        f_ve_hat = self.observer.f_ve_hat(x[0])
        f_dist_hat = self._end_dob_period(x, f_ve_hat, reference, h)
        if not enabled or abs(reference.delta) > self.params.travel_limit:
            fault = (
                "disabled" if not enabled
                else f"reference {reference.delta:.4g} m outside travel limit"
            )  # fmt: skip
            out = LawOutput(0.0, 0.0, 0.0, self.impedance.S_d, 0.0, 0.0, enabled)
        else:
            out = self.law(
                delta=x[0],
                e=x[0] - reference.delta,
                e_dot=x[1] - reference.velocity,
                accel_d=reference.acceleration,
                f_ve_hat=f_ve_hat,
                f_dist_hat=f_dist_hat,
                S_d=self.impedance.S_d,
                b=self.impedance.b,
                u_max=self._input_caps(x[0]),
            )
        if not _finite(out.u1, out.u2):
            return self._safe_stop(measurement.t, reference, "law output not finite: 0 V")
        self._apply(out.u1, out.u2, x, f_ve_hat, reference)
        return self.command, self._report(measurement.t, z, x[0], f_ve_hat, out, reference, fault)

    # --- internals -------------------------------------------------------------------------

    def _input_caps(self, delta: float) -> tuple[float, float]:
        """Largest u_i [V^2]: v_max, and field_limit times the stretched film thickness."""
        return kernels.input_caps(delta, self.params.v_max, self.params.field_limit, self._film)

    def _interval(self, t: float) -> float | None:
        """Time since the last measurement [s]; None (and the estimates restart) at the first
        one or after a gap of more than MAX_GAP periods."""
        last, self._t_last = self._t_last, t
        if last is None or t - last > MAX_GAP * self.params.period:
            self.observer.z = None
            self.dob.reset()
            return None
        return t - last

    def _estimate(
        self, measurement: Measurement, truth: PlantState | None, h: float | None
    ) -> list[float]:
        if self.params.observer == "exact":
            if truth is None:
                raise ValueError("observer 'exact' needs the plant's ground truth")
            return self.observer.set_exact((truth.delta, truth.velocity, *truth.gamma))
        if self.observer.z is not None:  # the inputs held since the last measurement
            self.observer.predict(*self._u, self._f_int, h)
        return self.observer.correct(measurement.delta, h)

    def _known_force(self, z: list[float], f_ve_hat: float, reference: Reference) -> float:
        """F_known of the DOB (MODEL.md §6) for the inputs in self._u."""
        ref = (reference.delta, reference.velocity, reference.acceleration)
        return kernels.known_force(
            self.params.dob_variant == "paper_eq38", z[0], z[1], f_ve_hat, self._f_int,
            *self._u, ref, self.impedance.S_d, self.impedance.b, self.params.mass, self._film,
        )  # fmt: skip

    def _end_dob_period(
        self, z: list[float], f_ve_hat: float, reference: Reference, h: float | None
    ) -> float:
        if not self.params.dob_enabled:
            return 0.0
        return self.dob.end_period(
            self.params.mass * z[1], self._known_force(z, f_ve_hat, reference), h
        )

    def _apply(
        self, u1: float, u2: float, z: list[float], f_ve_hat: float, reference: Reference
    ) -> None:
        """Emit V = sqrt(u) and start the next period of the DOB."""
        v_max = self.params.v_max
        self.command = (min(math.sqrt(u1), v_max), min(math.sqrt(u2), v_max))  # u <= v_max^2
        v1, v2 = self.command
        self._u = (v1 * v1, v2 * v2)  # V * V, not V ** 2: pow() is not correctly rounded
        if self.params.dob_enabled:
            self.dob.start_period(
                self.params.mass * z[1], self._known_force(z, f_ve_hat, reference)
            )

    def _dob_estimate(self) -> float:
        return self.dob.estimate if self.params.dob_enabled else 0.0

    def _safe_stop(
        self, t: float, reference: Reference, why: str
    ) -> tuple[tuple[float, float], ControllerState]:
        """0 V and restart the estimates (the next valid measurement starts them afresh)."""
        self.observer.z = None
        self.dob.reset()
        self.command, self._u = (0.0, 0.0), (0.0, 0.0)
        return self._coast(None, t, reference, why)

    def _coast(
        self, h: float | None, t: float, reference: Reference, why: str
    ) -> tuple[tuple[float, float], ControllerState]:
        """Keep the last output; let the estimates run on the model alone (over h [s])."""
        if self.observer.z is None:
            self.observer.reset(0.0)
        elif h is not None and self.params.observer != "exact":
            self.observer.predict(*self._u, self._f_int, h)
        z = self.observer.z
        assert z is not None
        f_ve_hat = self.observer.f_ve_hat(z[0])
        held = LawOutput(*self._u, 0.0, self.impedance.S_d, self.films.alpha * sum(self._u),
                         0.0, False)  # fmt: skip
        self.dob.reset()
        return self.command, self._report(t, z, z[0], f_ve_hat, held, reference, why)

    def _report(
        self,
        t: float,
        z: list[float],
        position: float,
        f_ve_hat: float,
        out: LawOutput,
        reference: Reference,
        fault: str,
    ) -> ControllerState:
        ref_delta = reference.delta if math.isfinite(reference.delta) else math.nan
        return ControllerState(
            t=t,
            delta_hat=z[0],
            delta_dot_hat=z[1],
            gamma1_hat=z[2],
            gamma2_hat=z[3],
            F_ve_hat=f_ve_hat,
            F_dist_hat=self._dob_estimate(),
            S_d=self.impedance.S_d,
            S=out.S,
            S_c=self.films.alpha * (self._u[0] + self._u[1]),
            sigma=out.sigma,
            b=self.impedance.b,
            e=position - ref_delta,
            infeasible=out.infeasible,
            V1=self.command[0],
            V2=self.command[1],
            fault=fault,
        )
