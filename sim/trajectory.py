"""Trapezoidal-velocity straight-line moves of a 6-D pose (mm, deg), evaluated in time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class TrapezoidalMove:
    """A straight line from ``start`` to ``end`` with bounded speed and acceleration.

    Orientation is interpolated linearly in Euler angles on the same time law (fine for the few
    degrees a poking session uses). ``speed`` and ``acc`` bound the Cartesian position path (mm/s,
    mm/s²); a pure rotation uses them as deg/s and deg/s².

    :param start, end: poses (x, y, z mm; rx, ry, rz deg).
    :param t0_s: time the move starts.
    """

    start: tuple[float, ...]
    end: tuple[float, ...]
    speed: float
    acc: float
    t0_s: float

    def __post_init__(self) -> None:
        if self.speed <= 0 or self.acc <= 0:
            raise ValueError(f"speed and acc must be > 0, got {self.speed}, {self.acc}")

    @property
    def distance(self) -> float:
        d = np.subtract(self.end, self.start)
        lin = float(np.linalg.norm(d[:3]))
        return lin if lin > 1e-9 else float(np.linalg.norm(d[3:]))

    @property
    def duration_s(self) -> float:
        dist, v, a = self.distance, self.speed, self.acc
        if dist <= 0:
            return 0.0
        if dist < v * v / a:  # triangular profile
            return 2.0 * math.sqrt(dist / a)
        return dist / v + v / a

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.duration_s

    def progress(self, t_s: float) -> float:
        """Distance travelled along the path at ``t_s`` as a fraction 0..1."""
        dist, v, a = self.distance, self.speed, self.acc
        if dist <= 0:
            return 1.0
        t = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        if dist < v * v / a:
            t_half = math.sqrt(dist / a)
            s = 0.5 * a * t * t if t <= t_half else dist - 0.5 * a * (2 * t_half - t) ** 2
        else:
            t_acc = v / a
            t_flat = dist / v - t_acc
            if t <= t_acc:
                s = 0.5 * a * t * t
            elif t <= t_acc + t_flat:
                s = 0.5 * a * t_acc**2 + v * (t - t_acc)
            else:
                td = t - t_acc - t_flat
                s = 0.5 * a * t_acc**2 + v * t_flat + v * td - 0.5 * a * td * td
        return min(1.0, s / dist)

    def pose_at(self, t_s: float) -> tuple[float, ...]:
        """Pose at time ``t_s`` (held at the ends)."""
        f = self.progress(t_s)
        return tuple(float(s + f * (e - s)) for s, e in zip(self.start, self.end, strict=True))

    def done(self, t_s: float) -> bool:
        return t_s >= self.t_end_s
