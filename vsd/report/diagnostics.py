"""What is wrong with a trace, in words (thesis 4.2, Fig. 4.2; 6.1): per DOF step and
signal, the irregularities an engineer looks for in the trace diagrams, each with where it
is and what to do about it.

- hole: values missing (the sensor lost the object or left its measuring range)
- step: a jump between neighbouring positions (an edge of the surface)
- outliers: single values far off the line (dirt, reflections)
- saturation: the signal stops following the DOF at one end (a collision, the range end)
- periodic: a periodic ripple along the way (the saw tooth of an outstretched robot)
- hysteresis: forward and backward lines apart (gear play, sample delay; chapter 6)

Pure numerics on a Trace: no plotting here (see ``figures``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.identification.linear_range import resolution
from vsd.robust_scale import MAD_TO_SIGMA
from vsd.trace import NOMINAL, Trace

ADVICE = {
    "hole": "the sensor lost the object or left its measuring range: shrink the training "
    "range of this DOF, or move the sensor so that it sees the part over the whole range",
    "step": "the surface has an edge here: the linear range ends at it; shrink the range or "
    "aim the sensor at a flat part of the surface",
    "outliers": "single values far off: a dirty or reflecting spot; clean the part, or use a "
    "median window for this signal (robust identification copes with a few)",
    "saturation": "the signal stops following the DOF: a collision (the part pushed along) or "
    "the end of the sensor's range; shrink the range of this DOF",
    "periodic": "a periodic ripple along the way: the saw tooth of an outstretched robot or a "
    "vibrating mount; train closer to the robot base, slower, or stiffen the mount",
    "hysteresis": "forward and backward lines apart: gear play and the sample delay; "
    "identify with hysteresis compensation and measure the delay (vsd hysteresis)",
}


@dataclass(frozen=True)
class Finding:
    kind: str  # one of ADVICE
    dof: str
    signal: str
    where: tuple  # (low, high) in DOF units (mm or °)
    size: float  # in signal units: the jump, the gap, the ripple amplitude, h …
    text: str

    @property
    def advice(self) -> str:
        return ADVICE[self.kind]


def diagnose(trace: Trace) -> list[Finding]:
    """Every irregularity of every training step, in trace order."""
    sigma = _noise(trace)
    findings: list[Finding] = []
    for step in trace.steps:
        if step.name == NOMINAL or len(step) < 20:
            continue
        column = trace.dofs.index(step.name)
        rows = np.arange(step.start, step.stop)
        x = trace.r[rows, column] - trace.r0[column]
        t = trace.t[rows]
        for j, signal in enumerate(trace.signals):
            y = trace.s[rows, j] - trace.s0[j] if np.isfinite(trace.s0[j]) else trace.s[rows, j]
            findings += _signal(step.name, signal, t, x, y, sigma[j])
    return findings


def _noise(trace: Trace) -> np.ndarray:
    """Robust σ per signal at standstill (MAD: outliers in the nominal step do not inflate
    it), never below a quarter of its quantisation step nor a small floor."""
    values = trace.s[trace.nominal_rows()] if trace.has_nominal else trace.s
    sigma = np.full(len(trace.signals), np.nan)
    for j in range(len(trace.signals)):
        column = values[:, j][np.isfinite(values[:, j])]
        if len(column) > 2:
            sigma[j] = MAD_TO_SIGMA * np.median(np.abs(column - np.median(column)))
        everything = trace.s[:, j][np.isfinite(trace.s[:, j])]
        q = resolution(np.sort(everything)) if len(everything) > 2 else 0.0
        sigma[j] = np.nanmax([sigma[j], q / 4, 1e-6])
    return sigma


def _signal(dof, signal, t, x, y, sigma) -> list[Finding]:
    out = []
    moving = np.abs(np.gradient(x, t)) > 1e-6 if len(t) > 2 else np.ones(len(x), bool)
    order = np.argsort(x[moving], kind="stable")
    xs, ys = x[moving][order], y[moving][order]
    valid = np.isfinite(ys)
    if len(xs) < 20:
        return out
    out += _holes(dof, signal, xs, valid)
    xv, yv = xs[valid], ys[valid]
    if len(xv) < 20:
        return out
    slope, residual = _robust_line(xv, yv)
    # how much the signal scatters about its line here: a quantised or jittering signal
    # (a profile edge hopping between laser points) scatters more than its standstill σ
    scatter = max(
        MAD_TO_SIGMA * np.median(np.abs(residual - np.median(residual))),
        np.std(residual) / 3,
        sigma,
    )
    out += _steps(dof, signal, xv, yv, scatter)
    out += _outliers(dof, signal, xv, residual, scatter)
    out += _saturation(dof, signal, xv, yv, slope, sigma)
    # a ripple is looked for in one direction of travel: the two directions' offset
    # (hysteresis) would look like one
    v = np.gradient(x, t)
    ahead = (v > 1e-6) & np.isfinite(y)
    saturated = any(f.kind == "saturation" for f in out)  # its bend is no ripple
    if ahead.sum() >= 64 and not saturated:
        order_f = np.argsort(x[ahead], kind="stable")
        xf, yf = x[ahead][order_f], y[ahead][order_f]
        out += _periodic(dof, signal, xf, _robust_line(xf, yf)[1], sigma)
    out += _hysteresis(dof, signal, t, x, y, sigma)
    return out


def _robust_line(x, y):
    """A line through the middle half of the range (the working point's surroundings),
    and every sample's residual from it."""
    lo, hi = np.percentile(x, [25, 75])
    middle = (x >= lo) & (x <= hi)
    if middle.sum() < 5:
        middle = np.ones(len(x), bool)
    slope, intercept = np.polyfit(x[middle], y[middle], 1)
    return slope, y - (slope * x + intercept)


def _runs(mask):
    """(start, stop) index pairs of the True runs."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _holes(dof, signal, xs, valid):
    out = []
    for a, b in _runs(~valid):
        if b - a >= max(3, len(xs) // 100):
            where = (float(xs[a]), float(xs[b - 1]))
            out.append(
                Finding(
                    "hole",
                    dof,
                    signal,
                    where,
                    float(b - a),
                    f"{b - a} values missing at {dof} {where[0]:+.3f} … {where[1]:+.3f}",
                )
            )
    return out


def _steps(dof, signal, x, y, sigma):
    """Jumps between neighbouring positions, far beyond noise and the slope's own change
    (medians of a few samples each side, so single outliers do not count)."""
    k = 5
    if len(y) < 4 * k:
        return []
    left = np.array([np.median(y[i - k : i]) for i in range(k, len(y) - k)])
    right = np.array([np.median(y[i : i + k]) for i in range(k, len(y) - k)])
    jump = right - left
    gap = x[2 * k :] - x[: len(x) - 2 * k]
    usual = np.median(np.abs(jump)) + 1e-12
    q = resolution(np.sort(y))  # a quantised signal moves in steps of its own …
    distinct = np.unique(np.round(y, 9))
    if 1 < len(distinct) < len(y) / 5:  # … also when its levels are not evenly spaced
        q = max(q, float(np.median(np.diff(distinct))))
    big = np.abs(jump) > max(10 * sigma, 10 * usual, 3 * q)
    out = []
    wide = max(2 * k, len(y) // 10)
    for a, b in _runs(big):
        i = a + int(np.argmax(np.abs(jump[a:b])))
        # a step stays: over a wide window the level on the far side is still different
        # (a value hopping to the next laser point and back is no edge)
        c = i + k
        lasting = np.median(y[c : c + wide]) - np.median(y[max(0, c - wide) : c])
        if abs(lasting) < 0.5 * abs(jump[i]):
            continue
        at = float(x[i + k])
        out.append(
            Finding(
                "step",
                dof,
                signal,
                (at, at),
                float(jump[i]),
                f"a jump of {jump[i]:+.3f} at {dof} {at:+.3f} (over {gap[i]:.3f})",
            )
        )
    return out


def _outliers(dof, signal, x, residual, scatter):
    far = np.abs(residual) > 10 * scatter
    isolated = [a for a, b in _runs(far) if b - a <= 2]
    if len(isolated) < 2:
        return []
    where = (float(x[isolated[0]]), float(x[isolated[-1]]))
    return [
        Finding(
            "outliers",
            dof,
            signal,
            where,
            float(np.max(np.abs(residual[far]))),
            f"{len(isolated)} values more than 10σ off the line between "
            f"{dof} {where[0]:+.3f} and {where[1]:+.3f}",
        )
    ]


def _saturation(dof, signal, x, y, slope, sigma):
    """At either end, a stretch where the signal no longer follows: its local slope below
    a fifth of the slope at the working point, over at least a tenth of the range."""
    span = x[-1] - x[0]
    if abs(slope) * span < 20 * sigma:
        return []  # the signal barely depends on this DOF: nothing to saturate
    out = []
    tail = max(10, len(x) // 10)
    for side, part in (("low", slice(0, tail)), ("high", slice(len(x) - tail, len(x)))):
        xe, ye = x[part], y[part]
        if np.ptp(xe) < 0.05 * span:
            continue
        local = np.polyfit(xe, ye, 1)[0]
        if abs(local) < 0.2 * abs(slope):
            where = (float(xe.min()), float(xe.max()))
            out.append(
                Finding(
                    "saturation",
                    dof,
                    signal,
                    where,
                    float(np.ptp(ye)),
                    f"flat ({local:+.3f} per unit against {slope:+.3f}) at the {side} end, "
                    f"{dof} {where[0]:+.3f} … {where[1]:+.3f}",
                )
            )
    return out


def _periodic(dof, signal, x, residual, sigma):
    """A dominant ripple in the residual along the position (resampled evenly)."""
    if len(x) < 64 or np.ptp(x) <= 0:
        return []
    grid = np.linspace(x[0], x[-1], 256)
    unique, index = np.unique(x, return_index=True)
    r = np.interp(grid, unique, residual[index])
    r = r - np.polyval(np.polyfit(grid, r, 2), grid)  # no slow bend
    spectrum = np.abs(np.fft.rfft(r * np.hanning(len(r)))) / len(r) * 4
    spectrum[:4] = 0.0  # wavelengths of a third of the range or more: bends, not ripples
    peak = int(np.argmax(spectrum))
    amplitude = float(spectrum[peak])
    share = spectrum[peak] ** 2 / max(np.sum(spectrum**2), 1e-30)
    if amplitude < 6 * sigma or share < 0.2:
        return []
    period = float((grid[-1] - grid[0]) / peak)
    return [
        Finding(
            "periodic",
            dof,
            signal,
            (float(x[0]), float(x[-1])),
            amplitude,
            f"a ripple of ±{amplitude:.4f} every {period:.3f} along {dof}",
        )
    ]


def _hysteresis(dof, signal, t, x, y, sigma):
    """Forward against backward samples: the intercepts of lines with one common slope."""
    v = np.gradient(x, t)
    speed = np.median(np.abs(v[np.abs(v) > 1e-6])) if np.any(np.abs(v) > 1e-6) else 0.0
    steady = (np.abs(np.abs(v) - speed) < 0.2 * speed) & np.isfinite(y)
    forward, backward = steady & (v > 0), steady & (v < 0)
    if forward.sum() < 10 or backward.sum() < 10:
        return []
    design = np.column_stack([x[steady], forward[steady], backward[steady]]).astype(float)
    (_, hf, hb), *_ = np.linalg.lstsq(design, y[steady], rcond=None)
    h = (hf - hb) / 2
    if abs(h) < 8 * sigma:
        return []
    return [
        Finding(
            "hysteresis",
            dof,
            signal,
            (float(x.min()), float(x.max())),
            float(h),
            f"forward and backward lines {2 * abs(h):.4f} apart (h = {h:+.4f})",
        )
    ]
