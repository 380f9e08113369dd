"""Automatic linear range of a DOF (thesis 4.2, Fig. 4.2).

Training runs over an extended range; each signal is linear in the DOF only around the
working point. Outside, one of the failure modes of Fig. 4.2 ends it: a step (a jump in
the surface), a hole (the sensor left its measuring range), saturation (a collision), or
outliers. For each signal we bin the samples along the DOF, start from the bins around
the working point and grow outwards while each next bin's median lies on the line fitted
so far and has enough valid values (a bin's median value at the median position of the
samples it comes from). Bin medians make single outliers harmless. The DOF's
range is the intersection over the signals that carry the DOF (:func:`carried`): a signal
that hardly moves with a DOF says nothing about where that DOF stops being linear.

Speed: per DOF step, the noise figures of every signal come first (they decide which
signals are followed); one sort of the followed signals (a partition per bin when bins
are big) gives all their bin medians; the growth then advances all followed (step,
signal) pairs together, one bin per side and round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.robust_scale import MAD_TO_SIGMA

MIN_BIN_SAMPLES = 3  # a bin with fewer samples carries no evidence either way
MIN_VALID_SHARE = 0.5  # a bin with more missing values than this is a hole
NOISE_SIGMAS = 6.0  # a bin median this many of its own σ off the line is not linear
LINEARITY_SHARE = 0.01  # … or this share of the signal's span over the whole step
# A signal carries a DOF when its change over that DOF's step is at least this share of
# its largest change over any trained step, and this many σ of its noise.
CARRY_SHARE = 0.1
CARRY_SIGMAS = 6.0

_BIG_BIN = 64  # samples per bin from which medians come from a partition per bin
_DIFFERENCES = 20_000  # neighbour differences enough for a noise figure

REASONS = ("end of trace", "hole", "not linear")
_END, _HOLE, _NOT_LINEAR = 0, 1, 2
_OUTSIDE, _SPARSE, _HOLE_BIN, _JUDGE = 0, 1, 2, 3  # what a bin is to the growth


@dataclass(frozen=True)
class SignalRange:
    """Where one signal is linear in one DOF, and why it ends there."""

    signal: str
    low: float
    high: float
    low_reason: str  # "end of trace", "hole", "not linear"
    high_reason: str
    carries: bool = True  # False: the signal hardly moves with the DOF and limits nothing


@dataclass(frozen=True)
class StepRanges:
    """The ranges of every signal in one DOF step, and how much each signal moves."""

    ranges: list[tuple]  # (low, high, low_reason, high_reason) per signal
    change: np.ndarray  # |slope| × trained span, per signal
    sigma: np.ndarray  # noise σ from neighbouring samples, per signal
    carries: np.ndarray  # bool per signal: followed (it carries the DOF)


def linear_range(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> tuple:
    """Linear range ``(low, high, low_reason, high_reason)`` of signal ``y`` in DOF ``x``.

    ``x`` are DOF deviations (the working point is 0), ``y`` the signal deviations with NaN
    for missing values.
    """
    return linear_ranges(x, np.asarray(y, float)[:, None], bins)[0]


def linear_ranges(x: np.ndarray, Y: np.ndarray, bins: int | None = None) -> list[tuple]:
    """:func:`linear_range` for every column of Y, sharing the binning along x."""
    return step_ranges([(x, Y)], bins)[0].ranges


def carried(changes: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """Which signal carries which DOF (m×n, from the m steps' changes and noise σ)."""
    changes = np.nan_to_num(np.asarray(changes, float))
    largest = changes.max(axis=0, keepdims=True)
    enough = changes >= CARRY_SIGMAS * np.nan_to_num(np.asarray(sigmas, float))
    return (changes >= CARRY_SHARE * largest) & enough & (changes > 0)


def step_ranges(
    steps: list[tuple[np.ndarray, np.ndarray]], bins=None, carries: np.ndarray | None = None
) -> list[StepRanges]:
    """The ranges of every column of Y in every ``(x, Y)`` step. Only the signals that
    carry a step's DOF (``carries``, m×n; :func:`carried` of the steps when not given)
    are followed: the others get the whole trained range and limit nothing."""
    figures = [
        _Bins(np.asarray(x, float), np.asarray(Y, float), bins, noise=False) for x, Y in steps
    ]
    for f, sigma in zip(figures, _step_sigmas(figures), strict=True):
        f._noise_figures(f.Yt, f.valid, f.xs, sigma)
    if carries is None:
        carries = carried(
            np.array([f.change for f in figures]), np.array([f.sigma for f in figures])
        )
    followed = [
        np.flatnonzero(c) if f.spread else np.empty(0, int)
        for f, c in zip(figures, carries, strict=True)
    ]
    whole_step = [(f.n, f.sigma) for f in figures]  # binning narrows these to the followed
    for f, columns in zip(figures, followed, strict=True):
        if len(columns):
            f.bin_columns(columns)
    grown = iter(_grow_all([f for f, c in zip(figures, followed, strict=True) if len(c)]))
    out = []
    for f, columns, carry, (n, sigma) in zip(figures, followed, carries, whole_step, strict=True):
        whole = (f.lo_x, f.hi_x, REASONS[_END], REASONS[_END])
        ranges = [whole] * n
        if len(columns):
            for j, found in zip(columns, next(grown), strict=True):
                ranges[j] = found
        out.append(StepRanges(ranges, f.change, sigma, np.asarray(carry, bool)))
    return out


class _Bins:
    """One step: every signal's noise figures, then (:meth:`bin_columns`) the bin medians
    of the signals that are followed."""

    def __init__(self, x: np.ndarray, Y: np.ndarray, bins: int | None, noise: bool = True):
        self.n = Y.shape[1]
        self.lo_x, self.hi_x = float(np.min(x)), float(np.max(x))
        self.spread = self.hi_x > self.lo_x
        order = np.argsort(x, kind="stable")
        self.xs = xs = x[order]
        Yt = np.ascontiguousarray(Y[order].T)  # n × k, sorted along the DOF
        self.valid = valid = ~np.isnan(Yt)
        self.bins = bins
        self.Yt = Yt
        if noise:  # else the caller computes them (for several steps at once)
            self._noise_figures(Yt, valid, xs)

    def bin_columns(self, columns: np.ndarray) -> None:
        """Bin medians of the given signals only; from here on, row j of every per-signal
        array is signal ``columns[j]``."""
        xs = x = self.xs
        bins = self.bins
        self.n = len(columns)
        self.Yt = Yt = self.Yt[columns]
        self.valid = valid = self.valid[columns]
        self.sigma = self.sigma[columns]
        complete = bool(valid.all())
        bins = min(max(len(x) // 20, 8), 60) if bins is None else int(bins)
        # big bins of complete signals: a partition per bin beats one sort of everything
        by_bin_median = complete and len(x) >= _BIG_BIN * bins
        by_value = None if by_bin_median else np.argsort(Yt, axis=1)  # missing values last
        # the sorted values, from that sort when there is one (NaN last either way)
        ascending = np.sort(Yt, axis=1) if by_value is None else np.take_along_axis(Yt, by_value, 1)
        self._tolerance_figures(Yt, valid, ascending)
        self.edges = edges = np.linspace(self.lo_x, self.hi_x, bins + 1)
        # np.clip costs more than the search itself on arrays this small
        index = np.minimum(np.maximum(np.searchsorted(edges, xs, side="right") - 1, 0), bins - 1)
        self.total = total = np.bincount(index, minlength=bins)
        self.bounds = bounds = np.concatenate([[0], np.cumsum(total)])
        centre = int(np.searchsorted(edges, 0.0, side="right")) - 1
        self.centre = min(max(centre, 0), bins - 1)
        full = total > 0
        starts = bounds[:-1][full]
        first = bounds[:-1] + (total - 1) // 2
        second = bounds[:-1] + total // 2
        # each bin's median position, of the samples its median value comes from
        if complete:
            med_x = np.full(bins, np.nan)
            med_x[full] = 0.5 * (xs[first[full]] + xs[second[full]])
            self.med_x = np.broadcast_to(med_x, (self.n, bins))
            n_valid = np.broadcast_to(total, (self.n, bins)).copy()
        else:
            n_valid = np.zeros((self.n, bins), int)
            n_valid[:, full] = np.add.reduceat(valid.astype(np.int32), starts, axis=1)
            self.med_x = _valid_x_medians(xs, valid, bounds, n_valid)
        self.n_valid = n_valid
        # values sorted within each bin, missing values last: argsort by value, then a
        # stable sort by bin (a radix sort on small integers); only the middle two of
        # each bin are looked up
        last = len(xs) - 1
        med = np.zeros((self.n, bins))
        if by_value is None:
            for b in np.flatnonzero(full):
                med[:, b] = np.median(Yt[:, bounds[b] : bounds[b + 1]], axis=1)
        else:
            by_bin = np.argsort(index.astype(np.int16)[by_value], axis=1, kind="stable")
            for middle in (np.maximum(n_valid - 1, 0) // 2, n_valid // 2):
                where = np.minimum(bounds[:-1] + middle, last)
                source = np.take_along_axis(by_value, np.take_along_axis(by_bin, where, 1), 1)
                med += 0.5 * np.take_along_axis(Yt, source, 1)
        self.med_y = np.where(n_valid > 0, med, np.nan)
        # where each bin's valid samples start and end along the DOF, per signal
        if complete:
            self.first_valid = np.broadcast_to(np.minimum(bounds[:-1], last), (self.n, bins))
            self.last_valid = np.broadcast_to(np.maximum(bounds[1:] - 1, 0), (self.n, bins))
        else:
            positions = np.arange(len(xs))
            self.first_valid = np.full((self.n, bins), last)
            self.last_valid = np.zeros((self.n, bins), int)
            self.first_valid[:, full] = np.minimum.reduceat(
                np.where(valid, positions, last), starts, axis=1
            )
            self.last_valid[:, full] = np.maximum.reduceat(
                np.where(valid, positions, 0), starts, axis=1
            )
        self.index = index

    def _noise_figures(self, Yt, valid, xs, sigma: np.ndarray | None = None) -> None:
        """Noise σ (unless given) and change of every signal: what decides which signals
        are followed."""
        n = self.n
        complete = valid.all(axis=1)
        if sigma is not None:
            self.sigma = sigma
        else:
            self.sigma = np.zeros(n)
            if complete.any() and Yt.shape[1] >= 3:
                self.sigma[complete] = _noise_rows(Yt[complete])
            for j in np.flatnonzero(~complete | (Yt.shape[1] < 3)):
                self.sigma[j] = _noise(Yt[j, valid[j]])
        if complete.all():
            sxx = np.full(n, float(xs @ xs))
            sxy = Yt @ xs
        else:
            xx = np.where(valid, xs, 0.0)
            sxx = (xx * xx).sum(axis=1)
            sxy = (xx * np.where(valid, Yt, 0.0)).sum(axis=1)
        # the slope through the working point over the valid samples, times the span
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(sxx > 0, sxy / np.where(sxx > 0, sxx, 1.0), 0.0)
        self.change = np.abs(slope) * (self.hi_x - self.lo_x)

    def _tolerance_figures(self, Yt, valid, ascending) -> None:
        """Quantisation step and 2 … 98 % span of the followed signals (the tolerance)."""
        self.resolution = np.zeros(len(Yt))
        complete = valid.all(axis=1)
        if complete.any() and Yt.shape[1] >= 3:
            self.resolution[complete] = _resolution_rows(Yt[complete])
        for j in np.flatnonzero(~complete | (Yt.shape[1] < 3)):
            self.resolution[j] = resolution(Yt[j, valid[j]])
        count = valid.sum(axis=1)
        low, high = _percentile(ascending, count, np.array([[0.02], [0.98]]))
        self.span = np.where(count > 0, high - low, 0.0)


def _step_sigmas(figures: list[_Bins]) -> list[np.ndarray | None]:
    """The noise σ of every signal of each step without missing values, in one pass per
    sample count for all such steps (row by row the figures of one step at a time); None
    for the other steps."""
    out: list[np.ndarray | None] = [None] * len(figures)
    by_length: dict[int, list[int]] = {}
    for i, f in enumerate(figures):
        if f.Yt.shape[1] >= 3 and f.valid.all():
            by_length.setdefault(f.Yt.shape[1], []).append(i)
    for members in by_length.values():
        sigma = _noise_rows(np.concatenate([figures[i].Yt for i in members]))
        ends = np.cumsum([figures[i].n for i in members])
        for i, end in zip(members, ends, strict=True):
            out[i] = sigma[end - figures[i].n : end].copy()
    return out


def _grow_all(steps: list[_Bins]) -> list[list[tuple]]:
    """Grow every (step, signal) pair outwards from the bins around its working point.

    Each round, every pair still growing on a side looks at the next bin there: a sparse
    bin is passed over, a bin with too few valid values is a hole, a bin whose median is
    off the line fitted to the bins accepted so far ends the range as not linear."""
    if not steps:
        return []
    width = max(len(b.total) for b in steps)
    lanes = sum(b.n for b in steps)

    def pad(values, fill):
        out = np.full((lanes, width), fill, dtype=np.asarray(fill).dtype)
        row = 0
        for b, v in zip(steps, values, strict=True):
            out[row : row + b.n, : v.shape[-1]] = v
            row += b.n
        return out

    med_x = pad([b.med_x for b in steps], np.nan)
    med_y = pad([b.med_y for b in steps], np.nan)
    n_valid = pad([b.n_valid for b in steps], 0)
    total = pad([np.broadcast_to(b.total, (b.n, len(b.total))) for b in steps], 0)
    inside = pad([np.ones((b.n, len(b.total)), bool) for b in steps], False)
    sigma = np.concatenate([b.sigma for b in steps])
    res = np.concatenate([b.resolution for b in steps])
    span = np.concatenate([b.span for b in steps])
    centre = np.concatenate([np.full(b.n, b.centre) for b in steps])

    usable = (
        inside & (total >= MIN_BIN_SAMPLES) & (n_valid >= MIN_VALID_SHARE * np.maximum(total, 1))
    )
    sparse = inside & (total < MIN_BIN_SAMPLES)
    # what the growth meets in each bin; a column of "outside" pads either end
    kind = np.full((lanes, width + 2), _OUTSIDE, np.int8)
    kind[:, 1:-1] = np.where(sparse, _SPARSE, np.where(usable, _JUDGE, _HOLE_BIN))
    kind[:, 1:-1][~inside] = _OUTSIDE
    # σ of a median of N normal samples ≈ 1.25 σ/√N; quantisation does not average out
    with np.errstate(divide="ignore", invalid="ignore"):
        tolerance = NOISE_SIGMAS * 1.2533 * sigma[:, None] / np.sqrt(n_valid)
    tolerance = tolerance + res[:, None] + LINEARITY_SHARE * span[:, None]
    weight = n_valid.astype(float)

    lane = np.arange(lanes)
    seeds = np.zeros((lanes, width), bool)
    for offset in (-1, 0, 1):
        b = centre + offset
        ok = (b >= 0) & (b < width)
        bb = np.minimum(np.maximum(b, 0), width - 1)
        seeds[lane, bb] |= ok & usable[lane, bb]
    seeded = seeds.sum(axis=1) >= 2
    seeds[~seeded] = False
    w = np.where(seeds, weight, 0.0)
    x_, y_ = np.nan_to_num(med_x), np.nan_to_num(med_y)
    sw, sx, sy = w.sum(1), (w * x_).sum(1), (w * y_).sum(1)
    sxx, sxy = (w * x_ * x_).sum(1), (w * x_ * y_).sum(1)
    columns = np.arange(width)
    edge = {
        -1: np.where(seeds, columns, width).min(axis=1),
        +1: np.where(seeds, columns, -1).max(axis=1),
    }
    growing = {-1: seeded.copy(), +1: seeded.copy()}

    def flat(values, fill):  # padded like ``kind``, flattened for one gather per round
        out = np.full((lanes, width + 2), fill)
        out[:, 1:-1] = np.nan_to_num(values, nan=fill)
        return out.ravel()

    flat_kind = kind.ravel()
    # x, y, tolerance and weight of every bin: one gather a round
    table = np.stack([flat(med_x, 0.0), flat(med_y, 0.0), flat(tolerance, 0.0), flat(weight, 0.0)])
    # the floor 1e-12·|prediction| of a tolerance only matters for a signal that does not
    # move at all (or a prediction far beyond every median, which is off the line anyway)
    judged = kind[:, 1:-1] == _JUDGE
    scale = float(np.abs(np.where(judged, med_y, 0.0)).max(initial=0.0))
    smallest = float(np.where(judged, tolerance, np.inf).min(initial=np.inf))
    floor = not smallest > 1e-12 * max(1.0, 10.0 * scale)
    row_start = lane * (width + 2) + 1  # the flat index of bin 0 of each lane
    # per side, the flat index of the next bin to look at; what kind of bin each index is
    front = {side: row_start + edge[side] + side for side in (-1, +1)}
    flat_judge, flat_sparse = flat_kind == _JUDGE, flat_kind == _SPARSE
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        grew = True
        while grew:  # rounds until neither side of any lane grows
            grew = False
            for side in (-1, +1):
                g = growing[side]
                if not g.any():
                    continue
                grew = True
                at = front[side]
                xb, yb, tol, wb = table[:, at]
                mx, my = sx / sw, sy / sw
                sxx_c = sxx - sw * mx * mx
                slope = np.where(sxx_c > 1e-300, (sxy - sw * mx * my) / sxx_c, 0.0)
                predicted = my + slope * (xb - mx)
                if floor:
                    tol = np.maximum(tol, 1e-12 * np.maximum(1.0, np.abs(predicted)))
                on = g & flat_judge[at] & (np.abs(yb - predicted) <= tol)
                moving = on | (g & flat_sparse[at])
                front[side] = at + side * moving
                wb = on * wb
                wx = wb * xb
                sw, sx, sy = sw + wb, sx + wx, sy + wb * yb
                sxx, sxy = sxx + wx * xb, sxy + wx * yb
                growing[side] = moving
    edge = {side: front[side] - row_start - side for side in (-1, +1)}
    # why each side stopped: the bin beyond its edge ended it
    reason = {}
    for side in (-1, +1):
        met = flat_kind[row_start + edge[side] + side]
        reason[side] = np.select([met == _HOLE_BIN, met == _JUDGE], [_HOLE, _NOT_LINEAR], _END)
    between = (columns >= edge[-1][:, None]) & (columns <= edge[+1][:, None])
    accepted = between & (kind[:, 1:-1] == _JUDGE) & seeded[:, None]

    # the first and last accepted bin of every lane, and where their valid samples lie
    count = accepted.sum(axis=1)
    first_bin = accepted.argmax(axis=1)
    last_bin = width - 1 - accepted[:, ::-1].argmax(axis=1)
    results: list[list[tuple]] = []
    row = 0
    for b in steps:
        lanes_b = slice(row, row + b.n)
        rows_b = np.arange(b.n)
        first_bin_b = np.minimum(first_bin[lanes_b], len(b.total) - 1)
        last_bin_b = np.minimum(last_bin[lanes_b], len(b.total) - 1)
        lows = b.xs[b.first_valid[rows_b, first_bin_b]].tolist()
        highs = b.xs[b.last_valid[rows_b, last_bin_b]].tolist()
        low_why, high_why = reason[-1][lanes_b].tolist(), reason[+1][lanes_b].tolist()
        found = []
        for j in range(b.n):
            if not seeded[row + j]:
                found.append((0.0, 0.0, REASONS[_HOLE], REASONS[_HOLE]))
                continue
            lo, hi = lows[j], highs[j]
            if count[row + j] > 4 and _NOT_LINEAR in (low_why[j], high_why[j]):
                inner = np.flatnonzero(accepted[row + j])
                if low_why[j] == _NOT_LINEAR:
                    refined = _refine_edge(b, j, inner, side=-1)
                    lo = lo if refined is None else refined
                if high_why[j] == _NOT_LINEAR:
                    refined = _refine_edge(b, j, inner, side=+1)
                    hi = hi if refined is None else refined
            found.append((lo, hi, REASONS[low_why[j]], REASONS[high_why[j]]))
        results.append(found)
        row += b.n
    return results


def _refine_edge(b: _Bins, j: int, inner: np.ndarray, side: int):
    """Place the end of the range at the change point of the residuals near the edge.

    The line comes from the accepted bins without the two outermost on this side; the
    residuals of the samples from there to the first rejected bin are fitted with a hinge
    (saturation: a ramp from c on) and with a jump at c (a surface step); the c that
    explains them best ends the range.
    """
    core = inner[:-2] if side > 0 else inner[2:]
    w = b.n_valid[j, core].astype(float)
    x_, y_ = b.med_x[j, core], b.med_y[j, core]
    sw = w.sum()
    mx, my = (w * x_).sum() / sw, (w * y_).sum() / sw
    sxx = (w * x_ * x_).sum() - sw * mx * mx
    slope = ((w * x_ * y_).sum() - sw * mx * my) / sxx if sxx > 1e-300 else 0.0
    start_bin = int(core[-1] if side > 0 else core[0])
    stop_bin = int(inner[-1] + 1 if side > 0 else inner[0] - 1)
    lo_bin, hi_bin = sorted((start_bin, stop_bin))
    part = slice(b.bounds[lo_bin], b.bounds[hi_bin + 1])
    keep = b.valid[j, part]
    if keep.sum() < 8:
        return None
    xs = b.xs[part][keep]
    e = b.Yt[j, part][keep] - (my + slope * (xs - mx))
    u = side * (xs - b.med_x[j, start_bin])
    order = np.argsort(u, kind="stable")
    u, e, xs = u[order], e[order], xs[order]
    total = float(e @ e)
    candidates = np.unique(np.quantile(u, np.linspace(0.05, 0.95, 91)))
    ramp = np.maximum(0.0, u[None, :] - candidates[:, None])
    hh = np.einsum("ij,ij->i", ramp, ramp)
    he = ramp @ e
    with np.errstate(divide="ignore", invalid="ignore"):
        sse_ramp = np.where(hh > 0, total - he**2 / np.where(hh > 0, hh, 1.0), np.inf)
    after = len(u) - np.searchsorted(u, candidates, side="left")
    tail = np.concatenate([np.cumsum(e[::-1])[::-1], [0.0]])
    tail_sum = tail[len(u) - after]
    sse_jump = np.where(after > 0, total - tail_sum**2 / np.maximum(after, 1), np.inf)
    # the candidates in order, a hinge before a jump: the first strict improvement wins
    sse = np.column_stack([sse_ramp, sse_jump]).ravel()
    best = int(np.argmin(sse))
    if not sse[best] < total:
        return None
    best_c = candidates[best // 2]
    before = xs[u < best_c]
    if len(before) == 0:
        return None
    return float(before.max() if side > 0 else before.min())


def _valid_x_medians(
    xs: np.ndarray, valid: np.ndarray, bounds: np.ndarray, n_valid: np.ndarray
) -> np.ndarray:
    """n×bins: the median DOF position of each bin's valid samples of each signal. A bin
    median of the values pairs with where those values were taken: where a signal is
    missing in part of a bin (its edge lost near the working point), the median of all
    the bin's positions is elsewhere, and the bin looks off the line by slope × that."""
    out = np.full(n_valid.shape, np.nan)
    # before[j, p]: valid samples of signal j among the first p (xs sorted along the DOF)
    before = np.concatenate([np.zeros((len(valid), 1), int), np.cumsum(valid, axis=1)], axis=1)
    has = n_valid > 0
    for j in range(len(valid)):
        start = before[j, bounds[:-1]]
        middle = []
        for rank in ((n_valid[j] - 1) // 2, n_valid[j] // 2):  # the two middle valid ones
            position = np.searchsorted(before[j], start + rank + 1, side="left") - 1
            middle.append(xs[np.minimum(np.maximum(position, 0), len(xs) - 1)])
        out[j, has[j]] = 0.5 * (middle[0] + middle[1])[has[j]]
    return out


def _percentile(ascending: np.ndarray, count: np.ndarray, q) -> np.ndarray:
    """Per row, the q-quantile of the first ``count`` values of rows sorted ascending, as
    numpy's default (linear) percentile computes it; one gather instead of a partition.
    ``q`` a number, or a column of them (one row of results per q)."""
    virtual = count * q + (1.0 + q * (1.0 - 1.0 - 1.0)) - 1.0
    last = np.maximum(count - 1, 0)
    below = np.minimum(np.maximum(np.floor(virtual).astype(int), 0), last)
    above = np.minimum(below + 1, last)
    t = virtual - np.floor(virtual)
    rows = np.arange(len(ascending))
    a, b = ascending[rows, below], ascending[rows, above]
    diff = b - a
    return np.where(t >= 0.5, b - diff * (1.0 - t), a + diff * t)


def _noise(y_sorted: np.ndarray) -> float:
    """σ of a signal from the differences of neighbours along the DOF (values sorted by
    the DOF): robust against outliers, steps and the slope itself."""
    if len(y_sorted) < 3:
        return 0.0
    return float(_noise_rows(y_sorted[None, :])[0])


def _neighbour_differences(rows: np.ndarray) -> np.ndarray:
    """Differences of neighbours along each row; every k-th of them beyond 20,000
    (plenty for a σ estimate or a share of equal neighbours)."""
    count = rows.shape[1] - 1
    if count <= _DIFFERENCES:
        return np.diff(rows, axis=1)
    step = count // _DIFFERENCES
    return rows[:, 1 : count + 1 : step] - rows[:, 0:count:step]


def _noise_rows(rows: np.ndarray) -> np.ndarray:
    """:func:`_noise` of every row (all values present)."""
    d = _neighbour_differences(rows)
    centre = _row_medians(d)
    np.subtract(d, centre[:, None], out=d)
    np.abs(d, out=d)
    return MAD_TO_SIGMA * _row_medians(d) / np.sqrt(2.0)


def _row_medians(values: np.ndarray) -> np.ndarray:
    """np.median along rows by one partition (its general machinery costs more here)."""
    k = values.shape[1]
    part = np.partition(values, k // 2, axis=1)  # one k-th: numpy's several are slow
    upper = part[:, k // 2]
    lower = upper if k % 2 else part[:, : k // 2].max(axis=1)
    return 0.5 * (lower + upper)


def _resolution_rows(rows: np.ndarray) -> np.ndarray:
    """:func:`resolution` of every row (all values present); most signals are not
    quantised, which one comparison per value shows."""
    d = np.abs(_neighbour_differences(rows))
    scale = np.maximum(1.0, np.maximum(rows.max(axis=1), -rows.min(axis=1)))
    quantised = (d <= 1e-9 * scale[:, None]).sum(axis=1) >= d.shape[1] / 2
    out = np.zeros(len(rows))
    for j in np.flatnonzero(quantised):
        out[j] = resolution(rows[j])
    return out


def resolution(y_sorted: np.ndarray) -> float:
    """The step of a quantised signal (most neighbours equal: a profile edge that jumps
    from laser point to laser point, a noise-free simulation), else 0. A bin median of such
    a signal can miss the line by up to a step however many samples the bin has."""
    d = np.abs(np.diff(y_sorted))
    if len(d) < 2:
        return 0.0
    equal = d <= 1e-9 * max(1.0, float(np.max(np.abs(y_sorted))))
    if equal.sum() < len(d) / 2:
        return 0.0
    return float(np.percentile(d[~equal], 95)) if (~equal).any() else 0.0
