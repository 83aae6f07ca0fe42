"""Reference trajectories: one setpoint, or points with times that are interpolated."""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from deva_ros.control.controller import Reference


@dataclass(frozen=True)
class TrajectoryPoint:
    """delta_d [m], delta_d' [m/s] and delta_d'' [m/s^2] at absolute time t [s]."""

    t: float
    delta: float
    velocity: float = 0.0
    acceleration: float = 0.0


class Trajectory:
    """Cubic Hermite interpolation through the points (positions and velocities); before the
    first point it holds the first, after the last the last (at rest). A single point is a
    setpoint: its values hold at all times."""

    def __init__(self, points: Sequence[TrajectoryPoint]) -> None:
        if not points:
            raise ValueError("a trajectory needs at least one point")
        times = [p.t for p in points]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("trajectory times must be strictly increasing")
        self.points = list(points)
        self._times = times

    def sample(self, t: float) -> Reference:
        """The reference at time t [s]."""
        pts = self.points
        if len(pts) == 1:
            p = pts[0]
            return Reference(p.delta, p.velocity, p.acceleration)
        if t <= pts[0].t or t >= pts[-1].t:
            p = pts[0] if t <= pts[0].t else pts[-1]
            return Reference(p.delta, 0.0, 0.0)
        i = bisect.bisect_right(self._times, t) - 1
        a, b = pts[i], pts[i + 1]
        h = b.t - a.t
        s = (t - a.t) / h
        # cubic p(s) = c0 + c1 s + c2 s^2 + c3 s^3 through (delta, h velocity) at both ends
        c0, c1 = a.delta, h * a.velocity
        c2 = 3.0 * (b.delta - a.delta) - h * (2.0 * a.velocity + b.velocity)
        c3 = 2.0 * (a.delta - b.delta) + h * (a.velocity + b.velocity)
        pos = c0 + s * (c1 + s * (c2 + s * c3))
        vel = (c1 + s * (2.0 * c2 + 3.0 * s * c3)) / h
        acc = (2.0 * c2 + 6.0 * s * c3) / (h * h)
        return Reference(pos, vel, acc)
