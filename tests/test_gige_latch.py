"""The GigE camera's timestamp latch: found in the camera's XML (SFNC and bootstrap names),
implemented by the simulated camera from the clock that stamps its frames, and used by the
driver over real GVCP/UDP on loopback to stamp frames that all leave 60-150 ms after their
exposure; a camera without a latch, or one that refuses it, works as before; a camera
whose clock is reset is tied again; the latched value's parser on any bytes."""

from __future__ import annotations

import asyncio
import contextlib
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.gige import gvcp, timestamp
from drivers.gige.camera import GigECamera, _Control
from drivers.gige.genicam import GenICam
from drivers.sensor import Sample
from simulators.gige_camera import XML, Faults, GigECameraSimulator
from simulators.gige_genicam import XML_WITHOUT_LATCH

LAG = (0.06, 0.15)  # s: every frame sent this long after its exposure (a busy camera)
WITHIN = 60.0  # s: a deadline for a busy machine, not an expected duration


def _image(_t: float) -> np.ndarray:
    return np.full((24, 32), 100, np.uint8)


def test_the_latch_is_found_by_its_sfnc_or_bootstrap_name_or_not_at_all():
    sfnc = timestamp.find(GenICam(XML.decode()))
    assert sfnc is not None and sfnc.feature == "TimestampLatch"
    assert (sfnc.register, sfnc.value) == (gvcp.TIMESTAMP_CONTROL, gvcp.TIMESTAMP_LATCH)
    assert (sfnc.address, sfnc.length, sfnc.words) == (gvcp.TIMESTAMP_HIGH, 8, False)
    # an older file: the bootstrap's names only, the value as two words joined by a formula
    text = XML.decode()
    for name in ("TimestampLatch", "TimestampLatchValue"):
        text = text.replace(f'Name="{name}"', f'Name="Vendor{name}"')
    bootstrap = timestamp.find(GenICam(text))
    assert bootstrap is not None and bootstrap.feature == "GevTimestampControlLatch"
    assert (bootstrap.address, bootstrap.length, bootstrap.words) == (gvcp.TIMESTAMP_HIGH, 8, True)
    assert timestamp.find(GenICam(XML_WITHOUT_LATCH.decode())) is None


def test_the_simulated_camera_latches_the_counter_that_stamps_its_frames():
    async def run():
        sim = await GigECameraSimulator(_image, width=32, height=24).start()
        loop = asyncio.get_running_loop()
        _, link = await loop.create_datagram_endpoint(_Control, remote_addr=sim.address)
        try:
            with pytest.raises(gvcp.GvcpStatusError, match="access denied"):  # not in control
                await link.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.TIMESTAMP_CONTROL, 2)]))
            await link.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.CCP, 2)]))
            start = sim._start  # the counter's zero on our clock (until the reset below)
            values = []
            for _ in range(2):
                before = time.monotonic()
                await link.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.TIMESTAMP_CONTROL, 2)]))
                after = time.monotonic()
                ack = await link.request(
                    gvcp.READREG, gvcp.readreg([gvcp.TIMESTAMP_HIGH, gvcp.TIMESTAMP_LOW])
                )
                values.append((before, after, gvcp.ticks(ack.payload)))
            with pytest.raises(gvcp.GvcpStatusError, match="write protect"):
                await link.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.TIMESTAMP_LOW, 0)]))
            await link.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.TIMESTAMP_CONTROL, 3)]))
            ack = await link.request(gvcp.READMEM, gvcp.readmem(gvcp.TIMESTAMP_HIGH, 8))
            after_reset = gvcp.ticks(gvcp.memory(ack.payload, gvcp.TIMESTAMP_HIGH, 8))
        finally:
            link.transport.close()
            await sim.close()
        return values, after_reset, start, sim.latches

    values, after_reset, start, latches = asyncio.run(run())
    # each value is the camera's counter (ns since its start) at a moment inside its write
    for before, after, ticks in values:
        assert (before - start) * 1e9 - 1 <= ticks <= (after - start) * 1e9 + 1
    assert values[1][2] > values[0][2]
    assert latches == 3 and 0 <= after_reset < 1e6  # reset, then latched: from 0 again


async def _drive(sim: GigECameraSimulator, enough, *, reset_after: int | None = None):
    """The driver against ``sim`` until ``enough(frames, camera)``: the frames, each with
    the truth (its exposure on our clock, by the simulator's counter) and the bound the
    clock had when it was stamped."""
    await sim.start()
    camera = GigECamera("cam", "127.0.0.1", port=sim.address[1], rate=sim.rate, packet_size=576)
    seen: list[tuple[Sample, float, tuple[float, float] | None]] = []

    def on_frame(sample: object) -> None:
        assert isinstance(sample, Sample) and sample.device_time is not None
        # the simulator's counter is ns since its _start (monotonic): the exposure
        seen.append((sample, sample.device_time + sim._start, camera.clock.bound(time.monotonic())))

    camera.subscribe(on_frame)
    task = asyncio.create_task(camera.run())
    loop = asyncio.get_running_loop()
    deadline, reset = loop.time() + WITHIN, False
    try:
        while not enough(seen, camera) and loop.time() < deadline and not task.done():
            if reset_after is not None and not reset and len(seen) >= reset_after:
                await camera.command("GevTimestampControlReset")
                reset, first_after = True, len(seen)
            await asyncio.sleep(0.02)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await sim.close()
    return camera, seen, (first_after if reset else None)


