"""Evaluations of a laser stripe profile (x, z in mm, NaN where the sensor saw nothing)."""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np

from vsd.robust_scale import MAD_TO_SIGMA


@dataclass(frozen=True)
class StepEdge:
    """Where a profile steps: the edge's x (the outermost point of the plateau nearer to the
    sensor: the real corner, whereas the far side's first point depends on the viewing angle)
    and the median z of the near and the far plateau."""

    x: float
    near_z: float  # the plateau closer to the sensor (smaller z)
    far_z: float

    @property
    def height(self) -> float:
        return self.far_z - self.near_z


NO_EDGE = StepEdge(np.nan, np.nan, np.nan)


def step_edge(x, z, min_step: float = 1.0, plateau: float = 5.0, window: int = 10) -> StepEdge:
    """A step between two plateaus at least ``min_step`` mm apart. Points are split at half
    height (laser spots on the step's wall fall on either side); the edge is where the split
    changes with the clearest contrast over ``window`` points either side, and the plateaus
    are the medians within ``plateau`` mm of it. NO_EDGE (NaN) when there is no such step."""
    xs, zs, grid = _valid_on_grid(x, z)
    found = _find_step(xs, zs, min_step, plateau, window, grid)
    return NO_EDGE if found is None else StepEdge(*found[0])


def _find_step(xs, zs, min_step, plateau, window, grid=None):
    """((x, near z, far z) of the StepEdge, index of the corner spot, (start, stop) of the
    points within ``plateau`` of it: a slice, since the points are sorted by x, and their
    z in order) on sorted valid points, or None. ``grid``: what is kept of their x."""
    if len(xs) < 4:
        return None
    low, high = _percentiles(zs, 0.02, 0.98)  # a plateau may be a small part of the view
    if high - low < min_step:
        return None
    near = zs < (low + high) / 2
    changes = (near[1:] != near[:-1]).nonzero()[0]
    if not len(changes):
        return None

    if len(changes) == 1:
        i = int(changes[0])
    else:  # the change with the clearest contrast of the medians either side (the first)
        i = int(changes[_clearest_change(zs, changes, window)])
    corner = i if near[i] else i + 1
    # the zone depends on x alone: kept for the grid (up to a bound on the kept entries)
    zone = None if grid is None else grid.get(("zone", corner, plateau))
    if zone is None:
        zone = _within(xs, corner, plateau)
        if grid is not None and len(grid) < _GRID_ENTRIES:
            grid["zone", corner, plateau] = zone
    start, stop = zone
    # the zone's z in order: its near points (z < the half height) are the first ones, the
    # far points the rest, so both medians are read off one sort of the zone
    ordered = np.sort(zs[start:stop])
    count = int(ordered.searchsorted((low + high) / 2))  # as near: z < the half height
    if not 0 < count < len(ordered):
        return None
    near_z, far_z = _sorted_median(ordered, 0, count), _sorted_median(ordered, count, len(ordered))
    if far_z - near_z < min_step:
        return None
    return (float(xs[corner]), near_z, far_z), corner, (start, stop), ordered


def _sorted_median(ordered: np.ndarray, start: int, stop: int) -> float:
    """The median (as :func:`_median` computes it) of ``ordered[start:stop]``, sorted."""
    k = (start + stop) // 2
    if (stop - start) % 2:
        return float(ordered[k])
    return float((ordered[k - 1] + ordered[k]) / 2)


def _within(xs: np.ndarray, k: int, distance: float) -> tuple[int, int]:
    """(start, stop): the points with ``abs(xs − xs[k]) <= distance``, as that comparison
    decides it, rounding and all. On sorted points they are one run around ``k``
    (``xs − xs[k]`` grows with ``xs``): found by bisection, corrected by a step or two
    where the bisection's ``xs[k] ± distance`` rounds the other way."""
    centre = float(xs[k])

    def close(j: int) -> bool:
        return abs(float(xs[j]) - centre) <= distance

    start = min(int(xs.searchsorted(centre - distance, "left")), k)
    while start > 0 and close(start - 1):
        start -= 1
    while start < k and not close(start):
        start += 1
    stop = max(int(xs.searchsorted(centre + distance, "right")), k + 1)
    while stop < len(xs) and close(stop):
        stop += 1
    while stop > k + 1 and not close(stop - 1):
        stop -= 1
    return start, stop


