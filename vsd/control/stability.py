"""The stability limit of the control loop with delay (issue 20), pure numerics.

On the grid of the loop's samples (period T: the slowest control signal's sensor sets the
pace in async), the part's offset x*, the executed correction p_k at sample k, the error
e_k = x* − p_k and the gain K = Kp·g (g: the estimated over the true error, 1 for an exact
J). A decision at sample k uses data taken d samples earlier (the sensor delay, rounded up
to samples) and pairs it with the pose m samples after the data were taken (m = 0: the pose
at the data's own instant, what async's pose pairing does when the configured delay is
right; m = d: the pose at decision time, what a loop without pairing does). With a robot
that reaches each target before the next sample (small errors: near the target):

    p_{k+1} = p_{k−d+m} + K·(x* − p_{k−d})  ⇒  e_{k+1} = e_{k−d+m} − K·e_{k−d},

whose characteristic polynomial is z^{d+1} − z^m + K. The loop is stable when all its
roots lie inside the unit circle. For m = 0 that is |1 − K| < 1 whatever d: pairing makes
the delay cost time, not stability. For m = d (no pairing) the limit falls with the delay:
K < 2·sin(π / (2(2d + 1))), 1 at d = 1, 0.62 at d = 2, 0.45 at d = 3.

What pairing cannot remove is the error of a value's time stamp: a sample is stamped when it
arrives (minus its configured delay); its data were taken somewhere in the sensor period
before, and the configured delay is their mean. The configuration check therefore takes the
paired pose half a sample (``STAMP_ERROR``) off — between two samples the pose is their
interpolation: z^{d+1} − (z + 1)/2 + K for m = 1/2 — and refuses a gain whose loop is not
stable then.
Sync measures with the robot standing: e_{k+1} = (1 − K)·e_k, no delay term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# samples: how far a paired pose may lie from the data's true instant. A value is stamped
# when it arrives, minus its configured (measured, mean) delay; what is left is the jitter
# of the arrival within the pace-setting sensor's period: up to half of it either way.
STAMP_ERROR = 0.5
RADIUS_MARGIN = 1e-9  # a root this close to the unit circle counts as on it (no decay)


def characteristic(gain: float, delay: int, misaligned: float = 0.0) -> np.ndarray:
    """Coefficients (highest power first) of z^{d+1} − (1 − f)·z^j − f·z^{j+1} + K, where
    the paired pose lies ``misaligned`` = j + f samples after the data (0 ≤ f < 1): a pose
    between two samples is their interpolation (z^{d+1} − z^m + K for whole m)."""
    d, mu = _samples(delay, misaligned)
    j = min(math.floor(mu), d)
    f = mu - j
    coefficients = np.zeros(d + 2)  # index i holds the power d + 1 − i
    coefficients[0] = 1.0
    coefficients[d + 1 - j] -= 1.0 - f
    if f:
        coefficients[d - j] -= f
    coefficients[-1] += gain
    return coefficients


def spectral_radius(gain: float, delay: int, misaligned: float = 0.0) -> float:
    """The largest |root|: below 1 the error decays (by that factor per sample)."""
    if not math.isfinite(gain):
        return math.inf
    return float(np.max(np.abs(np.roots(characteristic(gain, delay, misaligned)))))


def stable(gain: float, delay: int, misaligned: float = 0.0) -> bool:
    return spectral_radius(gain, delay, misaligned) < 1.0 - RADIUS_MARGIN


def gain_limit(delay: int, misaligned: float = 0.0, upper: float = 4.0) -> float:
    """The largest K up to which the loop is stable (bisection; stable for every K in
    (0, limit) — the region starts at K = 0+ and is one interval)."""
    low, high = 0.0, upper
    if stable(high, delay, misaligned):
        return high
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if stable(middle, delay, misaligned) else (low, middle)
    return low


@dataclass(frozen=True)
class LoopTiming:
    period: float  # s between samples: the slowest control signal's sensor period
    delay: float  # s: the largest configured delay of a control signal, plus one RSI cycle
    pace: str  # the sensor that sets the period

    @property
    def delay_samples(self) -> int:
        return max(1, math.ceil(self.delay / self.period - 1e-9))

    @property
    def misaligned_samples(self) -> float:
        return STAMP_ERROR

    def limit(self) -> float:
        return gain_limit(self.delay_samples, self.misaligned_samples)


def loop_timing(rates: dict[str, float], delays: dict[str, float], cycle: float) -> LoopTiming:
    """The async loop's timing from the sensors behind the control signals (``rates``:
    sensor → Hz) and those signals' configured delays (s); ``cycle``: the RSI cycle."""
    pace = min(rates, key=lambda name: rates[name])
    return LoopTiming(1.0 / rates[pace], max(delays.values(), default=0.0) + cycle, pace)


def _samples(delay: int, misaligned: float) -> tuple[int, float]:
    d, mu = int(delay), float(misaligned)
    if d < 0 or not 0 <= mu <= d:
        raise ValueError(f"need 0 <= misaligned <= delay, got delay {d}, misaligned {mu:g}")
    return d, mu
