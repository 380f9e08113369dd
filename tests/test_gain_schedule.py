"""The adaptive gain (``control.gain_schedule``, issue 20): high far from the target, low
near it, in the cell YAML and in the control law."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_simulate import _config_file
from vsd.config import ConfigError, load_config
from vsd.control.law import ControllerSettings, ProportionalController


def test_the_scheduled_gain_is_far_far_away_and_near_at_the_target():
    settings = ControllerSettings(schedule=(0.3, 1.0, 0.1))
    assert settings.gain_at(np.array([0.0, 0.0])) == pytest.approx(0.3)
    assert settings.gain_at(np.array([5.0, -0.01])) == pytest.approx(1.0, abs=1e-12)
    middle = settings.gain_at(np.array([0.0, -0.1]))  # one width out
    assert middle == pytest.approx(1.0 + (0.3 - 1.0) / np.e)
    assert settings.gain_at(np.array([np.nan])) == pytest.approx(0.3)  # fail closed
    assert ControllerSettings(gain=0.6).gain_at(np.array([3.0])) == 0.6


def test_the_controller_steps_by_the_scheduled_gain():
    law = ProportionalController(
        np.eye(2), ["X", "Y"], ControllerSettings(schedule=(0.2, 0.9, 0.05))
    )
    far = law.step(np.array([1.0, 0.0]), 0.0)
    np.testing.assert_allclose(far.correction, [-0.9 * 1.0 - (0.2 - 0.9) * np.exp(-20), 0.0])
    law.total[:] = 0
    near = law.step(np.array([0.01, 0.0]), 0.1)
    gain = 0.9 + (0.2 - 0.9) * np.exp(-0.2)
    np.testing.assert_allclose(near.correction, [-gain * 0.01, 0.0])


def test_a_gain_schedule_is_read_from_the_yaml_and_bad_ones_are_refused(tmp_path):
    path = _config_file(tmp_path)
    text = path.read_text()
    good = text.replace(
        "control:\n  gain: 0.7",
        "control:\n  gain: 0.7\n  gain_schedule: {near: 0.3, far: 1.0, width: 0.2}",
    )
    path.write_text(good)
    schedule = load_config(path).control.gain_schedule
    assert (schedule.near, schedule.far, schedule.width) == (0.3, 1.0, 0.2)
    path.write_text(good.replace("width: 0.2", "width: 0"))
    with pytest.raises(ConfigError) as refused:
        load_config(path)
    assert any("control.gain_schedule.width" in p for p in refused.value.problems)
