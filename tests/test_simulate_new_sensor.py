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
