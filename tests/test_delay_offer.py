"""The measured sample delay offered per signal (vsd.hysteresis.delay_offer) against the
cell physics with a known sensor delay."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.test_hysteresis import DELAY, _trace
from vsd.hysteresis import determine
from vsd.hysteresis.delay_offer import _offer, delay_offers, realigned


@pytest.fixture(scope="module")
def dual_speed():
    trace, _ = _trace(dual=(0.5, 2.0), seed=5)
    return determine([trace])


def test_a_dual_speed_training_offers_the_sensor_delay(dual_speed):
    offers = {o.signal: o for o in delay_offers(dual_speed, {})}
    offered = [o for o in offers.values() if o.offered is not None]
    assert offered, [o.reason for o in offers.values()]
    for o in offered:  # the lasers sample at 1.5 kHz: half a period more
        assert o.offered == pytest.approx(DELAY + 0.5 / 1500, abs=0.005)
        assert "set delay" in o.reason


def test_the_offer_adds_the_age_to_the_configured_delay_and_is_sure_or_nothing(dual_speed):
    configured = {name: 0.01 for name in dual_speed.signals}
    for o in delay_offers(dual_speed, configured):
        if o.offered is not None:
            assert o.offered == pytest.approx(0.01 + DELAY + 0.5 / 1500, abs=0.005)
    # one DOF alone, two speeds (no standard error), the robot model far off: not sure
    unsure = _offer("s", 0.0, np.array([0.03]), np.array([np.nan]), 0.08, 3.0, 0.005, 0.002)
    assert unsure.offered is None and "not sure" in unsure.reason
    fits = _offer("s", 0.02, np.array([0.001]), np.array([np.nan]), 0.001, 3.0, 0.005, 0.002)
    assert fits.offered is None and "fits" in fits.reason
    negative = _offer(
        "s", 0.0, np.array([-0.03, -0.031]), np.full(2, np.nan), None, 3, 0.005, 0.002
    )
    assert negative.offered is None and "outside" in negative.reason
    by_error = _offer("s", 0.0, np.array([0.03]), np.array([0.002]), None, 3.0, 0.005, 0.002)
    assert by_error.offered == pytest.approx(0.03) and by_error.stderr == pytest.approx(0.002)


def test_one_speed_offers_nothing(dual_speed):
    one_speed = replace(dual_speed, signal_model=None, robot_model=None)  # as one speed gives
    offers = delay_offers(one_speed, {"dx": 0.01})
    assert all(o.offered is None and o.reason == "one speed per DOF" for o in offers)
    assert {o.signal: o.configured for o in offers}["dx"] == 0.01


def test_the_realigned_trace_has_no_delay_left_to_measure(dual_speed):
    """A training with the sensors' 78 ms delay unconfigured: each signal realigned by the
    age measured, the analysis of the realigned trace measures no age worth offering."""
    trace, _ = _trace(dual=(0.5, 2.0), seed=5)
    offered = {o.signal: o.age for o in delay_offers(dual_speed, {}) if o.offered is not None}
    assert offered
    again = {o.signal: o for o in delay_offers(determine([realigned(trace, offered)]), {})}
    for name, age in offered.items():
        left = again[name].age
        assert left is not None and abs(left) < 0.1 * abs(age), (name, age, left)
        assert again[name].offered is None
    assert "realigned" in realigned(trace, offered).metadata
    with pytest.raises(ValueError, match="finite"):
        realigned(trace, {next(iter(offered)): float("nan")})
