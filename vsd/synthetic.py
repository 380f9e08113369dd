"""Linear model traces: chapter 5's model extended to several DOFs, with the irregularities
of Fig. 4.2 on request. For tests, the bundled example and benchmarks; the cell physics
simulator (``simulators``) is the believable cell, this is the controllable one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vsd.trace import NOMINAL, Trace


@dataclass
class Irregularity:
    """A Fig. 4.2 failure of one signal in one DOF's step, beyond ``start`` (a deviation
    of the DOF; negative: towards the low end)."""

    kind: str  # "saturation", "hole", "step", "outliers"
    signal: int
    dof: int
    start: float
    size: float = 0.0  # step height / outlier amplitude

    def apply(self, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        beyond = x >= self.start if self.start >= 0 else x <= self.start
        y = y.copy()
        if self.kind == "saturation":
            y[beyond] = np.median(y[np.abs(x - self.start) < 0.05 * abs(self.start) + 1e-9])
        elif self.kind == "hole":
            y[beyond] = np.nan
        elif self.kind == "step":
            y[beyond] += self.size
        elif self.kind == "outliers":
            picks = np.flatnonzero(beyond)
            picks = rng.choice(picks, size=max(1, len(picks) // 10), replace=False)
            y[picks] += self.size * rng.choice([-1.0, 1.0], size=len(picks))
        else:
            raise ValueError(f"unknown irregularity {self.kind!r}")
        return y


@dataclass
class LinearCell:
    """Δs = Fᵀ Δr + noise around a working point (s0, r0)."""

    F: np.ndarray  # m×n true Feature Jacobian
    noise: np.ndarray  # σ per signal
    dofs: list[str]
    signals: list[str]
    s0: np.ndarray | None = None
    r0: np.ndarray | None = None
    robot_noise: float = 0.0
    hysteresis: np.ndarray | None = None  # m×n: +h forward, −h backward per DOF step
    irregularities: list[Irregularity] = field(default_factory=list)

    def __post_init__(self):
        self.F = np.atleast_2d(np.asarray(self.F, float))
        self.noise = np.asarray(self.noise, float)
        m, n = self.F.shape
        self.s0 = np.zeros(n) if self.s0 is None else np.asarray(self.s0, float)
        self.r0 = np.zeros(m) if self.r0 is None else np.asarray(self.r0, float)

    def trace(
        self,
        ranges,
        *,
        speed: float = 1.0,
        period: float = 0.012,
        cycles: int = 1,
        nominal_samples: int = 100,
        rng: np.random.Generator | None = None,
        metadata: dict | None = None,
    ) -> Trace:
        """A training: nominal standstill, then per DOF a back-and-forth movement
        0 → −range → +range → 0 (``cycles`` times) at ``speed`` per second."""
        rng = rng or np.random.default_rng()
        m, _n = self.F.shape
        ranges = np.broadcast_to(np.asarray(ranges, float), (m,))
        blocks = []
        t0 = 0.0
        t = t0 + period * np.arange(nominal_samples)
        blocks.append((NOMINAL, t, *self._samples(np.zeros((len(t), m)), None, None, rng)))
        t0 = t[-1] + period if len(t) else 0.0
        for i, dof in enumerate(self.dofs):
            x, direction = _triangle(ranges[i], speed, period, cycles)
            t = t0 + period * np.arange(len(x))
            true = np.zeros((len(x), m))
            true[:, i] = x
            blocks.append((dof, t, *self._samples(true, i, direction, rng)))
            t0 = t[-1] + period
        return Trace.from_blocks(self.dofs, self.signals, blocks, metadata=metadata)

    def _samples(self, true, dof, direction, rng):
        k = len(true)
        r = self.r0 + true + self.robot_noise * rng.standard_normal(true.shape)
        s = true @ self.F + rng.standard_normal((k, len(self.s0))) * self.noise
        if dof is not None and self.hysteresis is not None:
            s += direction[:, None] * self.hysteresis[dof]
        if dof is not None:
            for irregularity in self.irregularities:
                if irregularity.dof == dof:
                    j = irregularity.signal
                    s[:, j] = irregularity.apply(true[:, dof], s[:, j], rng)
        return r, s + self.s0


def _triangle(amplitude: float, speed: float, period: float, cycles: int):
    """Positions and direction (+1 forward, −1 backward) of 0 → −a → +a → 0 per cycle."""
    step = speed * period
    down = np.arange(0.0, -amplitude, -step)
    up = np.arange(-amplitude, amplitude, step)
    back = np.arange(amplitude, 0.0, -step)
    one = np.concatenate([down, up, back])
    direction = np.concatenate([-np.ones(len(down)), np.ones(len(up)), -np.ones(len(back))])
    return np.tile(one, cycles), np.tile(direction, cycles)
