"""Automatic linear range (thesis 4.2) against the failure modes of Fig. 4.2."""

from __future__ import annotations

import inspect
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.conftest import three_dof_cell
from vsd.identification import IdentificationProblem, identify
from vsd.identification.configured import COMPENSATED, problem_of
from vsd.identification.linalg import pinv
from vsd.identification.linear_range import _valid_x_medians, linear_range
from vsd.synthetic import Irregularity
from vsd.trace_csv import read_trace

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


# -- one trace, one answer (issue 19) ---------------------------------------------------


def _two_dof_problem(rng, range_check=True):
    """s1 sees X; s2 sees Y, moves a little with X (0.2 % of its Y change) and jumps by
    0.05 there at X > 2: it says nothing about X's linear range."""
    x = np.linspace(-5.0, 5.0, 1001)
    zeros = np.zeros_like(x)
    dR = np.vstack([np.column_stack([x, zeros]), np.column_stack([zeros, x])])
    step = np.repeat([0, 1], len(x))
    s1 = dR[:, 0] + 0.01 * rng.standard_normal(len(dR))
    jump = np.where((step == 0) & (dR[:, 0] > 2.0), 0.05, 0.0)
    s2 = dR[:, 1] + 0.002 * dR[:, 0] + jump + 0.002 * rng.standard_normal(len(dR))
    return IdentificationProblem.from_arrays(
        dR, np.column_stack([s1, s2]), step, dofs=["X", "Y"], range_check=range_check
    )


def test_a_signal_that_hardly_moves_with_a_dof_does_not_limit_its_range(rng):
    problem = _two_dof_problem(rng)
    ranges = {r.signal: r for r in problem.signal_ranges["X"]}
    # s2 jumps in X beyond 2, but it does not carry X: it is not followed, limits nothing
    assert not ranges["s2"].carries and ranges["s1"].carries
    assert (ranges["s2"].low, ranges["s2"].high) == pytest.approx((-5.0, 5.0))
    result = identify(problem, "direct")
    assert result.linear_range["X"] == pytest.approx((-5.0, 5.0))
    assert result.samples == len(problem.dR)


def test_a_signal_that_carries_the_dof_still_limits_it(rng):
    cell = three_dof_cell(irregularities=[Irregularity("saturation", 0, 0, 2.0)])
    problem = IdentificationProblem.from_trace(cell.trace([5.0, 5.0, 5.0], speed=2.0, rng=rng))
    assert problem.signal_ranges["X"][0].carries
    assert identify(problem, "direct").linear_range["X"][1] < 2.5


def test_without_the_range_check_no_range_is_computed_and_the_full_range_shown(rng):
    problem = _two_dof_problem(rng, range_check=False)
    result = identify(problem, "lasso")
    assert "signal_ranges" not in problem.__dict__  # the detection never ran
    assert result.linear_range == {"X": (-5.0, 5.0), "Y": (-5.0, 5.0)}


def test_the_vectorised_detection_matches_one_signal_at_a_time(rng):
    from vsd.identification.linear_range import linear_ranges

    Y = np.column_stack(
        [
            noisy(np.where(X < 3.0, X, 3.0), rng),
            noisy(X + np.where(X > 2.0, 0.4, 0.0), rng),
            np.where(X < -4.0, np.nan, noisy(X, rng)),
            noisy(0.3 * X, rng),
        ]
    )
    together = linear_ranges(X, Y)
    assert together == [linear_range(X, Y[:, j]) for j in range(Y.shape[1])]
    assert [r[3] for r in together] == ["not linear", "not linear", "end of trace", "end of trace"]
    assert together[2][2] == "hole"


def test_daemon_identify_compare_and_report_agree_on_one_trace(capsys, tmp_path):
    from vsd.cli.main import main
    from vsd.daemon.modelling import identify_trace
    from vsd.example_cell import bundled_example_path
    from vsd.report.build import _identification
    from vsd.trace_csv import read_trace

    trace = read_trace(bundled_example_path())
    settings = SimpleNamespace(
        method="lasso",
        cod_drop=0.05,
        disable_signals=(),
        disable_dofs=(),
        pairs=list,
        compensate_hysteresis=False,
        min_cod=0.0,
        max_condition=1e12,
    )
    config = SimpleNamespace(identification=settings)
    daemon, notes = identify_trace(trace, config)
    assert notes[-1] == "as recorded, linear range"
    assert main(["identify", "--example", "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert main(["compare", "--example", "--json"]) == 0
    lasso = next(
        e for e in json.loads(capsys.readouterr().out)["methods"] if e["method"] == "lasso"
    )
    # the report's own identification, without a stored model (its other arguments)
    others = len(inspect.signature(_identification).parameters) - 1
    report, _, _ = _identification(trace, *[None] * others)
    for dof in daemon.dofs:
        assert cli["linear_range"][dof] == pytest.approx(list(daemon.linear_range[dof]))
        assert report.linear_range[dof] == daemon.linear_range[dof]
    np.testing.assert_allclose(cli["cod"], daemon.cod, rtol=1e-12)
    np.testing.assert_allclose(lasso["cod"], daemon.cod, rtol=1e-12)
    np.testing.assert_allclose(report.cod, daemon.cod, rtol=1e-12)


def test_a_bin_median_pairs_with_where_its_valid_values_lie():
    """The X step of a `side` training of the simulated positions cell (data/side-x-step.csv;
    refused inside the suite, "COD of X is 0.9699 < 0.98" and like). edge_x is missing in
    part of the bins near the working point (the stripe's edge is lost there): a bin's
    median value came from its valid samples, its position from all of them, so the bin
    looked off the line by slope × the distance between the two. On the compensated trace
    (only the constant-speed samples: few per bin) that ended the range at the seed bins:
    0.09 mm of the ±1 mm trained, COD 0.74, the training refused or taken uncompensated."""
    trace = read_trace(Path(__file__).parent / "data" / "side-x-step.csv")
    problem = problem_of(trace, COMPENSATED)
    result = identify(problem, "weighted")
    low, high = result.linear_range["X"]
    trained_low, trained_high = problem.trained_range("X")
    assert high - low > 0.9 * (trained_high - trained_low), (low, high)
    assert result.cod[0] > 0.999


def test_the_positions_of_the_valid_samples_of_each_bin_have_their_median():
    rng = np.random.default_rng(7)
    for _ in range(200):
        k, n = int(rng.integers(1, 60)), int(rng.integers(1, 4))
        xs = np.sort(rng.normal(size=k))
        valid = rng.random((n, k)) < rng.random()
        bounds = np.unique(np.concatenate([[0, k], rng.integers(0, k + 1, 4)]))
        n_valid = np.add.reduceat(valid, bounds[:-1], axis=1) if k else valid
        n_valid[:, bounds[:-1] == bounds[1:]] = 0
        found = _valid_x_medians(xs, valid, bounds, n_valid)
        for j in range(n):
            for b in range(len(bounds) - 1):
                part = xs[bounds[b] : bounds[b + 1]][valid[j, bounds[b] : bounds[b + 1]]]
                expected = np.median(part) if len(part) else np.nan
                np.testing.assert_allclose(found[j, b], expected, equal_nan=True)
