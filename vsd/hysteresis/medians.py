"""Medians of rows that are sorted already, for the MAD of many rows at once.

Each row holds ``count`` values sorted ascending, then anything (NaN sorts last). The median
distance from a centre needs no second sort: the t + 1 values nearest the centre are
consecutive in sorted order, so the (t+1)-th smallest distance is the smallest, over windows
of t + 1 consecutive values, of the window's largest distance max(c − x[lo], x[lo+t] − c).
Along the windows the left term falls and the right one rises, so a bisection over lo finds
it: about log₂(count) small steps for all rows together instead of an O(count log count)
sort of every row. The distances are the ones |x − c| gives, bit for bit.
"""

from __future__ import annotations

import numpy as np


def sorted_median(ordered: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Median of the first ``counts`` values of each row (sorted along the last axis);
    NaN for an empty row."""
    last = ordered.shape[-1] - 1
    low = np.take_along_axis(ordered, (np.maximum(counts - 1, 0) // 2)[..., None], -1)
    high = np.take_along_axis(ordered, np.minimum(counts // 2, last)[..., None], -1)
    return np.where(counts > 0, (low[..., 0] + high[..., 0]) / 2, np.nan)


def sorted_median_distance(
    ordered: np.ndarray, centres: np.ndarray, counts: np.ndarray
) -> np.ndarray:
    """Median of |x − centre| over the first ``counts`` values of each row (sorted along
    the last axis); NaN for an empty row."""
    rows = ordered.reshape(-1, ordered.shape[-1])
    c, centre = counts.reshape(-1), centres.reshape(-1)
    low = _smallest_distance(rows, centre, c, np.maximum(c - 1, 0) // 2)
    high = _smallest_distance(rows, centre, c, c // 2)
    with np.errstate(invalid="ignore"):  # an empty row's inf − inf
        median = (low + high) / 2
    return np.where(c > 0, median, np.nan).reshape(counts.shape)


def _smallest_distance(
    rows: np.ndarray, centre: np.ndarray, counts: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """The (t+1)-th smallest |x − centre| of each row's first ``counts`` values (t < counts
    where counts > 0)."""
    index = np.arange(len(rows))
    windows = np.maximum(counts - t, 1)  # lo = 0 … windows − 1
    lo, hi = np.zeros_like(counts), windows.copy()  # the first window where left ≤ right
    while np.any(searching := lo < hi):
        mid = np.minimum((lo + hi) // 2, windows - 1)
        left_larger = centre - rows[index, mid] > rows[index, mid + t] - centre
        lo = np.where(searching & left_larger, mid + 1, lo)
        hi = np.where(searching & ~left_larger, mid, hi)
    before = np.maximum(lo - 1, 0)  # the last window where the left term is larger
    left = np.where(lo > 0, centre - rows[index, before], np.inf)
    at = np.minimum(lo, windows - 1)
    right = np.where(lo < windows, rows[index, at + t] - centre, np.inf)
    return np.minimum(left, right)
