"""The signal hub: samples in, each signal on its own time axis (minus its sample delay),
interpolated at a robot pose's instant; fresh and stale signals; control signals that are
missing only where a signal they are made of is missing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.sensor import Sample
from vsd.config import SignalConfig
from vsd.daemon.jobs import control_signals
from vsd.daemon.signals import SignalHub

SIGNALS = {
    "d": SignalConfig(sensor="laser", evaluation="distance"),
    "edge": SignalConfig(sensor="stripe", evaluation="edge_position"),
}


def _feed_ramp(hub, times, slope=10.0, sensor="laser"):
    for t in times:
        hub.on_sample(Sample(sensor, t, slope * t))


def test_a_signal_is_interpolated_on_its_own_time_axis_shifted_by_its_delay():
    hub = SignalHub(SIGNALS, delays={"d": 0.02})
    _feed_ramp(hub, np.arange(0.0, 1.0, 1 / 750))  # received at t, taken at t − 0.02
    values = hub.at([0.3, 0.5001])[:, 0]
    # the raw data at an instant is what arrived 20 ms later
    np.testing.assert_allclose(values, 10.0 * (np.array([0.3, 0.5001]) + 0.02), atol=1e-9)
    assert np.isnan(hub.at([5.0])[0, 0])  # after the newest value: not known yet
    assert np.isnan(hub.at([0.5])[0, 1])  # the edge signal has no values at all


def test_fresh_and_stale_signals_and_means_since_a_moment():
    hub = SignalHub(SIGNALS)
    _feed_ramp(hub, np.arange(0.0, 1.0, 0.01), slope=0.0)
    x = np.linspace(-10, 10, 401)
    hub.on_sample(Sample("stripe", 0.2, (x, np.where(x < 1.0, 20.0, 0.0))))
    values, _, stale = hub.latest(now=1.0, max_age=0.5)
    assert stale == ["edge"] and values[1] == pytest.approx(1.0, abs=0.06)
    assert list(hub.since(0.5)) == [49, 0]
    assert hub.mean_since(0.5)[0] == 0.0 and np.isnan(hub.mean_since(0.5)[1])


def test_bad_data_is_counted_never_raised():
    hub = SignalHub(SIGNALS)
    hub.on_sample(Sample("stripe", 0.1, (np.zeros(3), np.zeros(5))))  # x and z disagree
    hub.on_sample(Sample("laser", 0.1, float("nan"), error="no object"))
    hub.on_sample(Sample("unknown", 0.1, 1.0))  # a sensor no signal reads: ignored
    assert hub.rings["edge"].counters.missing == 1
    assert (
        hub.rings["d"].counters.missing == 1 and "no object" in hub.rings["d"].counters.last_problem
    )


@given(
    st.lists(st.floats(-100, 100) | st.just(float("nan")), min_size=3, max_size=3),
)
def test_a_control_signal_is_missing_only_where_one_of_its_signals_is(values):
    C = np.array([[1.0, 0.5, 0.0], [-1.0, 0.5, 0.0], [0.0, 0.0, 2.0]])  # 3 signals → 3
    out = control_signals(np.array(values), C)
    s = np.array(values)
    for j in range(3):
        used = C[:, j] != 0
        if np.any(np.isnan(s[used])):
            assert np.isnan(out[j])
        else:
            assert out[j] == pytest.approx(float(np.sum(s[used] * C[used, j])))
