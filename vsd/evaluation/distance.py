"""Evaluations of a laser distance sensor's samples: one value (``median_distance``) or a
whole batch at once (``median_distances``, what the daemon uses: a sensor sends hundreds of
values a second, and a window of 1 is the value itself, not a median)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from vsd.evaluation.profile import Evaluation


def median_distance(values: Sequence[float] | np.ndarray, window: int = 1) -> Evaluation:
    """The median of the valid values among the last ``window`` (1: the latest value)."""
    if window < 1:
        raise ValueError("the window needs at least one value")
    if window == 1 and len(values):
        latest = float(values[-1])
        if np.isfinite(latest):
            return Evaluation(latest)
        return Evaluation.missing("no valid value among the last 1")
    recent = np.asarray(values, float)[-int(window) :]
    valid = recent[np.isfinite(recent)]
    if not len(valid):
        return Evaluation.missing(f"no valid value among the last {len(recent)}")
    return Evaluation(float(np.median(valid)))


def median_distances(previous: ArrayLike, values: ArrayLike, window: int = 1) -> np.ndarray:
    """For each of ``values`` (oldest first), the median of the valid ones among it and the
    ``window`` − 1 before it, reaching back into ``previous`` (the values before the batch,
    oldest first); NaN where none is valid."""
    window = int(window)
    if window < 1:
        raise ValueError("the window needs at least one value")
    values = np.asarray(values, float)
    if window == 1:
        return np.where(np.isfinite(values), values, np.nan)
    before = np.asarray(previous, float)[-(window - 1) :]
    before = np.concatenate([np.full(window - 1 - len(before), np.nan), before])
    joined = np.concatenate([before, values])
    joined[~np.isfinite(joined)] = np.nan
    windows = np.lib.stride_tricks.sliding_window_view(joined, window)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window is NaN
        return np.nanmedian(windows, axis=1)
