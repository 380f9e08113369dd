"""The simulated lasers' physics ticks (simulators.cell_hardware): a batch never measures
again a moment an earlier batch had already sent.

Seen in a 3964R training under load 16: the robot's clock on ours is a lower envelope over
one second; once a starved second left that window, the robot's "now" slipped back by the
slip, and the next batch of a laser measured poses of the move the robot had finished
160 ms before (a dx value 0.41 mm off, sent after the robot stood)."""

from __future__ import annotations

import numpy as np

from simulators.cell_hardware import laser_ticks


def test_a_batch_ends_at_the_newest_tick_one_streamed_period_apart():
    ticks = laser_ticks(newest=1000, count=4, sensor_rate=750.0, rate=1500.0, after=900)
    np.testing.assert_array_equal(ticks, [998, 999, 1000, 1000])


def test_a_clock_that_slipped_back_repeats_the_last_pose_sent_never_an_older_one():
    first = laser_ticks(newest=1000, count=30, sensor_rate=1500.0, rate=1500.0, after=-1)
    slipped = laser_ticks(newest=1000 - 60, count=30, sensor_rate=1500.0, rate=1500.0, after=1000)
    assert first.max() == 1000 and len(slipped) == 30
    assert slipped.min() >= first.max()  # nothing measured again from before
    np.testing.assert_array_equal(slipped, np.full(30, 1000))
    partly = laser_ticks(newest=1010, count=30, sensor_rate=1500.0, rate=1500.0, after=1000)
    assert partly.min() == 1000 and partly.max() == 1010 and (np.diff(partly) >= 0).all()
