"""The signal hub: samples in, each signal on its own time axis (minus its sample delay),
interpolated at a robot pose's instant; fresh and stale signals; control signals that are
missing only where a signal they are made of is missing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sensor import Batch, Sample
from vsd.config import SignalConfig
from vsd.daemon.jobs import control_signals
from vsd.daemon.signals import TAIL_MARGIN, SignalHub, SignalRing
from vsd.evaluation.distance import median_distance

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
    assert "no object" in hub.rings["d"].counters.last_problem
    hub.on_sample(Sample("laser", 0.2, (np.zeros(3), np.zeros(3))))  # a profile, not a distance
    assert hub.rings["d"].counters.missing == 2
    assert "not a distance" in hub.rings["d"].counters.last_problem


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


def _hub(windows):
    signals = {
        f"w{w}": SignalConfig(sensor="laser", evaluation="distance", window=w) for w in windows
    }
    return SignalHub(signals, delays={f"w{w}": 0.001 * w for w in windows})


@settings(deadline=None)  # a busy machine must not fail it
@given(
    st.lists(st.floats(-100, 100) | st.just(float("nan")), min_size=1, max_size=60),
    st.lists(st.integers(1, 9), min_size=1, max_size=8),
)
def test_batches_are_evaluated_as_the_values_one_by_one_would_be(values, cuts):
    # reference: every value on its own, the median of the valid ones among the last w
    windows = (1, 2, 5)
    hub = _hub(windows)
    times = np.arange(len(values)) * 0.01
    at = 0
    for cut in [*cuts, len(values)]:
        piece = slice(at, min(at + cut, len(values)))
        missing = np.flatnonzero(np.isnan(values[piece]))
        errors = {"no object": missing} if len(missing) else {}
        hub.on_data(Batch("laser", times[piece], np.array(values[piece]), errors))
        at = piece.stop
    for w in windows:
        expected = [median_distance(values[: k + 1], w).value for k in range(len(values))]
        t, v = hub.rings[f"w{w}"].ordered()
        np.testing.assert_array_equal(v, expected)
        np.testing.assert_allclose(t, times - 0.001 * w)
        assert hub.rings[f"w{w}"].counters.missing == int(np.isnan(expected).sum())


def test_a_sample_and_a_batch_of_one_are_the_same():
    a, b = _hub((1, 3)), _hub((1, 3))
    for k, value in enumerate([1.0, float("nan"), 3.0, 7.0]):
        error = "too far" if np.isnan(value) else None
        a.on_sample(Sample("laser", k, value, error))
        errors = {error: np.array([0])} if error else {}
        b.on_batch(Batch("laser", np.array([k], float), np.array([value]), errors))
    for name in ("w1", "w3"):
        np.testing.assert_array_equal(a.rings[name].ordered()[1], b.rings[name].ordered()[1])
    assert a.rings["w1"].counters.last_problem == "too far" == b.rings["w1"].counters.last_problem
    assert list(a.rings["w3"].ordered()[1]) == [1.0, 1.0, 2.0, 5.0]


@settings(deadline=None)  # a busy machine must not fail it
@given(st.lists(st.integers(0, 40), max_size=12), st.integers(1, 16))
def test_a_ring_extended_in_pieces_holds_what_adding_one_by_one_holds(sizes, capacity):
    one, many = SignalRing("a", capacity), SignalRing("b", capacity)
    start = 0
    for size in sizes:
        values = np.arange(start, start + size, dtype=float)
        for v in values:
            one.add(v, -v)
        many.extend(values, -values)
        start += size
        assert one.count == many.count and one.counters.values == many.counters.values
        np.testing.assert_array_equal(one.ordered()[0], many.ordered()[0])
        np.testing.assert_array_equal(one.ordered()[1], many.ordered()[1])


def test_an_idle_hub_evaluates_a_profile_per_period_and_every_one_while_working():
    from vsd.daemon.signals import IDLE_PERIOD

    hub = SignalHub(SIGNALS)
    x = np.linspace(-10, 10, 401)
    profile = (x, np.where(x < 1.0, 20.0, 0.0))
    step = IDLE_PERIOD / 5  # five profiles per idle period
    times = np.arange(40) * step
    hub.pace(False)  # the cell waits for a job
    for t in times[:20]:
        hub.on_sample(Sample("stripe", t, profile))
    hub.on_data(Batch("laser", times[:20].copy(), np.ones(20)))
    evaluated, _ = hub.rings["edge"].ordered()
    np.testing.assert_allclose(np.diff(evaluated), IDLE_PERIOD)  # one per period
    assert hub.rings["d"].counters.values == 20  # distances in full, idle or not
    hub.pace(True)  # a job: every profile
    for t in times[20:]:
        hub.on_sample(Sample("stripe", t, profile))
    evaluated, values = hub.rings["edge"].ordered()
    np.testing.assert_array_equal(evaluated[-20:], times[20:])
    assert values[-1] == pytest.approx(1.0, abs=0.06)


def test_a_rings_tail_is_the_ordered_rings_newest_part_back_past_the_start():
    ring = SignalRing("a", capacity=300)
    assert [len(x) for x in ring.tail(0.0)] == [0, 0]
    for k in range(1000):  # wrapped more than three times; 100 values a second
        ring.add(k * 0.01, float(k))
    times, values = ring.ordered()
    for start in (9.5, 8.0, 5.0, -1.0):
        tail_times, tail_values = ring.tail(start)
        n = len(tail_times)
        np.testing.assert_array_equal(tail_times, times[-n:])
        np.testing.assert_array_equal(tail_values, values[-n:])
        assert n == len(times) or tail_times[0] <= start - TAIL_MARGIN
