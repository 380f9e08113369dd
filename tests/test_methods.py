"""The five solution methods against independent references, deactivation and missing data."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Lasso as SkLasso
from sklearn.linear_model import Ridge as SkRidge

from tests.conftest import three_dof_cell
from vsd.identification import (
    Deactivation,
    IdentificationError,
    IdentificationProblem,
    Lasso,
    Ridge,
    identify,
)
from vsd.identification.linalg import pinv


@pytest.fixture
def problem(rng):
    cell = three_dof_cell(hysteresis=0.01 * np.ones((3, 4)), robot_noise=0.002)
    return IdentificationProblem.from_trace(cell.trace([2.0, 2.0, 2.0], speed=2.0, rng=rng))


def test_every_method_recovers_a_noiseless_linear_cell(rng):
    cell = three_dof_cell(noise=np.zeros(4))
    problem = IdentificationProblem.from_trace(
        cell.trace([2.0, 2.0, 2.0], rng=rng, nominal_samples=5)
    )
    truth = pinv(cell.F)
    for method in ("feature", "direct"):
        result = identify(problem, method)
        np.testing.assert_allclose(result.F, cell.F, atol=1e-12)
        np.testing.assert_allclose(result.J, truth, atol=1e-9)
        np.testing.assert_allclose(result.cod, 1.0, atol=1e-12)
    weighted = identify(problem, "weighted", weights=np.ones(4))
    np.testing.assert_allclose(weighted.J, truth, atol=1e-9)


def _no_range(problem):
    return IdentificationProblem(**{**problem.__dict__, "range_check": False})


def test_direct_is_least_squares(problem):
    problem = _no_range(problem)
    result = identify(problem, "direct")
    reference = np.linalg.lstsq(problem.dS, problem.dR, rcond=None)[0]
    np.testing.assert_allclose(result.J, reference, rtol=1e-10)


@pytest.mark.parametrize("lam", [0.5, 10.0, 300.0])
def test_ridge_matches_scikit_learn(problem, lam):
    problem = _no_range(problem)
    result = identify(problem, "ridge", lam=lam)
    reference = SkRidge(alpha=lam, fit_intercept=False, solver="svd").fit(problem.dS, problem.dR)
    np.testing.assert_allclose(result.J, reference.coef_.T, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("lam", [0.1, 5.0, 80.0])
def test_lasso_matches_scikit_learn_coordinate_descent(problem, lam):
    problem = _no_range(problem)
    result = identify(problem, "lasso", lam=lam)
    k = len(problem.dS)
    for i in range(problem.m):
        reference = SkLasso(
            alpha=lam / (2 * k), fit_intercept=False, tol=1e-13, max_iter=200_000
        ).fit(problem.dS, problem.dR[:, i])
        np.testing.assert_allclose(result.J[:, i], reference.coef_, atol=2e-7)

        # and our objective is not worse than the reference's (the path is exact)
        def objective(j, r=problem.dR[:, i]):
            return ((problem.dS @ j - r) ** 2).sum() + lam * np.abs(j).sum()

        assert objective(result.J[:, i]) <= objective(reference.coef_) + 1e-9


def test_lasso_at_lambda_zero_is_the_direct_solution(problem):
    np.testing.assert_allclose(
        identify(problem, "lasso", lam=0.0).J, identify(problem, "direct").J, rtol=1e-7, atol=1e-10
    )


@pytest.mark.parametrize("p", [0.0, 0.001, 0.02, 0.05, 0.2, 0.6])
@pytest.mark.parametrize("method", [Lasso, Ridge])
def test_cod_drop_is_hit_exactly(problem, method, p):
    base = identify(problem, "direct")
    result = method(cod_drop=p).fit(problem)
    np.testing.assert_allclose(result.cod / base.cod, 1.0 - p, rtol=1e-9)


def test_cod_drop_lambda_per_dof_is_reported_and_reproducible(problem):
    chosen = identify(problem, "lasso", cod_drop=0.05)
    again = identify(problem, "lasso", lam=chosen.lambdas)
    np.testing.assert_allclose(again.J, chosen.J, atol=1e-12)
    assert len(set(np.round(chosen.lambdas, 6))) == problem.m  # one λ per DOF


def test_signal_deactivation_for_all_dofs(problem):
    off = Deactivation.of(signals=["d4"])
    feature = identify(problem, "feature", deactivation=off)
    F_zeroed = feature.F.copy()
    F_zeroed[:, 3] = 0.0
    np.testing.assert_allclose(feature.J, pinv(F_zeroed), atol=1e-12)
    assert np.all(feature.J[3] == 0.0)

    direct = identify(problem, "direct", deactivation=off)
    rows = problem.rows_in_range(np.array([True, True, True, False]))
    reference = np.linalg.lstsq(problem.dS[rows][:, :3], problem.dR[rows], rcond=None)[0]
    np.testing.assert_allclose(direct.J[:3], reference, rtol=1e-9)
    assert np.all(direct.J[3] == 0.0)


def test_per_dof_signal_deactivation_for_direct_methods(problem):
    off = Deactivation.of(pairs=[("d1", "Y"), ("d4", "Y")])
    direct = identify(problem, "direct", deactivation=off)
    assert direct.J[0, 1] == 0.0 and direct.J[3, 1] == 0.0
    rows = problem.rows_in_range(np.ones(4, bool))
    S = problem.dS[rows].copy()
    S[:, [0, 3]] = 0.0  # thesis 4.66: the columns zeroed for this DOF only
    reference = np.linalg.lstsq(S, problem.dR[rows, 1], rcond=None)[0]
    np.testing.assert_allclose(direct.J[:, 1], reference, rtol=1e-9, atol=1e-12)
    # the other DOFs are untouched
    full = identify(problem, "direct")
    np.testing.assert_allclose(direct.J[:, [0, 2]], full.J[:, [0, 2]])
    lasso = identify(problem, "lasso", cod_drop=0.01, deactivation=off)
    assert lasso.J[0, 1] == 0.0 and lasso.J[3, 1] == 0.0


@pytest.mark.parametrize("method", ["feature", "weighted"])
def test_per_dof_deactivation_is_refused_for_f_based_methods(problem, method):
    with pytest.raises(IdentificationError, match="cannot be split per DOF"):
        identify(problem, method, deactivation=Deactivation.of(pairs=[("d1", "Y")]))


def test_unknown_names_are_errors(problem):
    with pytest.raises(IdentificationError, match="unknown signal 'gapX'"):
        identify(problem, "direct", deactivation=Deactivation.of(signals=["gapX"]))
    with pytest.raises(IdentificationError, match="unknown DOF 'Q'"):
        identify(problem, "direct", deactivation=Deactivation.of(dofs=["Q"]))


def test_reconfiguration_after_a_sensor_failure_needs_no_reload(rng):
    cell = three_dof_cell()
    trace = cell.trace([2.0, 2.0, 2.0], rng=rng)
    problem = IdentificationProblem.from_trace(trace)
    before = identify(problem, "direct")
    after = identify(problem, "direct", deactivation=Deactivation.of(signals=["d1"]))
    # the same as a trace recorded without the sensor at all
    trace.signals = trace.signals[1:]
    trace.s = trace.s[:, 1:]
    fresh = identify(IdentificationProblem.from_trace(trace), "direct")
    np.testing.assert_allclose(after.J[1:], fresh.J, rtol=1e-9, atol=1e-12)
    assert not np.allclose(before.J[1:], after.J[1:])
    # X is still seen (by d4) after d1 failed
    assert after.cod[0] > 0.99


def test_missing_values_are_left_out_not_used_as_zero(rng):
    cell = three_dof_cell(noise=np.zeros(4))
    trace = cell.trace([2.0, 2.0, 2.0], rng=rng, nominal_samples=5)
    holes = rng.random(trace.s.shape) < 0.1
    trace.s[holes] = np.nan
    trace.s[:5] = cell.s0  # keep s0 defined
    problem = IdentificationProblem.from_trace(trace, range_check=False)
    for method in ("feature", "direct", "ridge"):
        result = identify(problem, method, lam=0.0 if method == "ridge" else None)
        np.testing.assert_allclose(result.J, pinv(cell.F), atol=1e-8)
    # d4 = d1 + 0.02·d2 here: the λ = 0 lasso may pick another exact solution
    lasso = identify(problem, "lasso", lam=0.0)
    np.testing.assert_allclose(lasso.cod, 1.0, atol=1e-12)
    assert identify(problem, "direct").samples < len(problem.dR)


def test_a_signal_without_values_in_a_step_is_a_clear_error(rng):
    trace = three_dof_cell().trace([2.0, 2.0, 2.0], rng=rng)
    trace.s[trace.rows_of_dof("Y"), 2] = np.nan
    problem = IdentificationProblem.from_trace(trace)
    with pytest.raises(IdentificationError, match="'d3' has no values in the Y step"):
        identify(problem, "feature")
    # deactivating it, as the message says, works
    result = identify(problem, "direct", deactivation=Deactivation.of(signals=["d3"]))
    assert np.all(result.J[2] == 0.0)


def test_weighted_needs_noise_or_weights():
    problem = IdentificationProblem.from_arrays([1.0, 2.0], [[1.0, 0.5], [2.0, 1.0]], [0, 0])
    with pytest.raises(IdentificationError, match="no noise estimate"):
        identify(problem, "weighted")
    with pytest.raises(IdentificationError, match="must be > 0"):
        identify(problem, "weighted", weights=np.array([1.0, 0.0]))
    result = identify(problem, "weighted", weights=np.array([1.0, np.inf]))
    assert result.J[1, 0] == 0.0  # inf suppresses the signal


def test_bad_parameters_are_errors(problem):
    with pytest.raises(IdentificationError):
        identify(problem, "ridge", lam=-1.0)
    with pytest.raises(IdentificationError):
        identify(problem, "lasso", cod_drop=1.0)
    with pytest.raises(IdentificationError):
        identify(problem, "nope")
    with pytest.raises(IdentificationError):
        Lasso(lam=1.0, cod_drop=0.1)
