"""The sample clock with round trips that read the device's time (a GigE camera's timestamp
latch), on synthetic events against the truth: a camera whose every frame leaves 60-150 ms
after its exposure (what the envelope alone cannot see through), long and short round
trips, drift, a device that restarts its clock, a latch that stops answering."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.sensor import DRIFT, SampleClock

RATE = 10.0  # Hz: the simulated cell's camera
BOOT = 5.0  # s: the device's clock counts from its boot, before ours began


def camera(
    seconds: float,
    *,
    lag: tuple[float, float] = (0.06, 0.15),
    drift: float = 0.0,
    latch_every: float | None = 1.0,
    round_trips: tuple[float, ...] = (0.03, 0.05, 0.0004, 0.08),
    latch_until: float = math.inf,
    restart_at: float | None = None,
    seed: int = 0,
):
    """Events in time order: ("frame", arrival, device time, exposure) for a frame exposed
    at ``exposure`` (our clock) and sent ``lag`` later, and ("latch", sent, received,
    device time) for a round trip of one of ``round_trips`` (in turn) that latched the
    device's time at a random moment inside it. The device's clock runs ``drift`` fast
    and, with ``restart_at``, starts again at 0 then (a restarted camera)."""
    rng = np.random.default_rng(seed)

    def device(t: float) -> float:
        if restart_at is not None and t >= restart_at:
            return (t - restart_at) * (1 + drift)
        return (BOOT + t) * (1 + drift)

    events = []
    for k in range(int(seconds * RATE)):
        exposure = k / RATE
        arrival = exposure + rng.uniform(*lag)
        events.append((arrival, "frame", arrival, device(exposure), exposure))
    if latch_every is not None:
        for j in range(int(min(seconds, latch_until) / latch_every)):
            sent = 0.037 + j * latch_every
            trip = round_trips[j % len(round_trips)]
            latched = sent + rng.uniform(0, trip)
            events.append((sent + trip, "latch", sent, sent + trip, device(latched)))
    return [event[1:] for event in sorted(events, key=lambda e: e[0])]


def play(clock: SampleClock, events):
    """Stamps, exposures and arrivals of the frames, and the bound at each (or None)."""
    stamps, truths, arrivals, bounds = [], [], [], []
    for kind, a, b, c in events:
        if kind == "latch":
            clock.observe(a, b, c)
            continue
        stamps.append(float(clock.stamp(np.array([b]), a)[0]))
        truths.append(c)
        arrivals.append(a)
        bounds.append(clock.bound(a))
    return np.array(stamps), np.array(truths), np.array(arrivals), bounds


def test_the_envelope_alone_cannot_see_through_frames_that_are_all_late():
    """The case the latch is for: no frame leaves within 60 ms of its exposure."""
    stamps, truths, arrivals, _ = play(SampleClock(window=5.0), camera(30.0, latch_every=None))
    assert (stamps - truths)[int(RATE) :].min() > 0.059  # every stamp 60 ms late or more
    assert (stamps <= arrivals).all()


def test_a_short_round_trip_ties_the_clocks_whatever_the_frames_lag():
    clock = SampleClock(window=5.0)
    stamps, truths, arrivals, bounds = play(clock, camera(30.0))
    error = stamps - truths
    first = next(k for k, b in enumerate(bounds) if b is not None and b[1] - b[0] < 0.001)
    # from the first short round trip (0.4 ms) on, the stamps are the exposures ± half of
    # it (plus the drift it may have had since, DRIFT × 1 s)
    assert first < 4 * RATE
    assert np.abs(error[first:]).max() <= 0.0002 + DRIFT * 4.0, np.abs(error[first:]).max()
    # and the truth (ours − the device's: −BOOT, no drift here) was inside every bound
    assert all(b is not None and b[0] <= -BOOT <= b[1] for b in bounds[first:])
    assert clock.kept >= 1 and clock.jumps == 0
    assert (stamps <= arrivals).all() and (np.diff(stamps) >= 0).all()


def test_only_long_round_trips_leave_the_frames_stamped_as_the_envelope_has_them():
    """Round trips longer than ``max_round_trip`` (a busy machine) say too little: kept
    none, the stamps are the envelope's, exactly."""
    events = camera(20.0, round_trips=(0.03, 0.05, 0.08))
    with_latch = SampleClock(window=5.0)
    stamps, *_ = play(with_latch, events)
    alone, *_ = play(SampleClock(window=5.0), [e for e in events if e[0] == "frame"])
    assert with_latch.observed == 20 and with_latch.kept == 0
    assert stamps.tolist() == alone.tolist()


def test_round_trips_of_a_few_milliseconds_bound_the_stamps_by_half_of_them():
    clock = SampleClock(window=5.0)
    stamps, truths, _, bounds = play(clock, camera(30.0, round_trips=(0.012, 0.008, 0.015)))
    error = (stamps - truths)[int(2 * RATE) :]
    # the truth within [sent, received] of the best round trips: at most the widest half
    assert np.abs(error).max() <= 0.008 / 2 + 0.0001, np.abs(error).max()
    # far better than the 60 ms or more of the envelope
    assert all(b is not None and b[1] - b[0] <= 0.008 + 0.0001 for b in bounds[int(2 * RATE) :])