def _clearest_change(zs: np.ndarray, changes: np.ndarray, width: int) -> int:
    """Which of the changes has the clearest contrast between the medians of the ``width``
    points up to it and the ``width`` after it (fewer where the profile ends); the first
    of equals, as np.argmax. Two or three changes (a step and a spike) are cheaper in
    plain Python: each numpy call on arrays this small costs more than sorting ten floats;
    more, away from the profile's ends, by one gather and one sort of all windows."""
    count = len(changes)
    if count > 3 and changes[0] + 1 >= width and changes[-1] + width < len(zs):
        windows = zs[changes[:, None] + _offsets(width)].reshape(count, 2, width)
        windows.sort(axis=2)  # each change's window before it, then after it
        k = width // 2
        medians = windows[:, :, k] if width % 2 else windows[:, :, k - 1] + windows[:, :, k]
        if not width % 2:
            medians /= 2
        return int(np.abs(medians[:, 0] - medians[:, 1]).argmax())  # NaN: the first
    if count > FEW_CHANGES:
        medians = _window_medians(zs, changes, width)
        return int(np.argmax(np.abs(medians[:count] - medians[count:])))
    best, clearest = 0, -1.0
    for j, c in enumerate(changes.tolist()):
        first = c + 1 - width if c + 1 > width else 0
        around = zs[first : c + 1 + width].tolist()  # both windows in one conversion
        cut = c + 1 - first
        before, after = sorted(around[:cut]), sorted(around[cut:])
        k, h = cut // 2, (len(around) - cut) // 2  # _list_median's, inline (calls cost)
        before = before[k] if cut % 2 else (before[k - 1] + before[k]) / 2
        after = after[h] if (len(around) - cut) % 2 else (after[h - 1] + after[h]) / 2
        contrast = abs(before - after)
        if contrast != contrast:  # NaN (medians beyond float's range): argmax's first NaN
            return j
        if contrast > clearest:
            best, clearest = j, contrast
    return best


def _window_medians(zs: np.ndarray, changes: np.ndarray, width: int) -> np.ndarray:
    """The medians (as :func:`_list_median` computes them) of the ``width`` points up to
    each change, then of the ``width`` points after each, fewer where the profile ends:
    one gather from the profile padded with NaN, one sort (NaN sorts last)."""
    padding = np.full(width, np.nan)
    padded = np.concatenate((padding, zs, padding))
    starts = np.concatenate((changes + 1, changes + 1 + width))  # in the padded profile
    windows = padded[starts[:, None] + np.arange(width)]
    windows.sort(axis=1)
    count = np.concatenate(
        (np.minimum(changes + 1, width), np.minimum(len(zs) - 1 - changes, width))
    )
    rows, half = np.arange(len(starts)), count // 2
    upper = windows[rows, half]
    lower = np.where(count % 2 == 1, upper, windows[rows, np.maximum(half - 1, 0)])
    return (lower + upper) / 2


FEW_CHANGES = 16


@functools.lru_cache(maxsize=4)
def _offsets(width: int) -> np.ndarray:
    """A change's ``width`` points up to it and ``width`` after it, as offsets."""
    out = np.arange(1 - width, width + 1)
    out.flags.writeable = False
    return out


def _list_median(ordered: list[float]) -> float:
    """The median of a sorted list, as :func:`_median` computes it."""
    k = len(ordered) // 2
    return ordered[k] if len(ordered) % 2 else (ordered[k - 1] + ordered[k]) / 2


