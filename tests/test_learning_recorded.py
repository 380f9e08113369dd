"""The daemon's learning on jobs the simulated cell recorded (tests/data/learning-new-sensor.json:
a trained model, 23 converged production jobs over 3964R after dz1 was re-adjusted to report
its changes ×1.2, and the fresh training at the end): real play, repeatability, camera
timing and noise, replayed in a second. What the end-to-end scenario shows, without its
minutes of simulated cell."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from simulators.simulated_cell import CONFIG
from vsd.config import load_config
from vsd.config.models import LearnConfig
from vsd.daemon.learning import ProductionLearning
from vsd.model_store import ModelStore

DATA = Path(__file__).parent / "data" / "learning-new-sensor.json"


@pytest.fixture(scope="module")
def recorded():
    return json.loads(DATA.read_text())


def replay(tmp_path, recorded, **learn):
    config = load_config(CONFIG)
    ident = config.identification.model_copy(
        update={"learn": LearnConfig(enabled=True, **learn), "min_cod": 0.95}
    )  # the scenario's settings
    config = config.model_copy(update={"identification": ident})
    store = ModelStore(tmp_path)
    trained = {k: np.asarray(v) if k not in ("dofs", "signals") else v
               for k, v in recorded["trained"].items()}  # fmt: skip
    version = store.save(**trained, quality={"method": "weighted"}, trace="t.csv", config_hash="h")
    model = first = store.load(version)
    learning = ProductionLearning(store, lambda text: None)
    used = []
    for steps in recorded["jobs"]:
        used.append(model.version)
        run = {"dofs": first.dofs, "signals": first.signals, "steps": steps}
        model = learning.after_job(config, model, run) or model
    return store, first, model, used


def test_the_changed_laser_is_learnt_from_the_recorded_jobs(tmp_path, recorded):
    store, trained, learnt, used = replay(tmp_path, recorded)
    assert learnt.version > trained.version and used == sorted(used)
    names = list(trained.signals)
    fresh = np.asarray(recorded["fresh"]["F"])
    error = np.linalg.norm(np.asarray(learnt.F) - fresh, axis=0)
    before = np.linalg.norm(np.asarray(trained.F) - fresh, axis=0)
    j = names.index("dz1")
    assert error[j] < 0.25 * before[j]  # 0.16 → 0.02 when recorded
    others = np.arange(len(names)) != j
    assert np.all(error[others] <= before[others] + 0.005)  # the others are left as trained
    for version in store.versions()[1:]:
        learned = store.load(version).quality["learned"]
        assert learned["relearnt"] == ["dz1"] and learned["from_version"] == trained.version
        held = learned["held_out"]
        assert all(a >= b - 1e-4 for a, b in zip(held["cod"], held["cod_current"], strict=True))
        assert held["condition"] <= 100
        bound = np.array(held["form_sensitivity_trained"]) * 1.25
        assert np.all(np.array(held["form_sensitivity"]) <= bound)
        assert learned["confidence"]["dz1"] <= 0.05


def test_nothing_is_learnt_when_the_checks_are_strict(tmp_path, recorded):
    """A form-sensitivity bound the relearnt laser's weights exceed: no version, ever."""
    store, trained, _, used = replay(tmp_path, recorded, worsening=0.001)
    assert store.versions() == [trained.version] and set(used) == {trained.version}
