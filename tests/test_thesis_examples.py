"""The worked examples of thesis chapter 4, number for number."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsd.identification import (
    Deactivation,
    IdentificationProblem,
    WeightedInverse,
    form_deviation,
    identify,
)
from vsd.identification.linalg import condition_number, pinv

# -- DOF deactivation, 4.58–4.65 -----------------------------------------------------------

R_XY = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [0.0, 1.0], [0.0, 2.0], [0.0, 3.0]])
S_XY = np.array([[1.0, 0.5], [2.0, 1.0], [3.0, 1.5], [0.0, 0.5], [0.0, 1.0], [0.0, 1.5]])


def dof_example() -> IdentificationProblem:
    return IdentificationProblem.from_arrays(R_XY, S_XY, [0, 0, 0, 1, 1, 1], dofs=["X", "Y"])


def test_dof_deactivation_feature_jacobian_and_jacobian_4_60():
    result = identify(dof_example(), "feature")
    np.testing.assert_allclose(result.F, [[1.0, 0.5], [0.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(result.J, [[1.0, -1.0], [0.0, 2.0]], atol=1e-12)


def test_identification_without_the_second_dof_4_62():
    result = identify(dof_example().without_dof("Y"), "feature")
    np.testing.assert_allclose(result.F, [[1.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(result.J, [[0.8], [0.4]], atol=1e-12)


def test_zeroing_the_column_4_63():
    result = identify(dof_example(), "feature", deactivation=Deactivation.of(dofs=["Y"]))
    np.testing.assert_allclose(result.J[:, 0], [1.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(result.J[:, 1], [0.0, 0.0])
    assert math.isinf(result.condition)
    assert result.to_json()["condition"] is None


def test_robot_deviation_after_moving_the_work_object_in_y_4_65():
    # The work object moves 2 mm in Y; per the second row of S_2 the signals change by
    # (0, 1.0). (The text prints 0.1, but only 1.0 gives the stated 0.4 and is S_2's row.)
    ds = np.array([0.0, 1.0])
    reduced = identify(dof_example().without_dof("Y"), "feature")
    zeroed = identify(dof_example(), "feature", deactivation=Deactivation.of(dofs=["Y"]))
    assert reduced.correction(ds)[0] == pytest.approx(0.4, abs=1e-12)
    assert zeroed.correction(ds)[0] == pytest.approx(0.0, abs=1e-12)


# -- instability of the direct solution, 4.67–4.70 -----------------------------------------

R_1 = np.array([1.0, 2.0, 3.0, 4.0])
S_1 = np.array(
    [
        [-0.0004, 0.9600, 0.0004],
        [0.0003, 2.0300, -0.0003],
        [-0.0002, 2.9800, 0.0002],
        [0.0001, 4.0100, -0.0001],
    ]
)


def instability_example() -> IdentificationProblem:
    return IdentificationProblem.from_arrays(R_1, S_1, [0, 0, 0, 0])


def test_feature_jacobian_and_its_inverse_4_68_4_69():
    result = identify(instability_example(), "feature")
    np.testing.assert_allclose(result.F, [[0.0, 1.0, 0.0]], atol=5e-5)
    np.testing.assert_allclose(result.J[:, 0], [0.0, 1.0, 0.0], atol=5e-5)


def test_direct_solution_is_unstable_4_70():
    result = identify(instability_example(), "direct")
    np.testing.assert_allclose(result.J[:, 0], [-50.0, 1.0, 50.0], rtol=1e-6, atol=1e-6)
    assert result.rss[0] == pytest.approx(0.0, abs=1e-18)  # it buys RSS 0 with the weights
    sigma = np.linalg.svd(result.J, compute_uv=False)
    assert sigma[0] == pytest.approx(70.72, abs=0.01)  # "a singular value of 70.72"
    assert result.condition == pytest.approx(1.0)  # κ cannot see it with one column
    assert (
        result.form_sensitivity()[0]
        > 100 * identify(instability_example(), "feature").form_sensitivity()[0]
    )


def test_l1_regularisation_removes_the_instability():
    result = identify(instability_example(), "lasso", cod_drop=0.001)
    assert abs(result.J[0, 0]) < 1.0 and abs(result.J[2, 0]) < 1.0
    assert result.J[1, 0] == pytest.approx(1.0, abs=0.02)


# -- symmetry and form deviations, 4.93–4.100 ----------------------------------------------

S0_SYM = np.array([1.0, 1.0])
F_SYM = np.array([[1.0, -1.0]])


def symmetry_problem() -> IdentificationProblem:
    x = np.linspace(-1.0, 1.0, 21)
    return IdentificationProblem.from_arrays(x, np.outer(x, F_SYM[0]), np.zeros(21, int))


def test_symmetry_jacobians_4_94():
    problem = symmetry_problem()
    J1 = identify(problem, "feature").J
    # signal 2 less noisy: σ-like weights (2, 1) give the weighting of J2
    J2 = WeightedInverse(weights=np.array([2.0, 1.0])).fit(problem).J
    np.testing.assert_allclose(J1[:, 0], [0.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(J2[:, 0], [0.2, -0.8], atol=1e-12)


@pytest.mark.parametrize(
    ("weights", "dx_shift", "dx_short", "s_after"),
    [(None, 0.5, -0.5, [1.5, 1.5]), ([2.0, 1.0], 0.5, -0.8, [1.8, 1.2])],
)
def test_symmetry_corrections_and_residuals_4_95_4_100(weights, dx_shift, dx_short, s_after):
    problem = symmetry_problem()
    if weights is None:
        result = identify(problem, "feature")
    else:
        result = WeightedInverse(weights=np.array(weights)).fit(problem)
    shifted = np.array([1.5, 0.5]) - S0_SYM  # part moved 0.5 mm to the right (4.95)
    short = np.array([1.0, 2.0]) - S0_SYM  # part 1.0 mm too short (4.97)
    assert result.correction(shifted)[0] == pytest.approx(dx_shift, abs=1e-12)
    assert result.correction(short)[0] == pytest.approx(dx_short, abs=1e-12)
    # correcting by Δx removes Fᵀ Δx of the deviation; what is left is 4.99 / 4.100
    ds_after = short - F_SYM.T @ result.correction(short)
    np.testing.assert_allclose(S0_SYM + ds_after, s_after, atol=1e-12)
    # the form deviation estimate (4.104) predicts exactly that remaining deviation
    np.testing.assert_allclose(form_deviation(result.J, F_SYM, short), -ds_after, atol=1e-12)
    # a pure displacement leaves no form deviation
    np.testing.assert_allclose(form_deviation(result.J, F_SYM, shifted), 0.0, atol=1e-12)


# -- condition numbers, 4.54–4.56 ----------------------------------------------------------


def test_condition_number_of_a_scaled_identity_4_54():
    A = np.diag(np.full(10, 0.1))
    assert np.linalg.det(A) == pytest.approx(1e-10)
    assert condition_number(A) == pytest.approx(1.0)


def test_condition_number_of_a_badly_scaled_matrix_4_56():
    F = np.array([[1.0, 0.0], [0.0, 1000.0]])
    assert condition_number(F) == pytest.approx(1000.0)
    assert condition_number(pinv(F)) == pytest.approx(condition_number(F))  # 4.55


def test_condition_number_is_infinite_for_a_zero_column():
    assert math.isinf(condition_number(np.array([[1.0, 0.0], [2.0, 0.0]])))
