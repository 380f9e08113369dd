"""Which samples of a training step were taken at constant speed, and at which speed
(thesis 6.3.1 step 1, 6.3.3).

The robot's speed comes from timestamps and positions: the slope of a line through a short
window of samples (robust to quantised positions and jittering timestamps). A sample is
steady when the speed stays within ``tolerance`` of its own value for ``settle`` seconds
either side: that drops the ramps, the turning points and the time a delayed sensor still
shows them. All thresholds are relative to the speed, so slow (0.1 mm/s) and fast
(2.4 mm/s) traces and rotations (deg/s) are handled alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPEED_WINDOW = 0.1  # s over which the speed is estimated
SETTLE = 0.15  # s of constant speed needed either side of a sample
TOLERANCE = 0.05  # relative speed deviation that still counts as constant
STANDSTILL = 1e-6  # |speed| below this (mm/s or deg/s) is no motion at all


@dataclass(frozen=True)
class SteadyMotion:
    """Per sample of one step: estimated speed (signed), whether it is steady, and for the
    steady ones the index of their speed group; ``speeds`` holds each group's speed."""

    velocity: np.ndarray
    steady: np.ndarray
    group: np.ndarray  # −1 where not steady
    speeds: np.ndarray

    @property
    def forward(self) -> np.ndarray:
        return self.velocity > 0


def velocity(t: np.ndarray, r: np.ndarray, window: float = SPEED_WINDOW) -> np.ndarray:
    """Slope of a least-squares line through the samples within ±window/2 of each one."""
    t, r = np.asarray(t, float), np.asarray(r, float)
    k = len(t)
    if k < 3:
        return np.zeros(k)
    dt = float(np.median(np.diff(t))) or 1e-3
    half = max(1, round(window / 2 / dt))
    lo = np.clip(np.arange(k) - half, 0, k - 1)
    hi = np.clip(np.arange(k) + half, 0, k - 1) + 1
    tc = t - t.mean()  # centred for numerical accuracy of the sums
    rc = r - r.mean()

    def window_sum(values):
        c = np.concatenate([[0.0], np.cumsum(values)])
        return c[hi] - c[lo]

    n = hi - lo
    st, sr = window_sum(tc), window_sum(rc)
    stt, str_ = window_sum(tc * tc), window_sum(tc * rc)
    denominator = stt - st * st / n
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (str_ - st * sr / n) / denominator
    return np.where(denominator > 0, slope, 0.0)


def steady_motion(
    t, r, settle: float = SETTLE, tolerance: float = TOLERANCE, window: float = SPEED_WINDOW
) -> SteadyMotion:
    t, r = np.asarray(t, float), np.asarray(r, float)
    v = velocity(t, r, window)
    k = len(v)
    if k < 3:
        return SteadyMotion(v, np.zeros(k, bool), np.full(k, -1), np.empty(0))
    dt = float(np.median(np.diff(t))) or 1e-3
    size = 2 * max(1, round(settle / dt)) + 1
    from scipy.ndimage import maximum_filter1d, minimum_filter1d  # 0.15 s to import

    # beyond the step's ends the speed is unknown: count it as standstill
    low = minimum_filter1d(v, size, mode="constant", cval=0.0)
    high = maximum_filter1d(v, size, mode="constant", cval=0.0)
    speed = np.abs(v)
    same_sign = np.sign(low) == np.sign(high)
    steady = (
        (speed > STANDSTILL)
        & same_sign
        & (np.maximum(np.abs(low - v), np.abs(high - v)) <= tolerance * speed)
    )
    group, speeds = _speed_groups(speed, steady, tolerance)
    return SteadyMotion(v, steady, group, speeds)


def _speed_groups(speed, steady, tolerance):
    """Cluster the steady samples' speeds: sorted speeds start a new group where they jump
    by more than twice the tolerance."""
    group = np.full(len(speed), -1)
    if not steady.any():
        return group, np.empty(0)
    idx = np.flatnonzero(steady)
    order = idx[np.argsort(speed[idx], kind="stable")]
    s = speed[order]
    breaks = np.flatnonzero(s[1:] > s[:-1] * (1 + 2 * tolerance)) + 1
    labels = np.zeros(len(s), int)
    labels[breaks] = 1
    labels = np.cumsum(labels)
    group[order] = labels
    speeds = np.array([np.median(s[labels == g]) for g in range(labels[-1] + 1)])
    return group, speeds
