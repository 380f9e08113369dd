"""The sample clock on synthetic arrivals: a sensor's samples on its own axis (its cadence or
its timestamp), delivered in bursts, read late by a busy machine, with gaps, a restart and
a clock that drifts. Each sample's stamp is compared with the truth: when it was ready on
our clock plus the least delay of the link."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sensor import SampleClock

RATE = 750.0  # Hz: the simulated cell's optoNCDT
LINK = 0.0015  # s: the fixed, least delay of the link


def stream(
    seconds: float,
    *,
    burst: float = 0.02,
    late: float = 0.0,
    drift: float = 0.0,
    silent: tuple[float, float] | None = None,
    seed: int = 0,
):
    """Reads of a serial sensor: it measures at RATE (its crystal off by ``drift``) and hands
    what it has to the link every ``burst`` s; that hand-over reaches the reader late by up to
    ``late`` s (exponential, so some are on time: a busy sender, a buffering adapter, a
    reader woken late). Returns, per read, the arrival and the true times (our clock) at
    which its values were measured. During ``silent`` = (from, for) s the sensor measures
    but sends nothing: those values are lost."""
    rng = np.random.default_rng(seed)
    period = (1 + drift) / RATE
    measured = np.arange(int(seconds * RATE)) * period
    handed = np.arange(burst, seconds, burst)
    delays = np.minimum(rng.exponential(late / 4, len(handed)), late) if late else 0.0
    arrivals = np.maximum.accumulate(handed + delays) + LINK  # one port: in order
    reads, sent = [], 0
    for when, arrival in zip(handed, arrivals, strict=True):
        upto = int(np.searchsorted(measured, when, side="right"))
        chunk = measured[sent:upto]
        sent = upto
        if silent is not None:
            chunk = chunk[(chunk < silent[0]) | (chunk >= silent[0] + silent[1])]
        if len(chunk):
            reads.append((float(arrival), chunk))
    return reads


def run(clock: SampleClock, reads) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feeds the reads as the optoNCDT driver does (value n of the connection is n/RATE on the
    sensor's axis); returns stamps, truths and arrivals per value."""
    count, stamps, truths, arrivals = 0, [], [], []
    for arrival, measured in reads:
        axis = (count + np.arange(1, len(measured) + 1)) / RATE
        count += len(measured)
        stamps.append(clock.stamp(axis, arrival))
        truths.append(measured + LINK)
        arrivals.append(np.full(len(measured), arrival))
    return np.concatenate(stamps), np.concatenate(truths), np.concatenate(arrivals)


def test_bursts_and_late_sends_do_not_make_values_younger():
    reads = stream(10.0, burst=0.02, late=0.05, seed=1)
    stamps, truths, arrivals = run(SampleClock(window=1.0, gap=0.1), reads)
    error = stamps - truths
    # stamping at the read time (back-dated at the rate) would be this far off
    naive = np.concatenate([a - (len(m) - 1 - np.arange(len(m))) / RATE for a, m in reads])
    assert np.quantile(naive - truths, 0.9) > 0.01  # the scenario is a hard one
    settled = np.abs(error[int(RATE) :])  # once the first window's envelope is in
    # the least delayed of ~50 sends a second: a millisecond or two, where the read
    # time is off by 10 ms (median) to 30 ms (p90)
    assert np.median(settled) < 0.001 and np.quantile(settled, 0.99) < 0.003, settled.max()
    assert settled.max() < 0.004
    assert (stamps <= arrivals + 1e-12).all() and (np.diff(stamps) >= 0).all()


def test_the_envelope_forgets_a_burst_of_load_within_a_window():
    """0.8 s of every send 40 ms late: the envelope rises only once the last on-time read
    has left the window, and falls at once with the next on-time one."""
    reads = stream(6.0, burst=0.02, seed=2)
    arrivals = np.array([a for a, _ in reads])
    arrivals = np.maximum.accumulate(
        arrivals + np.where((arrivals >= 2) & (arrivals < 2.8), 0.04, 0)
    )
    reads = [(a, m) for a, (_, m) in zip(arrivals, reads, strict=True)]
    stamps, truths, _ = run(SampleClock(window=1.0, gap=0.1), reads)
    assert np.abs(stamps - truths).max() < 0.001  # a one-second window outlasts the load
    stamps, truths, _ = run(SampleClock(window=0.3, gap=0.1), reads)
    assert (stamps - truths).max() > 0.03  # a short window does not: its stamps rose …
    assert np.abs((stamps - truths)[truths > 2.9]).max() < 0.001  # … and fell back after


def test_drift_costs_at_most_drift_times_window():
    for drift in (-2e-4, 2e-4):
        reads = stream(60.0, burst=0.02, late=0.02, drift=drift, seed=3)
        stamps, truths, _ = run(SampleClock(window=1.0, gap=0.1), reads)
        # the stamps follow the drifting device; the axis (count/rate) misses it by the drift
        error = (stamps - truths)[int(RATE) :]
        # drift × window, the newest value's age at a hand-over (up to 1/RATE: the phase of
        # a drifting crystal wanders), and the least delay of the window's sends
        bound = abs(drift) * 1.0 + 1 / RATE + 0.001
        # over 60 s the axis itself has drifted by 12 ms: only the envelope keeps up
        assert abs(drift) * 60 > 0.01 and np.abs(error).max() < bound, (drift, np.abs(error).max())


