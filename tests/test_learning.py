"""The daemon's learning from production (vsd.daemon.learning): off by default, a stored
version with its provenance when a candidate passes, nothing when it does not."""

from __future__ import annotations

import numpy as np

from simulators.simulated_cell import CONFIG
from tests.test_online_learning import control_job
from vsd.config import load_config
from vsd.config.models import LearnConfig
from vsd.daemon.learning import ProductionLearning
from vsd.identification.online import _weighted_without
from vsd.model_store import ModelStore

DOFS = ["X", "Y", "Z"]


def cell(enabled: bool, **learn):
    config = load_config(CONFIG)
    ident = config.identification.model_copy(
        update={"learn": LearnConfig(enabled=enabled, **learn)}
    )
    return config.model_copy(update={"identification": ident})


def trained(store: ModelStore, config, seed: int = 5, joint_play: dict | None = None):
    rng = np.random.default_rng(seed)
    names = list(config.control_signal_names)
    F = rng.normal(size=(3, len(names)))
    noise = np.full(len(names), 1e-3)
    J = _weighted_without(F, noise, np.ones(len(names), bool))
    version = store.save(
        dofs=DOFS, signals=names, J=J, F=F, s0=np.zeros(len(names)), r0=np.zeros(3),
        noise=noise, quality={"method": "weighted"}, trace="t.csv", config_hash="h|x=1",
        joint_play=joint_play,
    )  # fmt: skip
    return store.load(version)


def run_of(steps, names) -> dict:
    return {"dofs": DOFS, "signals": names, "steps": steps}


def production(learning, config, model, F_true, jobs: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    names = list(model.signals)
    versions = []
    for _ in range(jobs):
        run = run_of(control_job(F_true, model.J, rng), names)
        model = learning.after_job(config, model, run) or model
        versions.append(model.version)
    return model, versions


def test_learning_is_off_by_default(tmp_path):
    config = load_config(CONFIG)
    assert not config.identification.learn.enabled
    store = ModelStore(tmp_path)
    model = trained(store, config)
    learning = ProductionLearning(store, lambda text: None)
    _, versions = production(learning, config, model, model.F * 1.1, 6)
    assert set(versions) == {model.version} and store.versions() == [model.version]


def test_a_changed_signal_gives_a_new_version_with_its_provenance(tmp_path):
    config = cell(True)
    store = ModelStore(tmp_path)
    model = trained(store, config)
    F_true = model.F.copy()
    F_true[:, 0] *= 1.2
    said: list[str] = []
    learning = ProductionLearning(store, said.append)
    learnt, versions = production(learning, config, model, F_true, 8)
    assert learnt.version > model.version
    assert versions[: config.identification.learn.min_jobs - 1] == [model.version] * 2
    learned = learnt.quality["learned"]
    assert learned["from_version"] == model.version and learned["relearnt"] == [model.signals[0]]
    assert learnt.config_hash == model.config_hash and learnt.trace == model.trace
    fresh = _weighted_without(F_true, model.noise, np.ones(len(model.signals), bool))
    assert np.abs(learnt.J - fresh).max() < 0.2 * np.abs(model.J - fresh).max()
    assert any("learnt from" in text and "used from the next job" in text for text in said)
    assert len(store.versions()) < 5  # not a version per job once the change is learnt


def test_an_unchanged_cell_adds_no_versions(tmp_path):
    config = cell(True)
    store = ModelStore(tmp_path)
    model = trained(store, config)
    learning = ProductionLearning(store, lambda text: None)
    production(learning, config, model, model.F, 8)
    assert store.versions() == [model.version]
    assert learning.last["decision"] in ("unchanged", "refused")


def test_a_refused_candidate_is_not_stored(tmp_path):
    config = cell(True, worsening=0.01)  # any larger weight is refused
    store = ModelStore(tmp_path)
    model = trained(store, config)
    F_true = model.F.copy()
    F_true[:, 1] *= 0.6  # a sensor that lost sensitivity needs larger weights
    learning = ProductionLearning(store, lambda text: None)
    _, versions = production(learning, config, model, F_true, 20)
    assert set(versions) == {model.version} and store.versions() == [model.version]
    assert learning.last["decision"] == "refused"
    assert any("form sensitivity" in r for r in learning.last["reasons"])


def test_async_jobs_are_not_learnt_from(tmp_path):
    """An async job's samples are taken while the robot moves, each signal at its own
    instant: a signal sampled at another moment than the others looks changed (the camera's
    column was 'relearnt' on the new-sensor scenario and moved J away from a fresh
    training's). Such a job is skipped, and says why."""
    config = cell(True)
    store = ModelStore(tmp_path)
    model = trained(store, config)
    F_true = model.F.copy()
    F_true[:, 0] *= 1.2
    learning = ProductionLearning(store, lambda text: None)
    rng = np.random.default_rng(1)
    for _ in range(8):
        run = {**run_of(control_job(F_true, model.J, rng), list(model.signals)), "mode": "async"}
        assert learning.after_job(config, model, run) is None
    assert store.versions() == [model.version]
    assert learning.last["decision"] == "skipped"
    assert "async" in learning.last["reasons"][0]
