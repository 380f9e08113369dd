"""A signal failing mid-control: J re-solved by the configured method (thesis 4.5.2), from
the training data in memory for the direct types."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import vsd
from vsd.config import load_config
from vsd.control.observability import rederive
from vsd.daemon.control import Controller, ControlModel
from vsd.identification.linalg import pinv
from vsd.identification.methods import identify
from vsd.identification.problem import IdentificationProblem
from vsd.identification.resolve import MethodResolver

CONFIG = Path(vsd.__file__).parent / "data" / "cell-simulated.yaml"
DOFS = ["X", "Y"]
SIGNALS = ["a", "b", "c", "d"]
F_TRUE = np.array([[1.0, 0.2, 0.9, -0.3], [0.1, 1.0, -0.2, 0.8]])
SIGMA = np.array([0.01, 0.02, 0.03, 0.01])


def problem(keep=slice(None)) -> IdentificationProblem:
    """Two steps (X, then Y), 60 samples each, noisy signals."""
    rng = np.random.default_rng(7)
    x = np.linspace(-1, 1, 60)
    dR = np.zeros((120, 2))
    dR[:60, 0], dR[60:, 1] = x, x
    dS = dR @ F_TRUE + rng.normal(size=(120, 4)) * SIGMA
    step = np.repeat([0, 1], 60)
    names = list(np.array(SIGNALS)[keep])
    return IdentificationProblem.from_arrays(
        dR, dS[:, keep], step, dofs=DOFS, signals=names, noise=SIGMA[keep]
    )


def resolver(method: str, **options) -> MethodResolver:
    p = problem()
    trained = identify(p, method, **options)
    return MethodResolver(
        method, trained.F, DOFS, SIGNALS, trained.noise, problem=p, options=options
    )


@pytest.mark.parametrize("method", ["direct", "ridge", "lasso"])
def test_the_direct_types_solve_again_on_the_data_without_the_signal(method):
    options = {"cod_drop": 0.05} if method != "direct" else {}
    found = resolver(method, **options)({"c"})
    assert found.observable and np.all(found.J[2] == 0.0)
    # the same method on a trace that never had signal c
    without = identify(problem([0, 1, 3]), method, **options)
    np.testing.assert_allclose(found.J[[0, 1, 3]], without.J, atol=1e-12)
    # … which is not what the inversion of F gives (today's re-derivation)
    inverse = rederive(without.F, DOFS, ["a", "b", "d"], set(), weights=SIGMA[[0, 1, 3]]).J
    assert np.abs(found.J[[0, 1, 3]] - inverse).max() > 1e-6
    if method == "direct":
        dR, dS = problem().dR, problem().dS[:, [0, 1, 3]]
        np.testing.assert_allclose(found.J[[0, 1, 3]], np.linalg.lstsq(dS, dR, rcond=None)[0])


@pytest.mark.parametrize("method", ["feature", "weighted"])
def test_the_inverse_types_invert_f_without_the_signal(method):
    r = resolver(method)
    found = r({"c"})
    F = r.F[:, [0, 1, 3]]
    w = np.ones(3) if method == "feature" else 1.0 / SIGMA[[0, 1, 3]]
    np.testing.assert_allclose(found.J[[0, 1, 3]], w[:, None] * pinv(F * w), atol=1e-12)
    assert np.all(found.J[2] == 0.0)


@pytest.mark.parametrize("method", ["direct", "weighted"])
def test_a_dof_no_working_signal_sees_is_refused(method):
    F = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 1.0, 1.0]])
    r = MethodResolver(method, F, DOFS, SIGNALS, SIGMA, problem=problem())
    found = r({"a"})
    assert not found.observable and "X" in found.reason


def test_without_the_training_data_the_direct_types_fall_back_to_the_inversion():
    r = MethodResolver("lasso", F_TRUE, DOFS, SIGNALS, SIGMA)
    assert r.fallback
    expected = rederive(F_TRUE, DOFS, SIGNALS, {"b"}, weights=SIGMA).J
    np.testing.assert_allclose(r({"b"}).J, expected)


def test_the_controller_re_derives_with_the_resolver_of_its_model():
    r = resolver("direct")
    model = SimpleNamespace(
        dofs=DOFS, signals=SIGNALS, F=r.F, J=r(set()).J, s0=np.zeros(4), noise=SIGMA
    )
    said: list[str] = []
    config = load_config(CONFIG)
    controller = Controller(
        None, None, ControlModel.of(model, DOFS, resolve=r), config, said.append
    )
    controller.decide(np.array([0.001, 0.0, np.nan, 0.0]))
    np.testing.assert_array_equal(controller.J_all, r({"c"}).J)
    assert controller.failed == {"c"} and "c failed" in said[-1]
