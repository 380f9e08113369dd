"""Automatic linear range (thesis 4.2) against the failure modes of Fig. 4.2."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import three_dof_cell
from vsd.identification import IdentificationProblem, identify
from vsd.identification.linalg import pinv
from vsd.identification.linear_range import linear_range
from vsd.synthetic import Irregularity

X = np.linspace(-6.0, 6.0, 1201)
BIN = 12.0 / 60  # the bin width the detector uses for this many samples


def noisy(y, rng, sigma=0.01):
    return y + sigma * rng.standard_normal(len(y))


def test_a_clean_signal_is_linear_over_the_whole_trace(rng):
    lo, hi, why_lo, why_hi = linear_range(X, noisy(0.7 * X, rng))
    assert (lo, hi) == (X[0], X[-1])
    assert why_lo == why_hi == "end of trace"


def test_an_insensitive_signal_does_not_limit_the_range(rng):
    lo, hi, *_ = linear_range(X, noisy(np.zeros_like(X), rng))
    assert (lo, hi) == (X[0], X[-1])


def test_saturation_at_a_collision_ends_the_range(rng):
    y = np.where(X < 3.0, X, 3.0)
    lo, hi, _why_lo, why_hi = linear_range(X, noisy(y, rng))
    assert lo == X[0]
    assert 3.0 - BIN <= hi <= 3.0 + 2 * BIN
    assert why_hi == "not linear"


def test_a_hole_ends_the_range(rng):
    y = noisy(X, rng)
    y[X < -4.0] = np.nan
    lo, hi, why_lo, _ = linear_range(X, y)
    assert -4.0 - 1e-9 <= lo <= -4.0 + BIN
    assert why_lo == "hole" and hi == X[-1]


def test_a_step_in_the_surface_ends_the_range(rng):
    y = noisy(X + np.where(X > 2.0, 0.4, 0.0), rng)
    _, hi, _, why_hi = linear_range(X, y)
    assert 2.0 - BIN <= hi <= 2.0 + BIN and why_hi == "not linear"


def test_single_outliers_and_intermittent_holes_do_not_end_the_range(rng):
    y = noisy(X, rng)
    picks = rng.choice(len(X), size=40, replace=False)
    y[picks] += rng.choice([-5.0, 5.0], size=40)
    y[rng.choice(len(X), size=60, replace=False)] = np.nan
    lo, hi, *_ = linear_range(X, y)
    assert (lo, hi) == (np.nanmin(X), np.nanmax(X))


def test_hysteresis_does_not_end_the_range(rng):
    x = np.concatenate([X, X[::-1]])
    y = np.concatenate([X + 0.05, X[::-1] - 0.05])
    lo, hi, *_ = linear_range(x, noisy(y, rng))
    assert (lo, hi) == (X[0], X[-1])


def test_dof_range_is_the_intersection_and_solving_uses_it_only(rng):
    cell = three_dof_cell(
        irregularities=[
            Irregularity("saturation", signal=0, dof=0, start=2.5),
            Irregularity("hole", signal=2, dof=1, start=-3.0),
        ]
    )
    trace = cell.trace([5.0, 5.0, 5.0], speed=2.0, rng=rng)
    checked = IdentificationProblem.from_trace(trace)
    result = identify(checked, "direct")
    lo_x, hi_x = result.linear_range["X"]
    lo_y, _ = result.linear_range["Y"]
    assert lo_x == pytest.approx(-5.0, abs=0.05) and 2.3 <= hi_x <= 2.8
    assert -3.0 <= lo_y <= -2.7
    assert result.linear_range["Z"] == pytest.approx((-5.0, 5.0), abs=0.05)
    np.testing.assert_allclose(result.J, pinv(cell.F), atol=0.01)
    # without the range check the saturated samples bend the solution
    unchecked = identify(IdentificationProblem.from_trace(trace, range_check=False), "direct")
    assert np.abs(unchecked.J - pinv(cell.F)).max() > 0.05
    assert unchecked.cod[0] < result.cod[0]


def test_a_deactivated_signal_no_longer_limits_the_range(rng):
    cell = three_dof_cell(irregularities=[Irregularity("saturation", 0, 0, 2.0)])
    problem = IdentificationProblem.from_trace(cell.trace([5.0, 5.0, 5.0], speed=2.0, rng=rng))
    from vsd.identification import Deactivation

    limited = identify(problem, "direct")
    freed = identify(problem, "direct", deactivation=Deactivation.of(signals=["d1"]))
    assert limited.linear_range["X"][1] < 2.5
    assert freed.linear_range["X"][1] == pytest.approx(5.0, abs=0.05)