def _percentiles(values: np.ndarray, low_q: float, high_q: float) -> tuple[float, float]:
    """np.percentile's default (linear) quantiles ``low_q`` < ``high_q`` (fractions): the
    order statistics either side of each quantile's virtual index, for a profile from two
    single partitions and the largest and smallest values beside them (a partition at
    several places costs numpy more than sorting), for a few points from one sort."""
    n = len(values)
    (low, t_low), (high, t_high) = _places(n, low_q, high_q)
    part = np.array(values, float)
    if low + 1 < high < n - 1 and n >= 64:
        part.partition(high)  # part[high] in place, the larger ones after it
        lower = part[:high]
        lower.partition(low + 1)
        # the small ends beside the partitions, in plain Python (no NaN: valid points)
        below, above = max(lower[: low + 1].tolist()), float(lower[low + 1])
        at, over = float(part[high]), min(part[high + 1 :].tolist())
    else:
        part.sort()
        below, above = float(part[low]), float(part[min(low + 1, n - 1)])
        at, over = float(part[high]), float(part[min(high + 1, n - 1)])
    # np.percentile's interpolation (from the nearer end)
    diff = above - below
    first = above - diff * (1.0 - t_low) if t_low >= 0.5 else below + diff * t_low
    diff = over - at
    return first, over - diff * (1.0 - t_high) if t_high >= 0.5 else at + diff * t_high


@functools.lru_cache(maxsize=16)
def _places(n: int, *quantiles: float) -> tuple[tuple[int, float], ...]:
    """Per quantile: the index of the order statistic below its virtual index (within the
    n points) and the fraction of the way to the next, as np.percentile's linear method."""
    out = []
    for q in quantiles:
        virtual = n * q + (1.0 + q * (1.0 - 1.0 - 1.0)) - 1.0
        out.append((min(max(math.floor(virtual), 0), n - 1), virtual - math.floor(virtual)))
    return tuple(out)


def _median(values: np.ndarray) -> float:
    """The median as np.median computes it, by one partition of a copy at the middle
    (np.median's overhead matters at 1,000 profiles a second)."""
    return _median_in_place(np.array(values, float))


def _median_in_place(values: np.ndarray) -> float:
    """:func:`_median` of an array the caller no longer needs (it is reordered)."""
    n = len(values)
    k = n // 2
    # numpy sorts a few hundred floats faster than it partitions them at both middle
    # indices, and a hundred or so faster than at one (the same middle values either way)
    if n <= (400 if n % 2 == 0 else 150):
        values.sort()
    elif n % 2:
        values.partition(k)
    else:
        values.partition((k - 1, k))  # both middle values in place
    if n % 2:
        return float(values[k])
    return float((values[k - 1] + values[k]) / 2)


@dataclass(frozen=True)
class Evaluation:
    """A sensor signal's value, or NaN and the reason it could not be evaluated."""

    value: float
    reason: str | None = None

    @classmethod
    def missing(cls, reason: str) -> Evaluation:
        return cls(float("nan"), reason)

    @property
    def ok(self) -> bool:
        return self.reason is None


def _valid(x, z) -> tuple[np.ndarray, np.ndarray]:
    """The points with both coordinates, in order of x (profiles usually come sorted)."""
    return _valid_on_grid(x, z)[:2]


# The last sorted valid x seen (its bytes) and what was derived from that x alone: a
# sensor's x grid repeats from profile to profile (a Gocator's uniform mode, the points
# of a steady view), so its sortedness check, its centring and the repeated-median start's
# differences are worked out once per grid. Read and replaced whole (one tuple): threads
# can at worst work one out again.
_grid: tuple[bytes, dict] = (b"", {})
_GRID_ENTRIES = 4096  # at most this many kept per grid (a step's zone per corner point)


