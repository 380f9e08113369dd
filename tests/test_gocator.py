"""Gocator: protocol byte vectors, the data stream decoder on arbitrary bytes, and the
driver against the simulator over loopback TCP, with lost frames, a dropped data channel,
and profiles of the cell physics model."""

from __future__ import annotations

import asyncio
import contextlib
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.gocator import protocol as g
from drivers.gocator.driver import GocatorDriver
from drivers.sensor import Health, Sample, driver_class
from simulators.gocator import Faults, GocatorSimulator, resample
from simulators.physics.example import example_cell
from tests.driver_runs import stream
from vsd.evaluation.profile import edge_position


def test_control_vectors():
    assert g.command("start") == bytes.fromhex("060000000d10")
    assert g.ping(3_000_000) == bytes.fromhex("0e0000000e10") + struct.pack("<Q", 3_000_000)
    reply = g.parse_reply(bytes.fromhex("0a0000000d1001000000"))
    assert reply.ok and reply.code == 0x100D
    refused = g.parse_reply(g.reply(0x4511, -998))
    assert not refused.ok and refused.reason == "invalid command"


@pytest.mark.parametrize("attribute_size", [40, 48])  # older and newer firmware
def test_uniform_profile_and_stamp_decode(attribute_size):
    z = np.array([85.0, 85.004, np.nan, 65.0, 40.0])
    stream = g.stamp_message(41, 123_456_789) + g.profile_message(
        -20.0, 0.05, z, attribute_size=attribute_size
    )
    stamp, profile = g.DataParser().messages(stream)
    assert (stamp.frame, stamp.timestamp_us) == (41, 123_456_789)
    np.testing.assert_allclose(profile.x, -20.0 + 0.05 * np.arange(5))
    np.testing.assert_allclose(profile.z, z, atol=0.001)
    assert profile.uniform and profile.last_in_group and not stamp.last_in_group
    # beyond what int16 steps of 2 µm reach around the profile's middle: null, not clipped
    far = g.parse_message(g.profile_message(0.0, 0.1, np.array([85.0, 85.0, 85.0, -30.0])))
    assert np.isnan(far.z[3]) and far.z[0] == pytest.approx(85.0)


def test_point_cloud_decodes_x_and_nulls():
    x = np.array([-3.0, -1.5, np.nan, 2.25])
    z = np.array([70.0, 70.5, 71.0, np.nan])
    profile = g.parse_message(g.profile_message(-3.0, 0.0, z, uniform=False, x=x))
    np.testing.assert_allclose(profile.x, x, atol=0.002)
    np.testing.assert_allclose(profile.z, z, atol=0.002)


@given(st.binary(max_size=400))
def test_the_data_parser_raises_only_its_own_error(data):
    with contextlib.suppress(g.GocatorProtocolError):
        g.DataParser().messages(data)


def test_a_wrong_length_field_does_not_swallow_the_stream():
    # the reproducer: a size field of 8 MiB used to be waited for (the stream was
    # swallowed); now the header's own counts disagree with it, and the parser skips to the
    # next message, counting one error
    stamp, profile = g.stamp_message(7, 70), g.profile_message(0.0, 0.1, np.arange(50.0))
    bad = struct.pack("<I", 8 << 20) + profile[4:]
    parser = g.DataParser()
    out = parser.messages(stamp + bad + stamp + profile)
    assert [type(m) for m in out] == [g.Stamp, g.Stamp, g.Profile]
    assert parser.errors == 1 and "8388608" in parser.last_error and parser.skipped == len(bad)
    # a plausible type with counts beyond what a profile can be is no message either
    huge = g.profile_message(0.0, 0.1, np.zeros(3))
    huge = huge[:12] + struct.pack("<I", g.MAX_POINTS + 1) + huge[16:]
    out = g.DataParser().messages(huge + stamp + profile)
    assert [type(m) for m in out] == [g.Stamp, g.Profile]


GOOD_DATA = g.stamp_message(424242, 99) + g.profile_message(-1.0, 0.5, np.linspace(60, 70, 40))


