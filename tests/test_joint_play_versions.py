"""Every path that makes a new model version from an old one keeps the training's joint
play: the robot's joints are the same (production learning refines J from production jobs,
a nominal re-teach follows a sensor swap; the aligned-delays version is checked on the
trained cell in tests/test_joint_play_training.py)."""

from __future__ import annotations

import numpy as np

from tests.test_learning import cell, production, trained
from vsd.control.joint_play import JointPlayModel
from vsd.daemon.learning import ProductionLearning
from vsd.daemon.reteach import store_retaught
from vsd.model_store import ModelStore, joint_play_of

PLAY = JointPlayModel(
    ("X", "Y", "Z"), ("A1", "A2", "A3"), np.diag([0.057, 0.057, 0.057]), np.full(3, 0.0029)
).record()


def _trained(store: ModelStore, config):
    return trained(store, config, joint_play=PLAY)


def test_a_version_learnt_from_production_keeps_the_joint_play(tmp_path):
    config = cell(True)
    store = ModelStore(tmp_path)
    model = _trained(store, config)
    F_true = model.F.copy()
    F_true[:, 0] *= 1.2
    learnt, _ = production(ProductionLearning(store, lambda text: None), config, model, F_true, 8)
    assert learnt.version > model.version
    assert learnt.joint_play == PLAY and joint_play_of(learnt) is not None


def test_a_nominal_re_teach_keeps_the_joint_play(tmp_path):
    config = cell(False)
    store = ModelStore(tmp_path)
    model = _trained(store, config)
    names = list(model.signals)
    figures = {
        "signals": names,
        "shift": [0.01] * len(names),
        "retaught": names[:1],
        "position": "default",
        "pose_deviation": 0.0,
    }
    retaught = store_retaught(store, model, model.s0 + 0.01, figures)
    assert retaught.version == model.version + 1
    assert retaught.joint_play == PLAY
