"""The training's trace recorder: what it drops and when it says nothing was recorded."""

from __future__ import annotations

import time

import numpy as np
import pytest

from vsd.daemon.jobs import JobFailedError
from vsd.daemon.training import Recorder


class _Robot:
    """Telegrams 4 ms apart on the robot's clock (IPOC ms), received just now."""

    def __init__(self):
        self.ipoc = 1000

    def pose(self):
        self.ipoc += 4
        return time.monotonic(), np.zeros(6), self.ipoc


class _SilentHub:
    """One signal whose sensor has sent nothing yet (a camera still connecting)."""

    def newest(self):
        return np.array([-np.inf])

    def at(self, times):
        return np.full((len(times), 1), np.nan)


def test_the_poses_before_the_nominal_step_are_dropped_even_when_none_is_paired_yet():
    """Under load a sensor can still be connecting when the robot has settled: the poses
    of the settle wait for their signals (up to PAIR_WAIT). Dropping them is not "no
    robot telegram was recorded" (which failed vsd simulate's training at load 14)."""
    recorder = Recorder(_Robot(), _SilentHub(), np.eye(1), [0], time.monotonic())
    for _ in range(5):
        recorder.look()
    assert recorder.pending  # telegrams came, none paired yet
    recorder.discard()
    assert not recorder.pending and not recorder.rows
    with pytest.raises(JobFailedError, match="no robot telegram"):
        recorder.take()  # nothing since: that is worth a failure


class _AxesRobot(_Robot):
    """A robot over RSI that sends AIPos: the axes follow the pose."""

    def __init__(self):
        super().__init__()
        self.x = 0.0

    def pose_and_axes(self):
        self.ipoc += 10  # a row each (ROW_EVERY)
        self.x += 0.01
        pose = np.array([self.x, 0, 0, 0, 0, 0])
        return time.monotonic(), pose, np.array([2 * self.x, 0, 0, 0, 0, 0]), self.ipoc


def test_the_recorder_keeps_each_rows_axes_from_the_same_telegram():
    robot = _AxesRobot()
    recorder = Recorder(robot, _SilentHub(), np.eye(1), [0], time.monotonic())
    for _ in range(5):
        time.sleep(0.012)  # received as late as sent: the IPOC sets the instants
        recorder.look()
    poses, axes = recorder.kinematics()
    assert poses.shape == (5, 1) and axes.shape == (5, 6)
    assert np.allclose(axes[:, 0], 2 * poses[:, 0])


def test_a_robot_without_axes_records_nan_axes():
    recorder = Recorder(_Robot(), _SilentHub(), np.eye(1), [0], time.monotonic())
    for _ in range(6):
        time.sleep(0.01)
        recorder.look()
    poses, axes = recorder.kinematics()
    assert len(poses) == 3  # every second telegram at 4 ms
    assert np.isnan(axes).all()
    recorder.discard()
    assert len(recorder.kinematics()[0]) == 0


class _LateClockRobot(_Robot):
    """Telegrams received on a clock that reads 9000 s (a cell PC up for 2.5 h), no delay."""

    def pose(self):
        self.ipoc += 4
        return 9000.0 + (self.ipoc - 1004) / 1000.0, np.zeros(6), self.ipoc


def test_a_row_every_second_telegram_whatever_the_clocks_magnitude():
    """IPOCs 8 ms apart on a clock at 9000 s differed by a hair under 0.008 in floating
    point: the recorder took a row every third telegram (2 rows where 3 are due)."""
    recorder = Recorder(_LateClockRobot(), _SilentHub(), np.eye(1), [0], time.monotonic())
    for _ in range(6):
        recorder.look()
    assert len(recorder.kinematics()[0]) == 3