def test_a_silent_sensor_restarts_the_axis():
    """Once the arrivals after the silence have stayed late for ``confirm`` seconds (a
    loss, not a late delivery), the values are stamped where they belong, not 0.5 s too
    early; until then too early (the safe side), never late."""
    reads = stream(5.0, burst=0.02, silent=(2.0, 0.5), seed=4)
    clock = SampleClock(window=1.0, gap=0.1, confirm=0.5)
    stamps, truths, _ = run(clock, reads)
    error = stamps - truths
    assert clock.resets == 1
    assert error.max() < 0.001 and error.min() > -0.5 - 0.021
    assert np.abs(error[truths > 2.5 + 0.5 + 0.03]).max() < 0.001


def test_a_short_loss_stamps_early_for_at_most_a_window_never_late():
    """40 values (53 ms) lost, less than the gap: the axis counts on, so the next values are
    stamped up to the loss too early (the safe side: data looks older) until the envelope
    from before the loss has left the window."""
    lost = 40 / RATE
    reads = stream(4.0, burst=0.02, silent=(2.0, lost), seed=5)
    clock = SampleClock(window=1.0, gap=0.1)
    stamps, truths, _ = run(clock, reads)
    error = stamps - truths
    assert clock.resets == 0
    assert error.max() < 0.001  # never late
    assert error.min() > -lost - 0.001
    assert np.abs(error[truths > 2.0 + lost + 1.05]).max() < 0.001


def test_a_device_time_that_goes_back_restarts_the_axis_and_stamps_stay_in_order():
    clock = SampleClock(window=1.0)
    first = clock.stamp(np.array([10.0, 10.01]), 100.01)
    assert first.tolist() == pytest.approx([100.0, 100.01])
    # the device restarted: its time begins at 0 again, 50 ms later
    again = clock.stamp(np.array([0.0, 0.01]), 100.06)
    assert clock.resets == 1 and again.tolist() == pytest.approx([100.05, 100.06])
    # a timestamped device: lost frames (a jump of its time) are no gap
    later = clock.stamp(np.array([0.5]), 100.55)
    assert clock.resets == 1 and later.tolist() == pytest.approx([100.55])
    # a stamp never goes backwards, nor beyond its arrival
    assert clock.stamp(np.array([0.51]), 100.58)[0] == pytest.approx(100.56)


def test_refuses_what_it_cannot_use():
    with pytest.raises(ValueError, match="window"):
        SampleClock(window=float("nan"))
    with pytest.raises(ValueError, match="gap"):
        SampleClock(gap=0.0)
    with pytest.raises(ValueError, match="confirmation"):
        SampleClock(gap=0.1, confirm=0.0)
    with pytest.raises(ValueError, match="finite"):
        SampleClock().stamp(np.array([float("inf")]), 1.0)
    assert len(SampleClock().stamp(np.array([]), 1.0)) == 0


def test_a_device_time_that_stands_still_stamps_each_sample_at_its_arrival():
    """A camera that leaves its timestamp at 0 gives no axis: the envelope must not hold an
    old arrival for every later frame."""
    clock = SampleClock(window=5.0)
    stamps = [float(clock.stamp(np.array([0.0]), t)[0]) for t in (1.0, 1.1, 1.2)]
    assert stamps == pytest.approx([1.0, 1.1, 1.2])


def test_a_hand_over_delivered_late_is_no_gap_and_stamps_nothing_late():
    """One hand-over held 150 ms by the sender (a starved thread, a buffering adapter) and
    the next ones queued behind it: the values were late, none was lost. Seen under load on
    the simulated cell: taken for a gap, the axis restarted at that late arrival and stamped
    the next values up to 150 ms late — a stop-and-go training then averaged values measured
    while the robot still moved as if taken after it stood."""
    reads = stream(4.0, burst=0.02, seed=6)
    arrivals = np.array([a for a, _ in reads])
    held = (arrivals > 2.0) & (arrivals < 2.0 + 0.02)  # one hand-over
    arrivals = np.maximum.accumulate(arrivals + np.where(held, 0.15, 0.0))  # one port
    reads = [(a, m) for a, (_, m) in zip(arrivals, reads, strict=True)]
    clock = SampleClock(window=1.0, gap=0.1)
    stamps, truths, _ = run(clock, reads)
    assert held.sum() == 1
    assert clock.resets == 0
    assert (stamps - truths).max() < 0.001  # never late


def test_hand_overs_late_for_a_while_are_no_gap_either():
    """Several hand-overs in a row each held 100–170 ms (what a 3964R training under load 16
    showed of the simulated lasers), then on time again: still no loss, nothing late."""
    reads = stream(4.0, burst=0.02, seed=7)
    arrivals = np.array([a for a, _ in reads])
    held = (arrivals > 2.0) & (arrivals < 2.4)
    extra = np.where(held, 0.10 + 0.07 * ((arrivals * 50) % 1), 0.0)
    arrivals = np.maximum.accumulate(arrivals + extra)
    reads = [(a, m) for a, (_, m) in zip(arrivals, reads, strict=True)]
    clock = SampleClock(window=1.0, gap=0.1)
    stamps, truths, _ = run(clock, reads)
    assert clock.resets == 0
    assert (stamps - truths).max() < 0.001
