"""The joint play model of a real training of the built-in simulated cell over loopback
RSI (the session's ``trained`` cell): the joint map fitted from RIst and AIPos, the play
per joint determined from the sensors — compared here with what the simulator is
configured with (its play per joint-like axis through the axes' scale), which the
training never reads."""

from __future__ import annotations

import numpy as np
import pytest

from simulators.cell_hardware import HardwareSettings
from simulators.physics.play import typical_joint_map
from simulators.physics.robot import AXIS_SCALE
from vsd.model_store import ModelStore, joint_play_of

# Six trainings found each joint within 5 % of the configured play (seeds 1–6, load
# 2.6–7.2); before each band was read against a motor move of its own length, the camera's
# pixel locking made A1 (Y) 22–27 % and A2 9–13 % wide.
TOLERANCE = 0.1


def test_the_training_determines_each_joints_play_from_the_sensors(trained):
    model = ModelStore(trained / "models").load()
    play = joint_play_of(model)
    assert play is not None, model.joint_play_problem
    assert play.dofs == ("X", "Y", "Z") and play.joints == ("A1", "A2", "A3")
    # the simulated axes: scale · typical joint map, the arm rows' XYZ columns
    expected_map = np.asarray(AXIS_SCALE)[:3, None] * typical_joint_map()[:3, :3]
    assert np.abs(play.joint_map - expected_map).max() < 0.01 * np.abs(expected_map).max()
    configured = HardwareSettings().play * np.asarray(AXIS_SCALE[:3])  # ° per joint
    assert play.half_width == pytest.approx(configured, rel=TOLERANCE)


def test_every_version_of_the_training_keeps_its_joint_play(trained):
    """The aligned-delays version (when the training offered delays) is the same robot."""
    store = ModelStore(trained / "models")
    records = [store.load(v).joint_play for v in store.versions()]
    assert records and all(r == records[0] and r for r in records)
