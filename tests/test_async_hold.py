"""The async stop criterion (issue 20), on sample instants as the clock: the hold is judged
on contiguous samples of a standing robot, from the data's own times; a sample inside the
stand band does not move the robot, so the next one can be standing."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.control.hold import STAND_SHARE, StandingHold, moves


def _hold(hold: float = 0.12) -> StandingHold:
    return StandingHold(hold)


def test_two_contiguous_standing_samples_inside_hold_for_their_whole_data_span():
    hold = _hold()
    # 10 Hz samples: the window of each is (previous instant, its instant]
    assert not hold.feed(1.0, 1.1, still=True, inside=True)  # 0.1 s of data: not yet
    assert hold.feed(1.1, 1.2, still=True, inside=True)  # 0.2 s ≥ 0.12 s


def test_a_moving_or_outside_sample_restarts_the_hold_and_names_why():
    hold = _hold()
    hold.feed(1.0, 1.1, still=True, inside=True)
    assert not hold.feed(1.1, 1.2, still=False, inside=True)
    assert hold.why == "moving"
    assert not hold.feed(1.2, 1.3, still=True, inside=True)  # counts anew from 1.2
    assert not hold.feed(1.3, 1.4, still=True, inside=False)
    assert hold.why == "outside"
    assert not hold.feed(1.4, 1.5, still=True, inside=True)
    assert hold.feed(1.5, 1.6, still=True, inside=True)


def test_a_gap_between_samples_restarts_the_hold():
    # a dropped window (a stall: its data not trusted) leaves data time the hold did not see
    hold = _hold()
    hold.feed(1.0, 1.1, still=True, inside=True)
    assert not hold.feed(1.3, 1.4, still=True, inside=True)
    assert hold.why == "gap"
    assert hold.feed(1.4, 1.5, still=True, inside=True)


def test_restart_and_a_zero_hold():
    hold = _hold()
    hold.feed(1.0, 1.1, still=True, inside=True)
    hold.restart("stall")
    assert hold.why == "stall"
    assert not hold.feed(1.1, 1.15, still=True, inside=True)
    assert _hold(0.0).feed(2.0, 2.1, still=True, inside=True)  # one standing sample is enough


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_times_never_hold(bad):
    hold = _hold(0.0)
    assert not hold.feed(bad, 1.0, still=True, inside=True)
    assert not hold.feed(1.0, bad, still=True, inside=True)
    with pytest.raises(ValueError):
        StandingHold(bad)


def test_a_sample_moves_the_robot_only_outside_the_stand_band():
    tolerance = np.array([0.01, 0.01])
    band = STAND_SHARE * tolerance[0]
    assert 0 < STAND_SHARE < 1  # narrower than the tolerance: the robot rests with a margin
    assert not moves(np.array([0.9 * band, -band]), tolerance)
    assert moves(np.array([0.9 * band, -1.1 * band]), tolerance)  # inside, near the edge
    assert moves(np.array([0.02, 0.0]), tolerance)
    assert not moves(np.array([0.004, -0.005]), tolerance, share=0.5)  # a band of one's own
    assert not moves(np.array([np.nan, 0.0]), tolerance)  # fail closed: hold still
