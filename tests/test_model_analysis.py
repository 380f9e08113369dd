"""Chapter 5: the closed-form model against identification on traces generated from it, and
the statistical claims of 4.6.2 and 5.2.3."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vsd.identification import IdentificationProblem, identify
from vsd.identification.model import (
    ModelParameters,
    analyse,
    closed_form_cod,
    closed_form_noise,
    model_trace,
)

PARAMS = ModelParameters(
    gains=[1.0, 0.5, -0.8, 0.2],
    noises=[0.02, 0.04, 0.05, 0.1],
    robot_gain=1.0,
    robot_noise=0.01,
    r_min=-2.0,
    r_max=2.0,
    k=4000,
)


def problem_from_model(p: ModelParameters, rng) -> IdentificationProblem:
    R, S = model_trace(p, rng)
    return IdentificationProblem.from_arrays(R, S, np.zeros(p.k, int), noise=p.noises)


positive = st.floats(0.01, 5.0)


@given(
    st.lists(
        st.tuples(st.floats(-3, 3).filter(lambda g: abs(g) > 0.05), positive),
        min_size=1,
        max_size=6,
    ),
    st.floats(0.5, 2.0),
    st.floats(0.0, 0.2),
    st.floats(0.2, 10.0),
    st.integers(10, 5000),
)
@settings(max_examples=200)
def test_closed_forms_equal_the_general_formulas(signals, gr, sr, half, k):
    p = ModelParameters(
        gains=[g for g, _ in signals],
        noises=[s for _, s in signals],
        robot_gain=gr,
        robot_noise=sr,
        r_min=-half,
        r_max=half,
        k=k,
    )
    analysis = analyse(p)
    noise = closed_form_noise(p)
    cod = closed_form_cod(p)
    for name in ("direct", "feature", "weighted"):
        prediction = getattr(analysis, name)
        assert prediction.noise**2 == pytest.approx(noise[name], rel=1e-9)  # 5.43–5.45
        assert prediction.cod == pytest.approx(cod[name], rel=1e-9, abs=1e-12)  # 5.57–5.59
    # 5.46: direct < weighted ≤ feature (equality only for equal noises)
    assert noise["direct"] < noise["weighted"] * (1 + 1e-12)
    assert noise["weighted"] <= noise["feature"] * (1 + 1e-12)


def test_identification_on_model_traces_matches_the_closed_form_jacobians():
    rng = np.random.default_rng(7)
    predicted = analyse(PARAMS)
    runs = {"direct": [], "feature": [], "weighted": []}
    cods = {"direct": [], "feature": [], "weighted": []}
    for _ in range(40):
        problem = problem_from_model(PARAMS, rng)
        for name in runs:
            result = identify(problem, name)
            runs[name].append(result.J[:, 0])
            cods[name].append(result.cod[0])
    for name in runs:
        mean = np.mean(runs[name], axis=0)
        spread = np.std(runs[name], axis=0) / np.sqrt(len(runs[name]))
        expected = getattr(predicted, name).jacobian
        assert np.all(np.abs(mean - expected) < 5 * spread + 1e-4), name
        assert np.mean(cods[name]) == pytest.approx(getattr(predicted, name).cod, abs=2e-4)


def _measured_noise(J: np.ndarray, noises: np.ndarray, rng) -> float:
    """σ of Jᵀ Δs for pure signal noise Δs: the reconstruction noise as a robot sees it."""
    ds = rng.standard_normal((200_000, len(noises))) * noises
    return float(np.std(ds @ J))


def test_reconstruction_noise_ordering_5_46_on_identified_jacobians():
    rng = np.random.default_rng(8)
    problem = problem_from_model(PARAMS, rng)
    measured = {
        name: _measured_noise(identify(problem, name).J[:, 0], PARAMS.noises, rng)
        for name in ("direct", "weighted", "feature")
    }
    predicted = analyse(PARAMS)
    assert measured["weighted"] < 0.9 * measured["feature"]
    assert measured["direct"] < 0.9 * measured["feature"]
    for name, value in measured.items():
        assert value == pytest.approx(getattr(predicted, name).noise, rel=0.03), name


def test_a_noisy_signal_never_worsens_weighted_or_direct_but_can_worsen_feature():
    rng = np.random.default_rng(9)
    base = ModelParameters(gains=[1.0, 0.8], noises=[0.01, 0.02], r_min=-2, r_max=2, k=4000)
    noisy = ModelParameters(
        gains=[1.0, 0.8, 1.0], noises=[0.01, 0.02, 0.5], r_min=-2, r_max=2, k=4000
    )
    # the model: 5.50–5.52 for weighted, the estimate for direct; feature gets worse
    assert analyse(noisy).weighted.noise <= analyse(base).weighted.noise
    assert analyse(noisy).direct.noise <= analyse(base).direct.noise
    assert analyse(noisy).feature.noise > 5 * analyse(base).feature.noise
    # and identification on traces of both configurations shows the same
    before = problem_from_model(base, rng)
    after = problem_from_model(noisy, rng)
    for name, worse_allowed in (("weighted", 1.02), ("direct", 1.02)):
        n_before = _measured_noise(identify(before, name).J[:, 0], base.noises, rng)
        n_after = _measured_noise(identify(after, name).J[:, 0], noisy.noises, rng)
        assert n_after <= worse_allowed * n_before, name
    f_before = _measured_noise(identify(before, "feature").J[:, 0], base.noises, rng)
    f_after = _measured_noise(identify(after, "feature").J[:, 0], noisy.noises, rng)
    assert f_after > 5 * f_before


def test_l2_shrinkage_makes_weights_alike_4_6_2_3():
    # two signals with the same information, one twice as noisy: direct weights them
    # about 4:1 (5.30); ridge pulls the weights together as λ grows, shrinking the norm.
    rng = np.random.default_rng(10)
    p = ModelParameters(gains=[1.0, 1.0], noises=[0.02, 0.04], r_min=-2, r_max=2, k=3000)
    problem = problem_from_model(p, rng)
    ratios, norms = [], []
    for lam in (0.0, 1.0, 10.0, 100.0, 1000.0):
        J = identify(problem, "ridge", lam=lam).J[:, 0]
        ratios.append(J[0] / J[1])
        norms.append(np.linalg.norm(J))
    assert ratios[0] == pytest.approx(4.0, rel=0.15)
    assert all(a > b for a, b in itertools.pairwise(ratios))
    assert ratios[-1] < 1.5
    assert all(a >= b for a, b in itertools.pairwise(norms))


def test_l1_sparsity_grows_with_lambda_4_6_2_4():
    rng = np.random.default_rng(11)
    gains = [1.0, 0.9, 0.5, 0.3, 0.2, 0.1, 0.05, -0.4, 0.7, 0.02, -0.1]
    p = ModelParameters(gains=gains, noises=np.linspace(0.01, 0.1, 11), r_min=-2, r_max=2, k=2000)
    problem = problem_from_model(p, rng)
    lambdas = np.geomspace(1e-3, 1e4, 30)
    nonzero = [int(identify(problem, "lasso", lam=lam).nonzero[0]) for lam in lambdas]
    cods = [float(identify(problem, "lasso", lam=lam).cod[0]) for lam in lambdas]
    assert nonzero[0] == 11 and nonzero[-1] == 0
    assert nonzero[len(nonzero) // 2] < 11
    # not monotone in general (Fig. 4.8), but the trend is: compare thirds
    thirds = np.array_split(np.array(nonzero), 3)
    assert thirds[0].mean() > thirds[1].mean() > thirds[2].mean()
    # the COD falls monotonically with λ (Fig. 4.7)
    assert all(a >= b - 1e-12 for a, b in itertools.pairwise(cods))
