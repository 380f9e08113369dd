"""Medians of sorted rows (vsd.hysteresis.medians) against numpy's on every row alone."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vsd.hysteresis.medians import sorted_median, sorted_median_distance


def _rows(draw_rows: list[list[float]], width: int) -> tuple[np.ndarray, np.ndarray]:
    ordered = np.full((len(draw_rows), width), np.nan)
    for i, row in enumerate(draw_rows):
        ordered[i, : len(row)] = np.sort(row)
    return ordered, np.array([len(row) for row in draw_rows])


values = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([0.0, 1.0, -2.5]))  # ties too


@given(
    st.lists(st.lists(values, max_size=40), min_size=1, max_size=8),
    st.floats(-1e3, 1e3),
)
@settings(max_examples=300, deadline=None)
def test_the_median_distance_is_numpys_median_of_the_distances(rows, shift):
    ordered, counts = _rows(rows, 41)
    medians = sorted_median(ordered, counts)
    for centres in (medians, np.nan_to_num(medians) + shift):  # the median, and any centre
        found = sorted_median_distance(ordered, centres, counts)
        for row, centre, value in zip(rows, centres, found, strict=True):
            if row:
                assert value == np.median(np.abs(np.array(row) - centre))
            else:
                assert np.isnan(value)
    for row, value in zip(rows, medians, strict=True):
        assert value == np.median(row) if row else np.isnan(value)


def test_rows_of_any_shape_keep_their_shape():
    rng = np.random.default_rng(5)
    ordered = np.sort(rng.normal(size=(3, 4, 50)), axis=-1)
    counts = rng.integers(0, 51, size=(3, 4))
    for i, j in np.ndindex(3, 4):
        ordered[i, j, counts[i, j] :] = np.nan
    centres = sorted_median(ordered, counts)
    found = sorted_median_distance(ordered, centres, counts)
    assert found.shape == (3, 4)
    for i, j in np.ndindex(3, 4):
        row = ordered[i, j, : counts[i, j]]
        expected = np.median(np.abs(row - centres[i, j])) if len(row) else np.nan
        np.testing.assert_equal(found[i, j], expected)
