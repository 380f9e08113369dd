"""optoNCDT: byte vectors of the protocol document, decoders on arbitrary bytes, and the
driver against the simulator over a pty, with every injected fault."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import threading

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from drivers.optoncdt import protocol as p
from drivers.optoncdt.driver import IDLE_READ_AHEAD, OptoNcdtDriver, next_tick
from drivers.sensor import Health, driver_class
from simulators.optoncdt import Faults, OptoNcdtSimulator
from tests.driver_runs import stream
from tests.realtime import WakeFloor


def test_ild1402_value_and_command_vectors():
    assert p.ild1402_encode(0) == b"\x80\x00"
    assert p.ild1402_encode(16383) == b"\xff\x7f"
    assert p.ild1402_encode(8184) == bytes([0x80 | 63, 120])
    # SET_SCANRATE 0 (1500 Hz): "+++\r" "ILD1" (0x2085 << 16 | 3) 0
    assert p.ild1402_command("SET_SCANRATE", 0).hex() == "2b2b2b0d494c44312085000300000000"
    assert p.ild1402_command("DAT_OUT_ON").hex() == "2b2b2b0d494c443120770002"
    assert p.ild1402_reply("DAT_OUT_ON") == b"ILD1" + bytes.fromhex("a0770002") + b"  \r\n"
    # distances: the formula of the document and its error codes
    assert p.ild1402_distance(161, 50).distance == pytest.approx((161 * 1.02 / 16368 - 0.01) * 50)
    assert p.ild1402_distance(16207, 10).distance == pytest.approx(
        (16207 * 1.02 / 16368 - 0.01) * 10
    )
    assert p.ild1402_distance(8184, 50, mid=True).distance == pytest.approx(
        (8184 * 1.02 / 16368 - 0.51) * 50
    )
    reading = p.ild1402_distance(16374, 50)
    assert math.isnan(reading.distance) and reading.error == "too far"
    assert p.ild1402_value(p.ild1402_distance(5000, 50).distance, 50) == 5000


def test_ild1320_value_vectors():
    # L 00xxxxxx, M 01xxxxxx, H 1x (D17 D16) D15..D12
    assert p.ild1320_encode(643) == bytes([643 & 0x3F, 0x40 | (643 >> 6), 0x80])
    assert p.ild1320_encode(262076) == bytes(
        [262076 & 0x3F, 0x40 | ((262076 >> 6) & 0x3F), 0x80 | ((262076 >> 12) & 0x0F) | (3 << 4)]
    )
    assert p.ild1320_distance(643, 25).distance == pytest.approx((643 * 102 / 65520 - 1) * 0.25)
    assert p.ild1320_distance(64877, 25).distance == pytest.approx(25.0, abs=0.01)
    assert p.ild1320_distance(262076, 25).error == "no peak"
    decoder = p.Ild1320Decoder()
    values, _ = decoder.feed(b"".join(p.ild1320_encode(v) for v in (0, 643, 65520, 262082)))
    assert values == [0, 643, 65520, 262082]


@pytest.mark.parametrize("decoder", [p.Ild1402Decoder, p.Ild1320Decoder])
@given(st.binary(max_size=300))
def test_decoders_take_any_bytes(decoder, data):
    values, _ = decoder().feed(data)
    limit = 1 << 14 if decoder is p.Ild1402Decoder else 1 << 18
    assert all(0 <= v < limit for v in values)


@given(
    st.lists(st.integers(0, 16383), min_size=1, max_size=50),
    st.binary(max_size=20),
    st.integers(1, 7),
)
def test_ild1402_resynchronises_after_garbage_and_splits_replies(values, junk, split):
    assume(p.REPLY_START not in junk)  # junk that spells a reply start is taken for one
    stream = (
        junk
        + b"".join(p.ild1402_encode(v) for v in values[:3])
        + p.ild1402_reply("GET_INFO", b"MR: 50")
        + b"".join(p.ild1402_encode(v) for v in values[3:])
    )
    decoder = p.Ild1402Decoder()
    got, replies = [], []
    for i in range(0, len(stream), split):
        v, r = decoder.feed(stream[i : i + split])
        got += v
        replies += r
    assert replies == [p.ild1402_reply("GET_INFO", b"MR: 50")]
    assert got[-len(values) :] == values or got[-(len(values) - 1) :] == values[1:]


def _feed_split(decoder, stream: bytes, split: int):
    got, replies = [], []
    for i in range(0, len(stream), split):
        v, r = decoder.feed(stream[i : i + split])
        got += v
        replies += r
    return got, replies


def test_ild1402_an_ild1_inside_garbage_does_not_hold_the_values():
    # the reproducer: "ILD1" in line noise used to hold every value after it until
    # a terminator or 4 KiB arrived (1.4 s of data at 1.5 kHz)
    values = list(range(100, 1100))
    decoder = p.Ild1402Decoder()
    got, replies = _feed_split(
        decoder, b"\x13ILD1\x07" + b"".join(p.ild1402_encode(v) for v in values), 2
    )
    assert got == values and replies == []
    assert decoder.framing_errors == 6  # the noise, byte by byte
    # a header that fits ("ILD1", 0xA0, a code, a count) is disproved by the first H byte
    got, _ = p.Ild1402Decoder().feed(b"ILD1\xa0\x49\x00\x02MR" + p.ild1402_encode(777))
    assert got[-1] == 777


VALUES_1402 = st.lists(st.integers(0, 16383), min_size=1, max_size=40)


@settings(deadline=None)  # a busy machine must not fail it
@given(st.binary(max_size=80), VALUES_1402, st.integers(1, 9))
def test_ild1402_a_valid_value_after_any_garbage_is_decoded(junk, values, split):
    # at the latest when the next value begins: garbage ending in "ILD1" 0xA0 and a value
    # whose bytes fit a reply header's next two ("SET_BAUDRATE" 0x80, count 0x00) is
    # disproved by the following H byte
    decoder = p.Ild1402Decoder()
    stream = junk + b"".join(p.ild1402_encode(v) for v in values) + b"\x80"
    got, _ = _feed_split(decoder, stream, split)
    assert got[-len(values) :] == values
    assert len(decoder._reply) <= p.MAX_REPLY


@settings(deadline=None)  # a busy machine must not fail it
@given(st.binary(max_size=80), st.lists(st.integers(0, 262143), min_size=1, max_size=40))
def test_ild1320_a_valid_value_after_any_garbage_is_decoded(junk, values):
    decoder = p.Ild1320Decoder()
    got, _ = decoder.feed(junk + b"".join(p.ild1320_encode(v) for v in values))
    assert got[-len(values) :] == values


@settings(deadline=None)  # a busy machine must not fail it
@given(st.lists(st.integers(0, 262143), max_size=30), st.integers(0, 30), st.integers(1, 9))
def test_ild1320_values_streamed_amid_a_reply_are_decoded(values, where, split):
    # a sensor that still streams while it answers (reconnecting to a running sensor)
    text = b"Name: ILD1320-50\r\nMeasuring range: 50 mm\r\n->"
    encoded = [p.ild1320_encode(v) for v in values]
    stream = b"".join(encoded[:where]) + text[:20] + b"".join(encoded[where:]) + text[20:]
    decoder = p.Ild1320Decoder()
    decoder.expect_reply()
    got, replies = _feed_split(decoder, stream, split)
    assert got == values and replies == [text]
    assert decoder.framing_errors == 0 and decoder.awaiting == 0


@settings(deadline=None)  # a busy machine must not fail it
@pytest.mark.parametrize("decoder", [p.Ild1402Decoder, p.Ild1320Decoder])
@given(st.lists(st.binary(max_size=60), max_size=8), st.booleans())
def test_decoders_take_any_bytes_in_any_pieces(decoder, pieces, awaiting):
    d = decoder()
    if awaiting and decoder is p.Ild1320Decoder:
        d.expect_reply()
    for piece in pieces:
        values, replies = d.feed(piece)  # never raises
        assert all(isinstance(v, int) for v in values)
        assert all(isinstance(r, bytes) for r in replies)
    assert len(d._reply) <= max(p.MAX_REPLY, p.MAX_TEXT_REPLY)


@settings(deadline=None)  # a busy machine must not fail it
@given(st.binary(min_size=32, max_size=400).filter(lambda b: 0x49 not in b), st.binary(max_size=3))
def test_ild1402_decoding_a_block_at_once_equals_byte_by_byte(data, before):
    # a chunk without a possible reply start is decoded with array operations
    whole, single = p.Ild1402Decoder(), p.Ild1402Decoder()
    whole.feed(before)
    single.feed(before)
    got = whole.feed(data)[0]
    expected = [v for i in range(len(data)) for v in single.feed(data[i : i + 1])[0]]
    assert got == expected and whole.framing_errors == single.framing_errors
    assert whole._high == single._high


def _source(t: float) -> float:
    return 65.0 + 2.0 * math.sin(2 * math.pi * t)


async def _run(simulator, seconds: float, model: str | None = None, **kw):
    model = model or simulator.model
    rate = simulator.rate if model == simulator.model else 1500.0
    driver = OptoNcdtDriver("d1", simulator.port, model=model, rate=rate, start_of_range=40.0, **kw)
    samples, health = await stream(driver, seconds)
    return driver, samples, health


@pytest.mark.parametrize("model", ["ild1402", "ild1320"])
@pytest.mark.realtime
def test_driver_streams_what_the_sensor_measures(model):
    with WakeFloor() as wake, OptoNcdtSimulator(_source, model=model) as sim:
        driver, samples, _ = asyncio.run(_run(sim, 0.8))
        sent = sim.values_sent
    assert driver.health == Health.STREAMING and driver.counters.reconnects == 0
    # most of what the simulator sent (the rest was on its way when the driver stopped)
    assert 0.5 * sent <= len(samples) <= sent
    assert driver.counters.framing_errors == 0 and driver.counters.missing == 0
    resolution = 50 / (16368 if model == "ild1402" else 65520) * 1.1
    # a stamp is off by as much as a thread's wake-up is late meanwhile, at the source's
    # steepest slope (2 mm at 1 Hz)
    slack = 0.05 + resolution + 2 * 2 * math.pi * wake.worst
    for s in samples[-200:]:
        # each sample was measured at its timestamp (back-dated within the chunk)
        assert abs(s.value - _source(s.received - sim._start)) < slack, wake.worst
    stamps = [s.received for s in samples]
    assert all(b >= a for a, b in itertools.pairwise(stamps))


def test_faults_are_counted_and_streaming_goes_on():
    faults = Faults(
        garbage=0.3, drop=0.002, error_code=0.01, silent_from=0.5, silent_for=0.4, seed=4
    )
    with OptoNcdtSimulator(_source, faults=faults) as sim:
        driver, samples, health = asyncio.run(_run(sim, 1.6, stale_after_periods=100))
    c = driver.counters
    assert c.framing_errors > 0
    assert c.missing > 0 and c.errors == {"no object": c.missing}
    assert all(math.isnan(s.value) for s in samples if s.error)
    assert Health.STALE in health  # the silence was noticed …
    # … and the stream came back (read every 50 ms: a busy machine may stall it once more)
    assert Health.STREAMING in health[health.index(Health.STALE) :][-6:]
    assert c.reconnects == 0


def test_a_sensor_that_does_not_answer_is_retried_with_backoff():
    with OptoNcdtSimulator(_source, model="ild1320") as sim:  # the wrong family answers
        driver, samples, _ = asyncio.run(
            _run(sim, 0.8, model="ild1402", reply_timeout=0.2, backoff=(0.1, 0.2))
        )
    assert samples == [] and driver.counters.reconnects >= 2
    assert "no answer" in driver.counters.last_error


def test_registry_and_configuration_errors():
    assert driver_class("optoncdt") is OptoNcdtDriver
    with pytest.raises(KeyError, match="unknown sensor kind"):
        driver_class("lidar")
    with pytest.raises(ValueError, match="one of"):
        OptoNcdtDriver("d", "loop://", rate=1234)
    with pytest.raises(ValueError):
        OptoNcdtDriver("d", "loop://", model="ild9999")


def test_the_driver_publishes_batches_and_samples_alike():
    from drivers.sensor import Batch

    async def run(sim):
        driver = OptoNcdtDriver("d1", sim.port, rate=sim.rate, start_of_range=40.0)
        batches = []
        driver.subscribe(batches.append, batches=True)
        samples, _ = await stream(driver, 0.8)
        return driver, batches, samples

    faults = Faults(error_code=0.05, seed=3)
    with OptoNcdtSimulator(_source, faults=faults) as sim:
        driver, batches, samples = asyncio.run(run(sim))
    assert batches and all(isinstance(b, Batch) for b in batches)
    assert max(len(b) for b in batches) > 1  # a read brings many values: one batch
    values = [v for b in batches for v in b.values]
    assert len(values) == len(samples) == driver.counters.samples
    assert [s.value for s in samples] == pytest.approx(values, nan_ok=True)
    errors = sum(len(at) for b in batches for at in b.errors.values())
    assert errors == driver.counters.missing > 0
    assert all(set(b.errors) <= {"no object"} for b in batches)
    assert all(np.isnan(b.values[at]).all() for b in batches for at in b.errors.values())


class _ThreadReadDriver(OptoNcdtDriver):
    read_in_loop = False  # as for a URL port without a descriptor (socket://, rfc2217://)


@pytest.mark.parametrize("driver_class", [OptoNcdtDriver, _ThreadReadDriver])
def test_a_pty_is_read_by_the_loop_and_a_port_without_descriptor_by_a_thread(driver_class):
    async def run(sim):
        driver = driver_class("d1", sim.port, rate=sim.rate, start_of_range=40.0)
        task = asyncio.create_task(driver.run())
        await asyncio.sleep(0.6)
        readers = [t for t in threading.enumerate() if t.name == "optoncdt-d1"]
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        return driver, readers

    with OptoNcdtSimulator(_source) as sim:
        driver, readers = asyncio.run(run(sim))
    assert len(readers) == (0 if driver_class.read_in_loop else 1)
    assert driver.counters.samples > 50 and driver.counters.failures == {}
    assert driver.counters.framing_errors == 0 and driver.counters.reconnects == 0
    s = driver.last_sample
    assert abs(s.value - _source(s.received - sim._start)) < 0.1


def test_a_port_that_goes_away_is_a_failure_and_retried():
    async def run(sim):
        driver = OptoNcdtDriver("d1", sim.port, rate=sim.rate, backoff=(0.05, 0.1))
        task = asyncio.create_task(driver.run())
        await asyncio.sleep(0.5)
        sim.__exit__(None, None, None)  # the adapter is unplugged
        await asyncio.sleep(0.6)
        alive = not task.done()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        return driver, alive

    sim = OptoNcdtSimulator(_source).__enter__()
    driver, alive = asyncio.run(run(sim))
    c = driver.counters
    assert alive and c.samples > 0 and c.reconnects >= 2
    assert c.failures["DriverError"] == 1 and c.failures["SerialException"] >= 1  # closed, gone
    assert driver.health == Health.FAILED and "could not open port" in driver.health_reason


def test_a_second_driver_on_a_port_in_use_is_refused_and_the_first_loses_nothing():
    """A pty's number is reused once its pair is closed: a driver still reconnecting to a
    path of its own (its laser went away) can open the pty another laser's driver streams
    from, and the two readers split its bytes — values lost, garbled, the first one's time
    axis counting fewer values than were measured. The port is opened for one reader only:
    the second open is refused with a reason, the first keeps the stream whole."""

    async def run(sim):
        first = OptoNcdtDriver("d1", sim.port, rate=sim.rate)
        second = OptoNcdtDriver("d2", sim.port, rate=sim.rate, backoff=(0.05, 0.1))
        tasks = [asyncio.create_task(first.run())]
        while first.counters.samples == 0:
            await asyncio.sleep(0.01)
        tasks.append(asyncio.create_task(second.run()))
        await asyncio.sleep(0.6)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        return first, second

    with OptoNcdtSimulator(_source) as sim:
        first, second = asyncio.run(run(sim))
    assert second.counters.samples == 0 and second.counters.reconnects >= 2
    assert "in use" in second.counters.last_error, second.counters.last_error
    c = first.counters
    assert c.reconnects == 0 and c.failures == {} and c.framing_errors == 0


def test_an_idle_paced_driver_reads_less_often_and_streams_the_same():
    """pace(False) (the cell waits for a job): a read waits for 100 ms of values, not 4 ms;
    the values and their time stamps come as before, in fewer, larger batches."""
    driver = OptoNcdtDriver("d1", "/dev/null", rate=750)
    assert driver._read_size == 3 * 2  # 4 ms at 750 Hz: three 2-byte values
    driver.pace(False)
    assert driver._read_size == 75 * 2 and driver._read_ahead == pytest.approx(IDLE_READ_AHEAD)
    driver.pace(True)
    assert driver._read_size == 3 * 2 and driver._read_ahead == pytest.approx(0.004)

    with OptoNcdtSimulator(_source) as sim:
        driver = OptoNcdtDriver("d1", sim.port, rate=sim.rate, start_of_range=40.0)
        driver.pace(False)
        batches: list = []
        driver.subscribe(batches.append, batches=True)
        samples, health = asyncio.run(stream(driver, 0.8))
    assert Health.STREAMING in health and len(samples) == driver.counters.samples
    assert driver.counters.samples > 50 and driver.counters.failures == {}
    assert driver.counters.framing_errors == 0
    s = driver.last_sample
    assert abs(s.value - _source(s.received - sim._start)) < 0.1
    stamps = np.concatenate([b.received for b in batches])
    assert np.all(np.diff(stamps) >= 0)  # back-dated in order across the larger reads


def test_the_stand_in_counts_a_batch_when_it_takes_its_values(monkeypatch):
    """The n-th value the stand-in sends is the one measured n/rate after the first, however
    long the physics keeps a batch waiting (counted when its thread woke, the values of a
    batch taken 40–140 ms later on a busy machine were younger than their count said)."""
    clock = [100.0]
    monkeypatch.setattr("simulators.optoncdt.time.monotonic", lambda: clock[0])
    taken: list[tuple[float, int]] = []

    def batch(due, rate):
        clock[0] += 0.05  # the physics' lock, taken by another sensor
        count = due()
        taken.append((clock[0], count))
        return [45.0] * count

    sim = OptoNcdtSimulator(lambda t: 45.0, batch=batch)
    try:
        sim.streaming, sim.rate, sim._sent_until = True, 750.0, clock[0]
        for _ in range(20):
            clock[0] += 0.02
            sim._send_values(clock[0])
        counted = np.cumsum([count for _, count in taken])
        moments = np.array([when for when, _ in taken])
        # each batch holds every value measured up to the moment it was taken
        assert np.all(np.abs(counted / 750.0 - (moments - 100.0)) <= 1 / 750.0), counted
        assert sim.values_sent == counted[-1]
    finally:
        sim.__exit__(None, None, None)


class _ManualLoop:
    """The loop calls the driver makes, on a manual clock: readers and timers recorded."""

    def __init__(self, now: float):
        self.now, self.readers, self.timers = now, {}, []

    def time(self) -> float:
        return self.now

    def add_reader(self, fd, callback) -> None:
        self.readers[fd] = callback

    def remove_reader(self, fd) -> bool:
        return self.readers.pop(fd, None) is not None

    def call_at(self, when, callback):
        handle = asyncio.TimerHandle(when, callback, (), self)
        self.timers.append(handle)
        return handle

    def call_soon(self, callback):
        return self.call_at(self.now, callback)

    def _timer_handle_cancelled(self, handle) -> None:
        pass

    def get_debug(self) -> bool:
        return False


def test_the_next_tick_is_the_first_multiple_of_the_period_after_now():
    assert next_tick(10.0, 0.025) == pytest.approx(10.025)
    assert next_tick(10.01, 0.025) == pytest.approx(10.025)
    assert next_tick(10.024, 0.025) == pytest.approx(10.025)
    assert next_tick(500.025, 0.025) == pytest.approx(500.05)  # at a tick: the one after
    for now in np.linspace(1000.0, 1001.0, 997):
        tick = next_tick(now, 0.004)
        assert now + 0.004e-6 <= tick <= now + 0.004 + 1e-9
        assert abs(tick / 0.004 - round(tick / 0.004)) < 1e-6  # on the grid


def test_reads_wait_for_the_next_tick_and_then_read_at_once_on_a_manual_clock():
    """After a read the reader is off until the next tick of the read-ahead (drivers at one
    rate share the ticks: one wake-up); the tick reads what came meanwhile itself, and only
    listens when nothing came (a silent sensor costs no timers)."""
    import os

    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    try:
        loop = _ManualLoop(now=500.001)
        drivers = [OptoNcdtDriver(f"d{i}", "/dev/null", rate=750) for i in range(2)]
        batches: list = []
        for driver in drivers:
            driver.pace(False)  # 100 ms
            driver._decoder, driver._loop, driver._fd = p.Ild1402Decoder(), loop, read_end
            driver._closed = None
            driver.subscribe(batches.append, batches=True)
        first, second = drivers
        os.write(write_end, b"".join(p.ild1402_encode(v) for v in (100, 200, 300)))
        loop.add_reader(read_end, first._readable)
        first._readable()
        assert read_end not in loop.readers and len(batches) == 1
        assert [t.when() for t in loop.timers] == [pytest.approx(500.1)]
        loop.now = 500.043  # the other sensor reads at another instant: the same tick
        os.write(write_end, p.ild1402_encode(400))
        second._readable()
        assert [t.when() for t in loop.timers] == [pytest.approx(500.1)] * 2
        # the tick: values came meanwhile, read at once, the next tick is waited for
        loop.now = 500.1
        os.write(write_end, p.ild1402_encode(500))
        loop.timers.pop(0)._run()
        assert len(batches) == 3 and read_end not in loop.readers
        assert loop.timers[-1].when() == pytest.approx(500.2)
        # the second's tick: nothing came, so it listens (no timer until bytes come)
        loop.timers.pop(0)._run()
        assert loop.readers[read_end] == second._readable and len(loop.timers) == 1
        assert len(batches) == 3
        # back to work: a read that waits for its tick is done now
        first.pace(True)
        assert loop.timers[-1].when() == loop.now and loop.timers[0].cancelled()
    finally:
        os.close(read_end)
        os.close(write_end)


def test_values_waiting_for_the_tick_count_as_heard_and_a_stopped_sensor_goes_stale(
    monkeypatch,
):
    """Idle reads come every 100 ms, the stale time at 750 Hz is 0.1 s: between two reads
    the values waiting in the port were measured after the last one read, one per period,
    so a streaming sensor never looks stale, and one that stopped is stale 0.1 s after its
    last value, read or waiting (manual clock; the port a pipe)."""
    import os

    import drivers.sensor

    clock = [1000.0]
    monkeypatch.setattr(drivers.sensor.time, "monotonic", lambda: clock[0])
    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    try:
        loop = _ManualLoop(now=clock[0])
        driver = OptoNcdtDriver("d1", "/dev/null", rate=750)
        driver.pace(False)
        driver._decoder, driver._loop, driver._fd, driver._closed = (
            p.Ild1402Decoder(),
            loop,
            read_end,
            None,
        )

        def send(count: int) -> None:
            os.write(write_end, b"".join(p.ild1402_encode(1000) for _ in range(count)))

        send(75)
        driver._listen()  # the tick's read: the values are heard now, the next tick waits
        assert driver.health == Health.STREAMING and driver._rearm is not None
        clock[0] += 0.15  # 150 ms: the loop is late for the tick
        assert driver.health == Health.STALE  # nothing came meanwhile: silent for 0.15 s
        send(90)  # 120 ms of values came meanwhile: the newest 30 ms old
        assert driver.health == Health.STREAMING
        assert driver._silent() == pytest.approx(0.15 - 90 / 750)
        driver._rearm.cancel()
        driver._listen()  # the late tick reads them
        assert driver.health == Health.STREAMING and driver._silent() == 0.0
        send(30)  # the sensor stops 40 ms after the read
        clock[0] += 0.139
        assert driver.health == Health.STREAMING  # its last value 99 ms ago
        clock[0] += 0.002
        assert driver.health == Health.STALE  # 101 ms: stale within its 0.1 s
        assert driver.health_reason.startswith("no sample for 0.10 s")
    finally:
        os.close(read_end)
        os.close(write_end)