def _valid_on_grid(x, z) -> tuple[np.ndarray, np.ndarray, dict | None]:
    """:func:`_valid`'s points and the dict of what depends on their x alone (None for a
    profile that had to be sorted: its grid is not kept)."""
    global _grid
    x, z = np.asarray(x, float), np.asarray(z, float)
    # x·z is finite only when every x and z is (a NaN or an infinity makes its product
    # NaN or infinite, and so the sum): the usual profile, seen in one dot product
    # instead of a mask; otherwise (a missing point, or products beyond float's range)
    # each point is looked at
    if x.ndim != 1 or x.shape != z.shape or not math.isfinite(x.dot(z)):
        keep = np.isfinite(x) & np.isfinite(z)
        x, z = (x, z) if keep.all() else (x[keep], z[keep])
    n = len(x)
    key = x.tobytes()  # the same bytes: the same valid x (only sorted x are kept)
    known, derived = _grid
    if key == known:
        return x, z, derived
    if n > 1 and np.count_nonzero(x[1:] < x[:-1]):  # cheaper than .any()
        order = np.argsort(x, kind="stable")
        return x[order], z[order], None
    derived = {}
    _grid = (key, derived)
    return x, z, derived


def edge_position(x, z, min_step: float = 1.0, plateau: float = 5.0) -> Evaluation:
    """x of a step's corner, finer than the point spacing: laser spots on the step's wall
    (z between the plateaus) fix it directly; without them it is half a point spacing
    beyond the last spot on the near plateau (unbiased when the corner falls anywhere
    between two spots)."""
    xs, zs, grid = _valid_on_grid(x, z)
    found = _find_step(xs, zs, min_step, plateau, 10, grid)
    if found is None:
        return Evaluation.missing(f"no step of at least {min_step} mm in the profile")
    (_, low, high), i, (start, stop), ordered = found  # the points near the corner
    margin = 0.2 * (high - low)
    x_zone, z_zone = xs[start:stop], zs[start:stop]
    # spots on the wall: low + margin < z < high − margin, counted in the zone's sorted z
    on_wall = ordered.searchsorted(high - margin) - ordered.searchsorted(low + margin, "right")
    if on_wall >= 2:
        wall = (z_zone > low + margin) & (z_zone < high - margin)
        return Evaluation(_median(x_zone[wall]))
    beyond = [
        k
        for k in (
            _past_the_wall(zs, i, -1, low, high, margin),
            _past_the_wall(zs, i, +1, low, high, margin),
        )
        if k is not None
    ]
    if not beyond:
        return Evaluation.missing("no spot beyond the corner: the step lies at the profile's end")
    # The corner lies between this spot and where the next laser ray would have met the
    # near plateau: half a near-plateau spacing further. (The first spot beyond is no
    # guide: from a fan of rays it lands farther out, past the step's shadow.)
    away = float(xs[beyond[0]] - xs[i])
    side = 1.0 if away > 0 else -1.0 if away < 0 else 0.0
    on_near = x_zone[np.abs(z_zone - low) < margin]
    steps = on_near[1:] - on_near[:-1]
    # the median of the positive steps (the points are sorted: none is negative), read
    # off one sort in place instead of a mask and a partition
    steps.sort()
    first = int(steps.searchsorted(0.0, "right"))
    spacing = _sorted_median(steps, first, len(steps)) if first < len(steps) else 0.0
    return Evaluation(float(xs[i] + side * spacing / 2))


def _past_the_wall(zs, i: int, step: int, low: float, high: float, margin: float) -> int | None:
    """The first spot from the corner ``i`` towards ``step`` past the spots on the step's
    face (z in the band between the plateaus), if it lies on the far plateau (within
    ``margin`` of ``high``); else None. A face with one spot in that band and others near
    the plateaus' levels has a face spot, not a plateau spot, next to the corner."""
    k = i + step
    while 0 <= k < len(zs) and low + margin < zs[k] < high - margin:
        k += step
    if 0 <= k < len(zs) and abs(zs[k] - high) < margin:
        return k
    return None


