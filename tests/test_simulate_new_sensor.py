"""`vsd simulate --scenario new-sensor` end to end, short: a laser re-adjusted after the
training reports its changes 20 % larger; with learning on, the production jobs find it and
a learnt model (that passed its checks) runs the following cycles, which converge as before.
Over 3964R (stop and go: the shortest training, and the runs do not depend on the machine's
timing); no fresh reference training (the README's figures come from the full scenario)."""

from __future__ import annotations

import asyncio

import numpy as np

from simulators.new_sensor import run_new_sensor
from simulators.simulated_cell import Simulation
from vsd.model_store import ModelStore


def test_the_re_adjusted_laser_is_relearnt_from_production(tmp_path):
    sim = Simulation(cycles=5, seed=0, link="3964r", storage=tmp_path)
    out = asyncio.run(run_new_sensor(sim, lambda text: None, reference=False))
    cycles = out["cycles"]
    assert all(c["converged"] for c in cycles), [c["reason"] for c in cycles]
    for c in cycles:
        assert np.abs(c["final_error"]).max() < 0.01
    assert out["learnt_version"] > out["trained_version"]
    assert "dz1" in out["learned"]["relearnt"]
    learnt = ModelStore(tmp_path / "models").load(out["learnt_version"])
    assert learnt.quality["learned"]["from_version"] == out["trained_version"]
    # the learnt model was used from the job after it was stored, never within one
    versions = [c["model_version"] for c in cycles]
    assert versions == sorted(versions) and versions[0] == out["trained_version"]