def _decoded_after(parser, decode, garbage: bytes, good: bytes, found, split: int) -> int:
    """Bytes of good messages fed after ``garbage`` until one is found."""
    for i in range(0, len(garbage), split):
        decode(parser, garbage[i : i + split])
    fed, chunk = 0, good * (8192 // len(good) + 1)
    while not any(found(m) for m in decode(parser, chunk)):
        fed += len(chunk)
        assert fed <= parser.limit + len(chunk), "a wrong length swallowed the stream"
    return fed


@settings(deadline=None)  # a busy machine must not fail it
@given(st.binary(max_size=300), st.integers(1, 50))
def test_data_messages_after_any_garbage_are_decoded(garbage, split):
    parser = g.DataParser()
    found = lambda m: isinstance(m, g.Stamp) and m.frame == 424242  # noqa: E731
    _decoded_after(parser, g.DataParser.messages, garbage, GOOD_DATA, found, split)
    assert len(parser._buffer) <= parser.limit


@settings(deadline=None)
@given(st.binary(max_size=300), st.integers(1, 50))
def test_control_replies_after_any_garbage_are_decoded(garbage, split):
    parser = g.ControlParser()
    good = g.reply(g.COMMANDS["protocol_version"], 1, b"\x04\x01")
    found = lambda r: r.code == 0x4511 and r.data == b"\x04\x01"  # noqa: E731
    _decoded_after(parser, g.ControlParser.replies, garbage, good, found, split)


@pytest.mark.parametrize("parser", [g.DataParser, g.ControlParser])
@given(st.lists(st.binary(max_size=200), max_size=10))
def test_the_parsers_never_raise_and_hold_at_most_one_message(parser, pieces):
    p = parser()
    for piece in pieces:
        p.feed(piece)
        assert len(p._buffer) <= p.limit + len(piece)
    assert p.skipped <= sum(map(len, pieces)) and p.errors <= p.skipped


def test_a_message_split_anywhere_decodes_the_same():
    stream = g.stamp_message(1, 10) + g.profile_message(0.0, 0.1, np.arange(50.0))
    parser = g.DataParser()
    out = []
    for i in range(0, len(stream), 7):
        out += parser.messages(stream[i : i + 7])
    assert [type(m) for m in out] == [g.Stamp, g.Profile]


def _edge_source(t: float):
    x = np.linspace(-30, 30, 1200)
    return x, np.where(x < 2.0 * np.sin(2 * np.pi * t), 85.0, 65.0)


async def _run(simulator: GocatorSimulator, seconds: float, pace: bool = True, **kw):
    await simulator.start()
    driver = GocatorDriver(
        "g",
        "127.0.0.1",
        control_port=simulator.control_port,
        data_port=simulator.data_port,
        rate=simulator.rate,
        **kw,
    )
    driver.pace(pace)
    samples, health = await stream(driver, seconds)
    await simulator.close()
    return driver, samples, health


def test_driver_streams_profiles_and_counts_lost_frames():
    sim = GocatorSimulator(_edge_source, rate=500, width=1280, faults=Faults(lose_every=25))
    driver, samples, health = asyncio.run(_run(sim, 1.0, ping_interval=0.2))
    # it streamed (a busy machine may have let it go stale for a moment since)
    assert Health.STREAMING in health and driver.version == (4, 1)
    # counted against the frame indices, not the clock: between the first and the last
    # profile received, every frame arrived but the lost ones, which are every 25th
    first, last = samples[0].counter, samples[-1].counter
    assert last - first > 25 and driver.counters.reconnects == 0
    assert driver.counters.lost == last // 25 - first // 25
    assert len(samples) == last - first + 1 - driver.counters.lost
    x, z = samples[-1].value
    assert len(x) == 1280 and np.nanmin(z) == pytest.approx(65.0, abs=0.01)
    counters = [s.counter for s in samples]
    assert counters == sorted(counters) and samples[-1].device_time > samples[0].device_time
    # the edge of every profile is where the source put it
    for s in samples[-20:]:
        t = s.device_time
        assert edge_position(*s.value).value == pytest.approx(2.0 * np.sin(2 * np.pi * t), abs=0.06)


def test_a_dropped_data_channel_is_reconnected():
    sim = GocatorSimulator(_edge_source, rate=500, faults=Faults(drop_data_after=100))
    driver, samples, health = asyncio.run(_run(sim, 1.5, backoff=(0.1, 0.2)))
    assert driver.counters.reconnects >= 1 and "data channel closed" in driver.counters.last_error
    # profiles came over the second data connection too (the first carried 100)
    assert Health.STREAMING in health[-6:] and len(samples) > 100  # a busy machine stalls it


def test_a_corrupt_size_field_is_skipped_and_counted_while_streaming_goes_on():
    sim = GocatorSimulator(_edge_source, rate=500, width=640, faults=Faults(bad_size_every=20))
    driver, samples, health = asyncio.run(_run(sim, 1.0))
    c = driver.counters
    assert c.reconnects == 0 and health[-1] == Health.STREAMING
    assert c.framing_errors >= 5 and "size 8388608" in c.last_error
    assert len(samples) > 0.5 * sim.sent
    assert abs(c.lost - c.framing_errors) <= 1  # each skipped profile is a lost frame


def test_profiles_of_the_physics_model_show_the_step_where_the_tool_is():
    cell = example_cell(noise=1.0, camera=False)
    cell.robot.move_to(cell.robot.home + [1.2, 0, 0, 0, 0, 0])

    def source(t):
        cell.run_for(0.002)
        profile = cell.latest("stripe").data
        return profile.x[0], profile.z[0]

    sim = GocatorSimulator(source, rate=200, width=800, x_start=-20.0, x_step=0.05)
    _, samples, _ = asyncio.run(_run(sim, 0.8))
    assert samples
    edge = edge_position(*samples[-1].value)
    assert edge.value == pytest.approx(-1.2, abs=0.06)


def test_resample_and_registry():
    z = resample([0.0, 0.1, 0.2, 1.0], [1, 2, 3, 4], 0.0, 0.1, 12)
    assert list(z[:3]) == [1, 2, 3] and np.isnan(z[5]) and z[10] == 4
    assert driver_class("gocator") is GocatorDriver


def test_an_idle_driver_reads_every_pause_and_publishes_each_reads_newest_profile():
    from drivers.gocator.driver import IDLE_PAUSE

    sim = GocatorSimulator(_edge_source, rate=500, width=1280)
    # idle from the start: the reads come every IDLE_PAUSE, so fewer samples than frames
    driver, samples, _ = asyncio.run(_run(sim, 1.0, ping_interval=0.2, pace=False))
    first, last = samples[0].counter, samples[-1].counter
    assert driver.counters.lost == 0  # the frames in between were read, not lost
    assert len(samples) < (last - first + 1) / 3  # reads ≥ 6 ms apart at 500 frames/s
    # a read's sample is its newest profile: the one the simulator sent last before it
    gaps = np.diff([s.received for s in samples])
    # the ticks' (the first read comes at once), IDLE_PAUSE or less for the socket's room
    assert np.median(gaps) >= driver.idle_pause() / 2 and driver.idle_pause() <= IDLE_PAUSE
    assert edge_position(*samples[-1].value).value == pytest.approx(
        2.0 * np.sin(2 * np.pi * samples[-1].device_time), abs=0.06
    )


def test_a_profile_is_checked_when_parsed_and_converted_when_first_asked_for():
    """An idle read publishes its newest profile only: the others are counted (their stamps
    tell the clock), never converted to millimetres (issue 23); a converted profile is the
    same as ever, and a bad message is still refused at once."""
    x = np.linspace(-3.0, 3.0, 50)
    z = np.where(np.arange(50) % 7 == 0, np.nan, 80.0 + x / 10)
    for message in (
        g.profile_message(-3.0, 6.0 / 49, z),
        g.profile_message(-3.0, 0.0, z, uniform=False, x=x),
    ):
        profile = g.parse_message(message)
        assert "points" not in profile.__dict__  # checked, not yet converted
        assert profile.x == pytest.approx(x, abs=1e-3)  # to the message's resolution
        assert np.array_equal(np.isnan(profile.z), np.isnan(z))
        assert profile.z[~np.isnan(z)] == pytest.approx(z[~np.isnan(z)], abs=0.002)
        assert profile.points[0] is profile.x  # converted once
        with pytest.raises(g.GocatorProtocolError):
            g.parse_message(message[:-2])  # a row shorter than its header says


def test_profiles_waiting_for_the_tick_count_as_heard_and_a_stopped_sensor_goes_stale(
    monkeypatch,
):
    """Idle reads come at ticks 100 ms apart, the stale time at 500 Hz is 0.1 s: while a read
    waits for its tick, the profiles waiting in the data socket were measured after the
    last one read, one a period, so a streaming sensor never looks stale however late the
    tick, and one that stopped is stale 0.1 s after its last profile, read or waiting
    (issue 23; manual clock, the data channel a socket pair)."""
    import socket

    import drivers.sensor

    clock = [1000.0]
    monkeypatch.setattr(drivers.sensor.time, "monotonic", lambda: clock[0])
    ours, sensor = socket.socketpair()
    group = g.stamp_message(1, 1000) + g.profile_message(-3.0, 0.01, np.full(600, 80.0))
    try:
        driver = GocatorDriver("g", "127.0.0.1", rate=500)
        driver.pace(False)
        driver._data_fd, driver._group = ours.fileno(), len(group)
        driver.publish(Sample("g", clock[0], None))  # the read before the pause
        driver._resting._future = asyncio.Future(loop=asyncio.new_event_loop())  # its tick
        assert driver.health == Health.STREAMING
        clock[0] += 0.15  # 150 ms: the loop is late for the tick
        assert driver.health == Health.STALE  # nothing came meanwhile: silent for 0.15 s
        sensor.sendall(group * 60 + group[:100])  # 120 ms of profiles and a part of one
        assert driver.health == Health.STREAMING
        assert driver._silent() == pytest.approx(0.15 - 60 / 500)
        ours.recv(1 << 20)  # the late tick reads them
        driver.publish(Sample("g", clock[0], None))
        assert driver.health == Health.STREAMING and driver._silent() == 0.0
        sensor.sendall(group * 20)  # the sensor stops 40 ms after the read
        clock[0] += 0.139
        assert driver.health == Health.STREAMING  # its last profile 99 ms ago
        clock[0] += 0.002
        assert driver.health == Health.STALE  # 101 ms: stale within its 0.1 s
        driver._resting._future.get_loop().close()
        driver._resting._future = None  # reading as profiles come (a job): waiting tells nothing
        assert driver.health == Health.STALE and driver._silent() == pytest.approx(0.141)
    finally:
        ours.close()
        sensor.close()


def test_an_idle_pause_never_fills_half_the_data_sockets_buffer():
    """A fast sensor's idle reads come sooner than IDLE_PAUSE: the profiles that wait for a
    read must fit half the socket's receive buffer, or the sensor's sends would stall and
    frames be lost (a 1,280-point profile at 5 kHz is 13 MB/s)."""
    from drivers.gocator.driver import IDLE_PAUSE

    slow, fast = GocatorDriver("g", "127.0.0.1", rate=100), GocatorDriver("g", "::1", rate=5000)
    for driver in (slow, fast):
        driver.pace(False)
        driver._group, driver._room = 2_700, 256 * 1024
    assert slow.idle_pause() == IDLE_PAUSE  # 27 KB a pause
    assert fast.idle_pause() == pytest.approx(128 * 1024 / (2_700 * 5000))  # 9.7 ms
    fast._room = 0  # the buffer unknown: the pause as paced
    assert fast.idle_pause() == IDLE_PAUSE