def step_height(x, z, min_step: float = 1.0, plateau: float = 5.0) -> Evaluation:
    edge = step_edge(x, z, min_step, plateau)
    if not np.isfinite(edge.x):
        return Evaluation.missing(f"no step of at least {min_step} mm in the profile")
    return Evaluation(edge.height)


def base_line_angle(x, z, min_points: int = 20) -> Evaluation:
    """The angle (degrees) of a straight line through the profile by a robust fit: steps,
    shadows and spikes do not tilt it as long as most points lie on the line."""
    xs, zs, grid = _valid_on_grid(x, z)
    if len(xs) < min_points:
        return Evaluation.missing(f"{len(xs)} valid points, fewer than {min_points}")
    if not xs[-1] > xs[0]:  # sorted by _valid: the span is last − first
        return Evaluation.missing("all points at one x")
    centred = None if grid is None else grid.get("centred")
    if centred is None:
        centred = xs - float(xs.sum()) / len(xs)  # as xs - xs.mean(), without its cost
        if grid is not None:
            centred.flags.writeable = False  # shared by the profiles of this grid
            grid["centred"] = centred
    fit = _robust_line(centred, zs, 8, grid)
    if fit is None:
        return Evaluation.missing("less than half of the points lie on one line")
    return Evaluation(math.degrees(math.atan(fit[1])))


TUKEY = 4.685
_ZERO = np.zeros(())  # np.maximum takes a 0-d array faster than a float
_ZERO.flags.writeable = False


def robust_line(x: np.ndarray, z: np.ndarray, iterations: int = 8):
    """(offset, slope) of z ≈ a + b·x, or None when no line carries half the points.

    Made for one profile per sensor frame (1,000 a second): a repeated-median line through
    a subsample (Siegel: half the points may lie off the line, e.g. a lap joint's upper
    sheet, without tilting it), then Tukey bisquare re-weighting of all points with the
    scale of that start — a few passes over the points instead of a general M-estimator."""
    return _robust_line(x, z, iterations, None)


