"""Stamps of a fixed-rate sensor without a clock (optoNCDT): from its sample count and the
least-delayed read, not from each read's time — on a manual clock, with the late reads a
busy machine makes (issue 19: the training measured a 15 ms sample delay that the sensor
did not have)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.optoncdt.driver import OptoNcdtDriver
from drivers.stream_clock import DeviceClock, RateClock

RATE = 750.0


def _reads(rng, seconds=6.0, batch=0.004, late=lambda rng: rng.exponential(0.015)):
    """(read time, values, true times): the sensor sends ``batch`` seconds of values at a
    time; each read comes late by a random wait (mean 15 ms)."""
    out, sent, previous = [], 0, 0.0
    for t in np.arange(batch, seconds, batch):
        count = round(t * RATE) - sent
        true = (sent + np.arange(count)) / RATE
        sent += count
        previous = max(previous, (sent - 1) / RATE + late(rng))  # a stream is read in order
        out.append((previous, count, true))
    return out


def _stamped(stamp, reads):
    errors = []
    for received, count, true in reads:
        errors.append(stamp(received, count) - true)
    return np.concatenate(errors)


def test_stamps_from_the_sample_count_are_not_late_by_the_reads_wait(rng):
    reads = _reads(rng)
    driver = OptoNcdtDriver("d", "loop://", model="ild1402", rate=RATE)
    err = _stamped(lambda r, n: driver._batch(r, [8000] * n).received, reads)
    settled = err[len(err) // 4 :]  # after the first window
    assert np.abs(np.median(settled)) < 0.001  # back-dating from the read time: ~15 ms
    assert np.all(err >= -1e-9)  # never before the value was measured


def test_a_pause_of_the_sensor_starts_the_clock_afresh():
    clock = RateClock(RATE)
    for k in range(200):  # 0.8 s of values, 3 per 4 ms, read on time
        clock.stamps(0.004 * (k + 1), 3)
    # silent for 0.5 s (values lost, not sent later): once reads stay late for HOLD, the
    # clock starts again from them
    t = 1.3
    for _ in range(200):
        t += 0.004
        stamps = clock.stamps(t, 3)
    assert stamps[-1] == pytest.approx(t)
    assert stamps[0] == pytest.approx(t - 2 / RATE)


def test_a_stalled_reader_reads_a_backlog_with_its_true_times():
    """The loop stalls 0.3 s; the values queued meanwhile are read at once afterwards:
    stamped when they were measured, not as new (what made a false "converged")."""
    clock = RateClock(RATE)
    for k in range(250):  # 1 s, on time
        clock.stamps(0.004 * (k + 1), 3)
    stamps = clock.stamps(1.3, 225)  # 0.3 s of values, read at once at 1.3 s
    true = (751 + np.arange(225)) / RATE  # (value i is measured at (i + 1) / RATE here)
    np.testing.assert_allclose(stamps, true, atol=1e-9)


def test_stamps_never_pass_the_read_time_nor_go_back():
    clock = RateClock(RATE)
    last = -np.inf
    for received in (0.01, 0.011, 0.0115, 0.03, 0.0301):
        stamps = clock.stamps(received, 4)
        assert stamps.max() <= received and stamps.min() >= last
        assert np.all(np.diff(stamps) >= 0)
        last = stamps[-1]


def test_device_time_stamps_are_not_late_by_the_reads_wait_and_a_bad_clock_is_ignored(rng):
    clock = DeviceClock()
    true = np.arange(0.0, 4.0, 0.01)  # a profile every 10 ms, stamped by the device at +3 s
    received = np.maximum.accumulate(true + rng.exponential(0.015, len(true)))
    err = np.array([clock.stamp(r, t + 3.0) for r, t in zip(received, true, strict=True)]) - true
    assert np.abs(np.median(err[100:])) < 0.001 and np.all(err >= -1e-9)
    stuck = DeviceClock()  # a device time that does not advance is not a clock
    assert [stuck.stamp(r, 0.0) for r in (1.0, 1.04, 1.08)] == [1.0, 1.04, 1.08]


def test_the_hub_puts_a_sensors_device_time_on_our_clock():
    from drivers.sensor import Sample
    from vsd.config import SignalConfig
    from vsd.daemon.signals import SignalHub

    hub = SignalHub({"gap": SignalConfig(sensor="g", evaluation="edge_position")})
    x = np.linspace(-2.0, 2.0, 41)
    z = np.where(np.abs(x) < 0.5, np.nan, 0.0)
    for k, late in enumerate([0.0, 0.03, 0.02, 0.05]):  # read times late by these
        hub.on_sample(Sample("g", 10.0 + 0.01 * k + late, (x, z), device_time=0.01 * k))
    times = hub.rings["gap"].times[: hub.rings["gap"].count]
    np.testing.assert_allclose(times, 10.0 + 0.01 * np.arange(4), atol=1e-9)