@pytest.mark.parametrize("drift", [-1.5e-4, 1.5e-4, -4e-4, 4e-4])
def test_drift_over_a_minute_costs_at_most_drift_times_the_latch_period(drift):
    """±150 ppm (within DRIFT) and ±400 ppm (beyond it: the intersection of old round trips
    goes empty, the newest alone is used): the stamps follow the drifting clock."""
    clock = SampleClock(window=5.0)
    stamps, truths, arrivals, _ = play(clock, camera(60.0, drift=drift, round_trips=(0.0004,)))
    error = (stamps - truths)[int(RATE) :]
    # the axis itself drifts by up to 24 ms over the minute; the latch keeps up to the
    # round trip plus the drift since the last latch (1 s)
    assert abs(drift) * (60 + BOOT) > 0.009
    assert np.abs(error).max() <= 0.0004 + abs(drift) * 1.0 + 1e-5, np.abs(error).max()
    assert (stamps <= arrivals).all() and (np.diff(stamps) >= 0).all()


def test_a_device_that_restarts_its_clock_is_tied_again_by_its_next_round_trip():
    clock = SampleClock(window=5.0)
    restart = 20.02
    stamps, truths, arrivals, _ = play(
        clock, camera(40.0, restart_at=restart, round_trips=(0.0004,))
    )
    error = stamps - truths
    assert clock.resets >= 1
    # (a frame exposed before the restart that arrives after the next latch cannot be
    # tied: that latch says the device's time is elsewhere; it is stamped at its arrival)
    before = arrivals < restart
    assert np.abs(error[before][int(RATE) :]).max() < 0.0005
    # after the restart: stamped at arrival (a new axis) until the next latch, then tied
    after = truths >= restart + 1.1
    assert np.abs(error[after]).max() < 0.0005
    # never later than the arrival, never backwards, through the restart too
    assert (stamps <= arrivals).all() and (np.diff(stamps) >= 0).all()


def test_a_latch_that_stops_answering_falls_back_to_the_envelope_after_the_bound_window():
    clock = SampleClock(window=5.0, bound_window=10.0)
    stamps, truths, _, bounds = play(clock, camera(40.0, round_trips=(0.0004,), latch_until=15.0))
    error = stamps - truths
    # while the last latch is younger than the bound window, still tied …
    tied = (truths > 2.0) & (truths < 14.04 + 10.0 - 0.2)
    assert np.abs(error[tied]).max() < 0.0005
    # … then the envelope's stamps again (60 ms late or more), not a stale tie
    assert bounds[-1] is None and error[truths > 26.0].min() > 0.059


def test_a_round_trip_outside_the_bound_says_the_device_time_jumped():
    clock = SampleClock(window=5.0)
    assert clock.observe(10.0, 10.0004, 3.0)  # offset in [7.0, 7.0004]
    assert clock.bound(10.0004) == pytest.approx((7.0, 7.0004), abs=1e-6)
    assert not clock.observe(11.0, 11.002, 4.001)  # wider: nothing narrower
    assert clock.observe(12.0, 12.0002, 0.5)  # offset 11.5: the device's time jumped
    assert clock.jumps == 1 and clock.bound(12.0002) == pytest.approx((11.5, 11.5002), abs=1e-6)
    # a frame that would have been ready after it arrived contradicts the bound
    stamp = clock.stamp(np.array([0.6]), 12.05)  # ready at 12.1 by the bound
    assert clock.jumps == 2 and clock.bound(12.05) is None
    assert float(stamp[0]) == pytest.approx(12.05)


def test_refuses_round_trips_it_cannot_use():
    clock = SampleClock()
    with pytest.raises(ValueError, match="finite"):
        clock.observe(1.0, float("nan"), 0.0)
    with pytest.raises(ValueError, match="before it was sent"):
        clock.observe(1.0, 0.9, 0.0)
    for bad in (
        {"bound_window": 0.0},
        {"drift": -1e-6},
        {"drift": math.inf},
        {"max_round_trip": 0.0},
    ):
        with pytest.raises(ValueError):
            SampleClock(**bad)


@given(
    drift=st.floats(-DRIFT, DRIFT),
    trips=st.lists(st.floats(1e-5, 0.019), min_size=1, max_size=40),
    at=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40),
    gaps=st.lists(st.floats(0.01, 5.0), min_size=1, max_size=40),
)
def test_the_true_offset_is_always_inside_the_bound(drift, trips, at, gaps):
    """Any round trips (within max_round_trip), latched anywhere inside them, by a clock
    drifting within DRIFT: the bound always holds the true offset."""
    clock = SampleClock(window=1.0)
    t = 0.0
    for k, trip in enumerate(trips):
        t += gaps[k % len(gaps)]
        latched = t + at[k % len(at)] * trip
        clock.observe(t, t + trip, (BOOT + latched) * (1 + drift))
        bound = clock.bound(t + trip)
        truth = (t + trip) - (BOOT + t + trip) * (1 + drift)  # ours − the device's, now
        assert bound is not None and bound[0] - 1e-9 <= truth <= bound[1] + 1e-9
    assert clock.jumps == 0
