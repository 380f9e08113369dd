"""Trapezoid velocity profiles: how far a robot axis has moved after t seconds when it
travels a distance with limited speed and acceleration (a triangle when it cannot reach
full speed)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Trapezoid:
    """A move of ``distance`` (signed) from rest to rest."""

    distance: float
    max_speed: float
    max_acceleration: float

    def __post_init__(self):
        if not (self.max_speed > 0 and self.max_acceleration > 0):
            raise ValueError("speed and acceleration limits must be > 0")

    @property
    def _length(self) -> float:
        return abs(self.distance)

    @property
    def peak_speed(self) -> float:
        """Full speed, or less when the move is too short to reach it."""
        return min(self.max_speed, math.sqrt(self._length * self.max_acceleration))

    @property
    def ramp_time(self) -> float:
        return self.peak_speed / self.max_acceleration

    @property
    def duration(self) -> float:
        if self._length == 0:
            return 0.0
        cruise = (self._length - self.peak_speed * self.ramp_time) / self.peak_speed
        return 2 * self.ramp_time + cruise

    def position(self, t: float) -> float:
        """Distance covered (signed) after t seconds."""
        d, v, a, ramp = self._length, self.peak_speed, self.max_acceleration, self.ramp_time
        total = self.duration
        if t <= 0 or d == 0:
            s = 0.0
        elif t >= total:
            s = d
        elif t < ramp:
            s = 0.5 * a * t * t
        elif t <= total - ramp:
            s = 0.5 * a * ramp * ramp + v * (t - ramp)
        else:
            left = total - t
            s = d - 0.5 * a * left * left
        return math.copysign(s, self.distance)

    def speed(self, t: float) -> float:
        """Signed speed after t seconds."""
        total, ramp, a = self.duration, self.ramp_time, self.max_acceleration
        if t <= 0 or t >= total:
            v = 0.0
        elif t < ramp:
            v = a * t
        elif t <= total - ramp:
            v = self.peak_speed
        else:
            v = a * (total - t)
        return math.copysign(v, self.distance)
