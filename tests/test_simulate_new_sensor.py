"""`vsd simulate --scenario new-sensor` end to end, short: a laser re-adjusted after the
training reports its changes 20 % larger; with learning on, the cycles converge, and any
model a cycle ran on is the trained one or a learnt version that passed its checks (a few
jobs are not always enough to learn the change on the simulated cell: see the README).
Over 3964R (stop and go: the shortest training); no fresh reference training."""

from __future__ import annotations

import asyncio

import numpy as np

from simulators.new_sensor import run_new_sensor
from simulators.simulated_cell import Simulation
from vsd.model_store import ModelStore


def test_the_cycles_converge_and_run_only_on_checked_models(tmp_path):
    sim = Simulation(cycles=5, seed=0, link="3964r", storage=tmp_path)
    out = asyncio.run(run_new_sensor(sim, lambda text: None, reference=False))
    cycles = out["cycles"]
    assert all(c["converged"] for c in cycles), [c["reason"] for c in cycles]
    for c in cycles:
        assert np.abs(c["final_error"]).max() < 0.01
    store = ModelStore(tmp_path / "models")
    trained = store.load(out["trained_version"])
    versions = [c["model_version"] for c in cycles]
    assert versions[0] == out["trained_version"] and versions == sorted(versions)
    for version in set(versions) - {out["trained_version"]}:
        learned = store.load(version).quality["learned"]
        held = learned["held_out"]
        assert learned["from_version"] == out["trained_version"]
        assert all(a >= b - 1e-4 for a, b in zip(held["cod"], held["cod_current"], strict=True))
        bound = np.abs(trained.J).sum(axis=0) * 1.25
        assert np.all(np.abs(store.load(version).J).sum(axis=0) <= bound + 1e-12)


def test_the_summary_compares_at_the_models_weights_and_splits_before_and_after(capsys):
    """The scenario's figures without a run: the fresh training's J at the trained σ (two
    trainings' σ differ by 70× on a loaded machine), the cycles on the trained and on
    learnt models apart, and the table printed."""
    from types import SimpleNamespace

    from simulators.new_sensor import before_after, column_errors, fresh_weights, print_summary
    from vsd.identification.online import _weighted_without

    F = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    noisy = SimpleNamespace(F=F, J=np.zeros((3, 2)))
    sigma = np.array([0.001, 0.001, 0.002])
    expected = _weighted_without(F, sigma, np.ones(3, bool))
    np.testing.assert_allclose(fresh_weights(noisy, sigma, "weighted"), expected)
    assert np.all(fresh_weights(noisy, sigma, "direct") == 0.0)
    assert column_errors(F, F * [1.0, 1.0, 1.5], ["a", "b", "c"]) == {
        "a": 0.0, "b": 0.0, "c": float(np.linalg.norm(F[:, 2] * 0.5))
    }  # fmt: skip
    cycle = {"converged": True, "steps": 4, "control_time_s": 2.0, "final_error": [0.001]}
    cycles = [
        {**cycle, "model_version": 1},
        {**cycle, "model_version": 1, "converged": False, "reason": "timed out"},
        {**cycle, "model_version": 2, "control_time_s": 1.0, "final_error": [-0.003]},
    ]
    split = before_after(cycles, 1)
    assert split["trained"]["cycles"] == 2 and split["trained"]["converged"] == 1
    assert split["learnt"]["median_control_time_s"] == 1.0
    assert split["learnt"]["worst_true_error_mm"] == 0.003
    summary = {"signal": "a", "factor": 1.2, "cycles": cycles, "before_after": split,
               "learned": None, "learnt_version": 2, "trained_version": 1}  # fmt: skip
    assert print_summary(summary, as_json=False) == 1  # one cycle did not converge
    out = capsys.readouterr().out
    assert "on the trained model: 1 of 2 converged" in out and "timed out" in out
