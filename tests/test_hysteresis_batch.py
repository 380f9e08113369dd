"""The robust fits of many problems at once (one padded batch) give what each problem's own
fit gives, and what the per-problem code they replaced gave (tests/data/
hysteresis_reference.npz, written by that code at 063f045 from the problems stored in it
and from the hysteresis benchmark's synthetic traces)."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_hysteresis import synthetic_traces
from vsd.hysteresis import determine, robust, robust_fit
from vsd.hysteresis.robust import robust_fits
from vsd.hysteresis.stack import solve_normal_equations, stack_groups

REFERENCE = Path(__file__).parent / "data" / "hysteresis_reference.npz"
METHODS = ("none", "huber", "tukey")
RTOL, ATOL = 1e-9, 1e-12
NOISE_SCALE = 1e-8  # the stored problems' values are of order 1: a scale at its floor (1e-9)


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE) as stored:
        return dict(stored)


def _stored_problems(reference) -> list[tuple[np.ndarray, np.ndarray]]:
    count = sum(1 for name in reference if name.endswith("_X"))
    return [(reference[f"problem{i}_X"], reference[f"problem{i}_Y"]) for i in range(count)]


def _random_problems(rng, count=24) -> list[tuple[np.ndarray, np.ndarray]]:
    """Lines with a forward and a backward intercept: different lengths and numbers of
    signals, noise, reflections, missing values, and now and then a degenerate one."""
    problems = []
    for _ in range(count):
        k = int(rng.integers(3, 400))
        n = int(rng.integers(1, 7))
        x = rng.uniform(-2, 2, k)
        forward = rng.random(k) < 0.5
        X = np.column_stack([x, forward, ~forward]).astype(float)
        Y = np.outer(x, rng.normal(size=n)) + np.where(forward[:, None], 0.03, -0.03)
        Y += rng.normal(scale=10.0 ** rng.uniform(-4, -1), size=(k, n))
        Y[rng.random((k, n)) < 0.05] += 2.0  # reflections
        Y[rng.random((k, n)) < rng.uniform(0, 0.3)] = rng.choice([np.nan, np.inf, -np.inf])
        trouble = rng.integers(6)
        if trouble == 0:
            Y[:, rng.integers(n)] = np.nan  # a signal without values
        elif trouble == 1:
            X[:, 1], X[:, 2] = 1.0, 0.0  # one direction only: singular normal equations
        problems.append((X, Y))
    return problems


def _assert_same_fit(batched, alone, where: str) -> None:
    assert batched.iterations == alone.iterations, where
    for name in ("coefficients", "scale", "weights"):
        np.testing.assert_allclose(
            getattr(batched, name), getattr(alone, name), rtol=RTOL, atol=ATOL, err_msg=where
        )


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(4))
def test_each_problem_of_a_batch_gets_its_own_fit(method, seed):
    problems = _random_problems(np.random.default_rng(seed))
    batched = robust_fits(problems, method)
    assert len(batched) == len(problems)
    for i, ((X, Y), fit) in enumerate(zip(problems, batched, strict=True)):
        assert fit.coefficients.shape == (3, Y.shape[1])
        assert fit.weights.shape == Y.shape
        _assert_same_fit(fit, robust_fit(X, Y, method), f"problem {i}, {method}")


@pytest.mark.parametrize("method", METHODS)
def test_the_fits_are_those_of_the_per_problem_code_they_replaced(reference, method):
    """Where a signal's scale is at its floor (an exact fit or a constant signal: its
    residuals are rounding noise), its weights are that noise's, in the old code as in the
    new, and so may be the number of iterations of its problem (convergence is judged per
    problem): there the coefficients agree to the convergence tolerance, not tighter."""
    problems = _stored_problems(reference)
    for i, fit in enumerate(robust_fits(problems, method)):
        key = f"problem{i}_{method}"
        where = f"problem {i}, {method}"
        meaningful = reference[f"{key}_scale"] > NOISE_SCALE
        tolerance = {"rtol": RTOL, "atol": ATOL} if meaningful.all() else {"atol": 1e-6}
        np.testing.assert_allclose(
            fit.coefficients, reference[f"{key}_coefficients"], err_msg=where, **tolerance
        )
        np.testing.assert_allclose(
            fit.scale[meaningful], reference[f"{key}_scale"][meaningful], err_msg=where, **tolerance
        )
        np.testing.assert_allclose(
            fit.weights[:, meaningful],
            reference[f"{key}_weights"][:, meaningful],
            err_msg=where,
            **tolerance,
        )
        if meaningful.all():
            assert fit.iterations == int(reference[f"{key}_iterations"]), where


@pytest.mark.parametrize("method", ["huber", "tukey"])
def test_the_benchmarks_determination_is_that_of_the_per_problem_code(reference, method):
    result = determine(synthetic_traces(), robust=method)
    key = f"bench_{method}"
    np.testing.assert_array_equal([e.samples for e in result.entries], reference[f"{key}_samples"])
    for name in ("h_s", "h_f", "h_b", "slope"):
        found = np.array([getattr(e, name) for e in result.entries])
        np.testing.assert_allclose(found, reference[f"{key}_{name}"], rtol=RTOL, atol=ATOL)
    for name in ("F", "H_r"):
        np.testing.assert_allclose(getattr(result, name), reference[f"{key}_{name}"], rtol=RTOL)


def test_a_batch_of_no_problems_has_no_fits():
    assert robust_fits([], "tukey") == []


def test_a_design_matrix_with_non_finite_values_is_refused():
    X = np.column_stack([np.linspace(-1, 1, 20), np.ones(20)])
    Y = np.zeros((20, 2))
    for bad in (np.nan, np.inf):
        broken = X.copy()
        broken[4, 0] = bad
        with pytest.raises(ValueError, match="problem 2: the design matrix has non-finite"):
            robust_fits([(X, Y), (broken, Y)], "huber")


def test_problems_of_different_shapes_are_refused():
    X = np.column_stack([np.linspace(-1, 1, 20), np.ones(20)])
    with pytest.raises(ValueError, match=r"problem 1: 20 rows in the design matrix, 19 in Y$"):
        robust_fits([(X, np.zeros((19, 1)))], "huber")
    with pytest.raises(ValueError, match=r"problem 1: X is k × p and Y k × n or k, not \(20,\)"):
        robust_fits([(X[:, 0], np.zeros(20))], "huber")
    with pytest.raises(ValueError, match="problem 2: 3 coefficients, problem 1 has 2"):
        robust_fits([(X, np.zeros(20)), (np.ones((20, 3)), np.zeros(20))], "huber")
    with pytest.raises(ValueError, match="unknown robust method 'lts'"):
        robust_fits([(X, np.zeros(20))], "lts")


def test_normal_equations_are_solved_as_by_the_pseudo_inverse(rng):
    """LU for the well-conditioned, pinv for the others: the same answers either way."""
    X = rng.normal(size=(40, 6, 3))
    X[1, :, 2] = 0.0  # singular: minimum-norm solution
    X[2, :, 1] = X[2, :, 0] * (1 + 1e-13)  # nearly singular
    X[3] = 0.0  # no weighted samples at all
    A = X.transpose(0, 2, 1) @ X
    rhs = rng.normal(size=(40, 3))
    expected = (np.linalg.pinv(A, rcond=1e-12) @ rhs[..., None])[..., 0]
    np.testing.assert_allclose(solve_normal_equations(A, rhs), expected, rtol=1e-10, atol=1e-12)
    well = np.r_[0, 4:40]
    np.testing.assert_allclose(
        solve_normal_equations(A[well], rhs[well]), expected[well], rtol=1e-10, atol=1e-12
    )


def test_problems_are_stacked_in_groups_of_bounded_size():
    problems = _random_problems(np.random.default_rng(7), count=30)
    budget = 3000
    groups = stack_groups(problems, budget)
    assert sorted(i for group in groups for i in group) == list(range(30))
    for group in groups:
        samples = max(len(problems[i][0]) for i in group)
        signals = max(problems[i][1].shape[1] for i in group)
        assert len(group) == 1 or len(group) * samples * signals <= budget
    assert 1 < len(groups) < 30  # split, and short problems share a stack


def test_the_fits_do_not_depend_on_how_the_problems_are_grouped(monkeypatch):
    problems = _random_problems(np.random.default_rng(8), count=30)
    together = robust_fits(problems, "tukey")
    monkeypatch.setattr(robust, "stack_groups", partial(stack_groups, budget=3000))
    grouped = robust_fits(problems, "tukey")
    for i, (fit, alone) in enumerate(zip(grouped, together, strict=True)):
        _assert_same_fit(fit, alone, f"problem {i}")