def _after_the_first_bound(count):
    def enough(frames, _camera) -> bool:
        tied = [k for k, (_, _, bound) in enumerate(frames) if bound is not None]
        return bool(tied) and len(frames) - tied[0] >= count

    return enough


def test_frames_that_all_leave_late_are_stamped_at_their_exposure_by_the_latch():
    sim = GigECameraSimulator(_image, width=32, height=24, rate=10, faults=Faults(lag=LAG, seed=1))
    camera, seen, _ = asyncio.run(_drive(sim, _after_the_first_bound(15)))
    assert camera.latch is not None and camera.latch_note == ""
    tied = [(s, truth, bound) for s, truth, bound in seen if bound is not None]
    assert len(tied) >= 15, (camera.latch_counts, camera.clock.observed, camera.clock.kept)
    for sample, truth, (low, high) in tied:
        # the stamp is within half the bound of the exposure (the bound is measured here,
        # on this machine: the round trips the driver kept, at most 20 ms long)
        assert abs(sample.received - truth) <= (high - low) / 2 + 1e-5, sample.received - truth
        assert high - low <= camera.clock.max_round_trip + 1e-3
    assert sim.latches >= camera.latch_counts["latched"] >= 1
    assert camera.counters.reconnects == 0


def test_a_camera_without_a_latch_is_stamped_by_its_arrivals_as_before():
    """The same late frames from a camera whose XML has no latch: no latch is tried, and
    the envelope of arrivals cannot see through the lag (every stamp 60 ms late or more) —
    what the latch is for."""
    sim = GigECameraSimulator(
        _image, width=32, height=24, rate=10, faults=Faults(lag=LAG, seed=1), latch=False
    )
    camera, seen, _ = asyncio.run(_drive(sim, lambda frames, _: len(frames) >= 15))
    assert len(seen) >= 15
    assert camera.latch is None and "no timestamp latch" in camera.latch_note
    assert camera.clock.observed == 0 and camera.latch_counts["latched"] == 0
    assert min(s.received - truth for s, truth, _ in seen) >= LAG[0] - 1e-4
    assert all(bound is None for *_, bound in seen) and "latch" not in camera.counters.last_error


def test_a_camera_that_refuses_its_latch_keeps_streaming_stamped_by_arrival():
    sim = GigECameraSimulator(_image, width=32, height=24, rate=10, faults=Faults(lag=LAG, seed=2))
    del sim.registers[gvcp.TIMESTAMP_CONTROL]  # announced in the XML, "invalid address" on the wire
    camera, seen, _ = asyncio.run(_drive(sim, lambda frames, _: len(frames) >= 10))
    assert len(seen) >= 10 and camera.counters.reconnects == 0
    assert camera.latch is None and "refused the timestamp latch" in camera.latch_note
    assert "invalid address" in camera.latch_note
    assert min(s.received - truth for s, truth, _ in seen) >= LAG[0] - 1e-4


def test_a_camera_whose_clock_is_reset_is_tied_again_by_its_next_latch():
    sim = GigECameraSimulator(_image, width=32, height=24, rate=10, faults=Faults(lag=LAG, seed=3))

    def enough(frames, camera) -> bool:
        # the reset seen (a frame's time went back, or a latch outside the bound), then
        # ten frames tied by a latch after it
        return camera.clock.resets >= 1 and all(b is not None for *_, b in frames[-10:])

    camera, seen, reset_at = asyncio.run(_drive(sim, enough, reset_after=12))
    assert reset_at is not None and camera.clock.resets >= 1
    stamps = [s.received for s, _, _ in seen]
    assert stamps == sorted(stamps)  # never backwards through the reset
    tail = seen[-10:]
    assert all(bound is not None for *_, bound in tail)
    for sample, truth, (low, high) in tail:
        # the truth after a reset: the counter counts from the reset (sim._start moved)
        assert abs(sample.received - truth) <= (high - low) / 2 + 1e-5


@given(st.binary(max_size=16), st.sampled_from([4, 8]), st.booleans())
def test_the_latched_value_parser_raises_only_its_error(payload, length, big_endian):
    try:
        value = gvcp.ticks(payload, length, big_endian)
    except gvcp.GvcpFormatError:
        assert len(payload) != length
    else:
        assert len(payload) == length and 0 <= value < 2 ** (8 * length)


def test_the_built_in_cells_camera_delay_is_the_simulated_cameras_own():
    # with the latch the driver stamps a frame at its exposure (the test above), so a camera
    # signal's configured delay is the camera's own — the simulated one has none. 20 ms
    # (render and transport, from before the latch) paired every frame with the pose 20 ms
    # before it was exposed: 0.1 mm at the rate limit, a moving sample taken for a standing
    # one, and a standing frame thrown away as moving
    from simulators.cell_hardware import HardwareSettings
    from simulators.simulated_cell import CONFIG
    from vsd.config import load_config

    settings = HardwareSettings()
    config = load_config(CONFIG)
    camera = [name for name, s in config.signals.items() if s.sensor == "camera"]
    assert camera and settings.camera_latch
    assert {name: config.signals[name].delay for name in camera} == dict.fromkeys(
        camera, settings.delay
    )