def _robust_line(x: np.ndarray, z: np.ndarray, iterations: int, grid: dict | None):
    """:func:`robust_line`, with what depends on x alone kept in ``grid`` (or None)."""
    # The passes need, per point, 1 − u² (u the residual in units of c·scale) and the
    # weighted sums of a line (1, x, r, x², x·r), r the residual from the start's line:
    # 1 − u² is a quadratic in (1, x, r), so both are products with one matrix of six
    # terms — two matrix-vector products and two element-wise passes, since at this size
    # numpy's cost is per call, not per point. r and the line's moves from the start are
    # small where weights are not zero, so the quadratic loses nothing to cancellation.
    terms = np.empty((6, len(x)))
    if grid is not None and grid.get("ones, x", (None,))[0] is x:
        terms[:2] = grid["ones, x"][1]  # one copy instead of two assignments
    else:
        terms[0], terms[1] = 1.0, x
        if grid is not None:
            grid["ones, x"] = (x, terms[:2].copy())
    r = terms[2]
    a, b = None, _repeated_median_slope(x, z, grid)
    # the start's offset and scale from every few points (a median of a few hundred
    # residuals is as good a start as of all; the re-weighting below uses every point)
    every = _every(len(x))
    if b is None:  # too few points for one
        a, b = _line(x, z, None)
    np.multiply(x, -b, out=r)
    r += z
    if a is None:
        a = _median(r[::every])
        r -= a  # the residuals from the start's line: their median is zero
        few = r[::every]
    else:
        r -= a
        few = r[::every]
        few = few - _median(few)
    scale = MAD_TO_SIGMA * _median_in_place(np.abs(few))
    # the floor: a billionth of the largest |z| (‖z‖₂ bounds it: looked at only when the
    # scale is below a billionth of that bound)
    if scale < 1e-9 * (1.0 + math.sqrt(z.dot(z))):
        scale = max(scale, 1e-9 * (1.0 + float(np.abs(z).max())))
    inverse = 1.0 / (TUKEY * scale)
    np.multiply(x, x, out=terms[3])  # two products cost numpy less than one broadcast
    np.multiply(x, r, out=terms[4])
    np.multiply(r, r, out=terms[5])
    sums_of, a0, b0 = terms[:5], a, b
    da = db = 0.0  # the line's offset and slope from the start's: r ≈ da + db·x
    k2 = inverse * inverse
    half = len(z) / 2
    quadratic, w = np.empty(6), np.empty(len(z))  # ndarray.dot, not @: less overhead
    for step in range(iterations):
        # 1 − u² = 1 − k²(r − da − db·x)², expanded in the six terms; at the start's line
        # (the first pass) it is 1 − k²r²
        if step:
            quadratic[:] = (
                1.0 - k2 * da * da,
                -2.0 * k2 * da * db,
                2.0 * k2 * da,
                -k2 * db * db,
                2.0 * k2 * db,
                -k2,
            )
            quadratic.dot(terms, out=w)
        else:
            np.multiply(terms[5], -k2, out=w)
            w += 1.0
        np.maximum(w, _ZERO, out=w)
        w *= w  # the bisquare weight (1 − u²)², zero beyond |u| = 1
        sw, sx, sr, sxx, sxr = sums_of.dot(w).tolist()
        # no line when fewer than half the points have a weight; weights are at most 1,
        # so a sum of half the points' count has enough of them without counting
        if sw < half and np.count_nonzero(w) < half:
            return None
        det = sw * sxx - sx * sx
        if det > 0:  # the line of the sums, as _line_of_sums (inline: a call costs)
            db_new = (sw * sxr - sx * sr) / det
            da_new = (sr - db_new * sx) / sw
        else:  # the weighted points at one x: level (slope 0) through their mean
            da_new, db_new = _line_of_sums(sw, sx, sr + a0 * sw + b0 * sx, sxx, 0.0)
            da_new, db_new = da_new - a0, -b0
        # settled when the slope moves by less than 1e-6 (6e-5°) or 1e-5 of itself (far
        # below a profile's resolution) and the offset by less than a micrometre
        done = abs(db_new - db) <= 1e-6 + 1e-5 * abs(b0 + db) and abs(da_new - da) <= 1e-3
        da, db = da_new, db_new
        if done:
            break
    return a0 + da, b0 + db


_SUBSAMPLE = 32  # points of the repeated-median start: 32 × 31 slopes, enough for a start


