"""Automatic linear range of a DOF (thesis 4.2, Fig. 4.2).

Training runs over an extended range; each signal is linear in the DOF only around the
working point. Outside, one of the failure modes of Fig. 4.2 ends it: a step (a jump in
the surface), a hole (the sensor left its measuring range), saturation (a collision), or
outliers. For each signal we bin the samples along the DOF, start from the bins around
the working point and grow outwards while each next bin's median lies on the line fitted
so far and has enough valid values. Bin medians make single outliers harmless. The DOF's
range is the intersection over the signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MIN_BIN_SAMPLES = 3  # a bin with fewer samples carries no evidence either way
MIN_VALID_SHARE = 0.5  # a bin with more missing values than this is a hole
NOISE_SIGMAS = 6.0  # a bin median this many of its own σ off the line is not linear
LINEARITY_SHARE = 0.01  # … or this share of the signal's span over the range so far


@dataclass(frozen=True)
class SignalRange:
    """Where one signal is linear in one DOF, and why it ends there."""

    signal: str
    low: float
    high: float
    low_reason: str  # "end of trace", "hole", "not linear"
    high_reason: str


def linear_range(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> tuple:
    """Linear range ``(low, high, low_reason, high_reason)`` of signal ``y`` in DOF ``x``.

    ``x`` are DOF deviations (the working point is 0), ``y`` the signal deviations with NaN
    for missing values.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    lo_x, hi_x = float(np.min(x)), float(np.max(x))
    if not hi_x > lo_x:
        return lo_x, hi_x, "end of trace", "end of trace"
    if bins is None:
        bins = int(np.clip(len(x) // 12, 8, 60))
    edges = np.linspace(lo_x, hi_x, bins + 1)
    index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    total = np.bincount(index, minlength=bins)
    valid = ~np.isnan(y)

    med_x = np.full(bins, np.nan)
    med_y = np.full(bins, np.nan)
    n_valid = np.zeros(bins, int)
    spread = np.full(bins, np.nan)
    for b in range(bins):
        sel = (index == b) & valid
        n_valid[b] = int(sel.sum())
        if n_valid[b]:
            med_x[b] = float(np.median(x[sel]))
            med_y[b] = float(np.median(y[sel]))
            spread[b] = 1.4826 * float(np.median(np.abs(y[sel] - med_y[b])))

    centre = int(np.clip(np.searchsorted(edges, 0.0, side="right") - 1, 0, bins - 1))
    usable = (total >= MIN_BIN_SAMPLES) & (n_valid >= MIN_VALID_SHARE * np.maximum(total, 1))
    sparse = total < MIN_BIN_SAMPLES

    # Seed: the centre bin and its neighbours that have values.
    accepted = [b for b in range(centre - 1, centre + 2) if 0 <= b < bins and usable[b]]
    if len(accepted) < 2:
        return 0.0, 0.0, "hole", "hole"
    noise = float(np.nanmedian(spread[accepted])) if accepted else 0.0

    left, right = min(accepted), max(accepted)
    low_reason = high_reason = "end of trace"
    grow_left = grow_right = True
    while grow_left or grow_right:
        for side in ("left", "right"):
            if side == "left" and grow_left:
                b = left - 1
                if b < 0:
                    grow_left = False
                    continue
                verdict = _judge(b, accepted, med_x, med_y, n_valid, usable, sparse, noise)
                if verdict == "ok":
                    accepted.append(b)
                    left = b
                elif verdict == "skip":
                    left = b
                else:
                    grow_left, low_reason = False, verdict
            elif side == "right" and grow_right:
                b = right + 1
                if b >= bins:
                    grow_right = False
                    continue
                verdict = _judge(b, accepted, med_x, med_y, n_valid, usable, sparse, noise)
                if verdict == "ok":
                    accepted.append(b)
                    right = b
                elif verdict == "skip":
                    right = b
                else:
                    grow_right, high_reason = False, verdict

    inside = np.isin(index, accepted) & valid
    lo, hi = float(x[inside].min()), float(x[inside].max())
    # Bins are coarse: find a kink or a jump to the sample where the bins saw it.
    inner = sorted(accepted)
    if low_reason == "not linear" and len(inner) > 4:
        lo = _refine_edge(x, y, valid, index, inner, med_x, med_y, n_valid, side=-1) or lo
    if high_reason == "not linear" and len(inner) > 4:
        hi = _refine_edge(x, y, valid, index, inner, med_x, med_y, n_valid, side=+1) or hi
    return lo, hi, low_reason, high_reason


def _refine_edge(x, y, valid, index, inner, med_x, med_y, n_valid, side: int):
    """Place the end of the range at the change point of the residuals near the edge.

    The line comes from the accepted bins without the two outermost on this side; the
    residuals of the samples from there to the first rejected bin are fitted with a hinge
    (saturation: a ramp from c on) and with a jump at c (a surface step); the c that
    explains them best ends the range.
    """
    core = inner[:-2] if side > 0 else inner[2:]
    slope, offset = _weighted_line(med_x[core], med_y[core], n_valid[core].astype(float))
    start_bin = core[-1] if side > 0 else core[0]
    stop_bin = inner[-1] + 1 if side > 0 else inner[0] - 1
    lo_bin, hi_bin = sorted((start_bin, stop_bin))
    zone = valid & (index >= lo_bin) & (index <= hi_bin)
    if zone.sum() < 8:
        return None
    xs = x[zone]
    e = y[zone] - (slope * xs + offset)
    u = side * (xs - (med_x[start_bin]))
    order = np.argsort(u)
    u, e, xs = u[order], e[order], xs[order]
    total = float(e @ e)
    best_sse, best_c = total, None
    candidates = np.unique(np.quantile(u, np.linspace(0.05, 0.95, 91)))
    for c in candidates:
        ramp = np.maximum(0.0, u - c)
        hh = float(ramp @ ramp)
        if hh > 0:
            sse = total - float(e @ ramp) ** 2 / hh
            if sse < best_sse:
                best_sse, best_c = sse, c
        after = u >= c
        if after.any():
            sse = total - float(e[after].sum()) ** 2 / int(after.sum())
            if sse < best_sse:
                best_sse, best_c = sse, c
    if best_c is None:
        return None
    before = xs[u < best_c]
    if len(before) == 0:
        return None
    return float(before.max() if side > 0 else before.min())


def _judge(b, accepted, med_x, med_y, n_valid, usable, sparse, noise) -> str:
    if sparse[b]:
        return "skip"  # too few samples to judge: pass over it, neither in nor out
    if not usable[b]:
        return "hole"
    xs, ys = med_x[accepted], med_y[accepted]
    w = n_valid[accepted].astype(float)
    slope, offset = _weighted_line(xs, ys, w)
    predicted = slope * med_x[b] + offset
    span = float(np.max(ys) - np.min(ys))
    # σ of a median of N normal samples ≈ 1.25 σ/√N
    tolerance = NOISE_SIGMAS * 1.2533 * noise / math.sqrt(n_valid[b]) + LINEARITY_SHARE * span
    tolerance = max(tolerance, 1e-12 * max(1.0, abs(predicted)))
    return "ok" if abs(med_y[b] - predicted) <= tolerance else "not linear"


def _weighted_line(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    sw = w.sum()
    mx, my = (w * x).sum() / sw, (w * y).sum() / sw
    sxx = (w * (x - mx) ** 2).sum()
    slope = (w * (x - mx) * (y - my)).sum() / sxx if sxx > 0 else 0.0
    return float(slope), float(my - slope * mx)
