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