def _repeated_median_slope(x: np.ndarray, z: np.ndarray, grid: dict | None) -> float | None:
    """Siegel's repeated median slope on evenly spread points: each point's median slope
    to the others, their median (None for fewer than three points). The pairs are
    gathered straight from the profile by cached indices, each point's row without
    itself (no NaN diagonal to add, no outer differences to broadcast)."""
    first, second = _pairs(len(x))
    m = len(_spread(len(x)))
    if m < 3:
        return None
    known = None if grid is None else grid.get("pairs")
    if known is not None and known[0] is x:
        _, dx, distinct = known
    else:
        dx = x[second]
        dx -= x[first]
        # x rising from pick to pick (the usual: sorted points) has no zero difference
        # (distinct floats never have one): no need to look at every pair; row i's i-th
        # entry (every m-th) is the difference of pick i + 1 and pick i
        distinct = bool(dx[::m].min() > 0 or not (dx == 0).any())
        if grid is not None:
            dx.flags.writeable = False
            grid["pairs"] = (x, dx, distinct)
    both = z[_both(len(x))]  # z of every pair's second point, then of its first
    slopes = both[: len(dx)]
    slopes -= both[len(dx) :]
    slopes /= dx
    if distinct:
        slopes = slopes.reshape(m, m - 1)
        slopes.sort(axis=1)  # rows of 31 floats: a sort costs numpy no more than a partition
        k = (m - 1) // 2  # the median of each row's m − 1 slopes
        per_point = slopes[:, k] if m % 2 == 0 else 0.5 * (slopes[:, k - 1] + slopes[:, k])
        return _median(per_point)
    # repeated x values: their pairs have no slope
    slopes[dx == 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a point with no pair
        per_point = np.nanmedian(slopes.reshape(m, m - 1), axis=1)
    return float(np.nanmedian(per_point)) if np.any(np.isfinite(per_point)) else 0.0


def _every(n: int) -> int:
    """The step that leaves about 320 of n points (the start's medians need no more)."""
    return max(1, n // 320)


@functools.lru_cache(maxsize=16)
def _spread(n: int) -> np.ndarray:
    """Up to _SUBSAMPLE indices spread evenly over n points (profiles keep their size)."""
    pick = np.unique(np.linspace(0, n - 1, min(n, _SUBSAMPLE)).astype(int))
    pick.flags.writeable = False  # shared by every call
    return pick


@functools.lru_cache(maxsize=16)
def _both(n: int) -> np.ndarray:
    """_pairs(n)'s second indices, then its first: one gather for both."""
    first, second = _pairs(n)
    out = np.concatenate((second, first))
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=16)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(first, second): the profile indices of every ordered pair of distinct points of
    _spread(n), row by row (the first point's m − 1 pairs, the second in order)."""
    pick = _spread(n)
    m = len(pick)
    rows = np.repeat(np.arange(m), m - 1)
    others = np.arange(m * (m - 1)) % max(m - 1, 1)  # 0 … m − 2 in every row
    others += others >= rows  # skip the row's own point
    first, second = pick[rows], pick[others]
    first.flags.writeable = second.flags.writeable = False  # shared by every call
    return first, second


def _line(x: np.ndarray, z: np.ndarray, w) -> tuple[float, float]:
    """Weighted least-squares line by its sums."""
    if w is None:
        sw, sx, sz = float(len(x)), float(x.sum()), float(z.sum())
        sxx, sxz = float(x @ x), float(x @ z)
    else:
        wx = w * x
        sw, sx, sz = float(w.sum()), float(wx.sum()), float(w @ z)
        sxx, sxz = float(wx @ x), float(wx @ z)
    return _line_of_sums(sw, sx, sz, sxx, sxz)


def _line_of_sums(sw, sx, sz, sxx, sxz) -> tuple[float, float]:
    sw, sx, sz, sxx, sxz = float(sw), float(sx), float(sz), float(sxx), float(sxz)
    det = sw * sxx - sx * sx
    if det <= 0:
        return (sz / sw if sw else 0.0), 0.0
    b = (sw * sxz - sx * sz) / det
    return (sz - b * sx) / sw, b


def gap_width(x, z, min_step: float = 1.0) -> Evaluation:
    """The width of a gap between two parts: from the corner of the near plateau on the left
    to the corner of the near plateau on the right, across the far (deeper) region."""
    xs, zs = _valid(x, z)
    if len(xs) < 6:
        return Evaluation.missing("too few valid points")
    low, high = np.percentile(zs, [2, 98])
    if high - low < min_step:
        return Evaluation.missing(f"no depth of at least {min_step} mm in the profile")
    near = zs < (low + high) / 2
    if not near[0] or not near[-1] or near.all():
        return Evaluation.missing("the profile does not show parts on both sides of a gap")
    left = int(np.argmin(near))  # first far point
    right = len(near) - 1 - int(np.argmin(near[::-1]))  # last far point
    # sub-point: the corners lie between the last near and the first far spots
    left_corner = (xs[left - 1] + xs[left]) / 2
    right_corner = (xs[right] + xs[right + 1]) / 2
    return Evaluation(float(right_corner - left_corner))
