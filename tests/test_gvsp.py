"""GVSP frames and pixels: golden frames captured from Aravis' fake camera, PFNC pixel
formats both ways, and the assembler's accounting of every frame that does not arrive
(block-id gaps over the 16-bit wrap, lost leaders, timeouts, refused leaders)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.gige import gvsp, pixels

DATA = Path(__file__).parent / "data" / "gvsp"


def _vector(name: str) -> list[bytes]:
    lines = (DATA / name).read_text().splitlines()
    return [bytes.fromhex(line) for line in lines if line and not line.startswith("#")]


def _feed(assembler: gvsp.FrameAssembler, packets, now: float = 0.0) -> list:
    events = []
    for packet in packets:
        events += assembler.feed(packet, now)
    return events


def _frames(events) -> list[gvsp.Frame]:
    return [e for e in events if isinstance(e, gvsp.Frame)]


def _ramp(block_id: int, modulo: int, step: int = 1) -> np.ndarray:
    """Aravis' fake-camera test pattern: a diagonal ramp shifted by the frame id."""
    v, u = np.mgrid[0:32, 0:64]
    return (step * (u + v + block_id)) % modulo


@pytest.mark.parametrize(
    "name, pixel_format, expected",
    [
        ("aravis-fake-mono8-64x32.hex", pixels.MONO8, lambda b: _ramp(b, 255)),
        # little-endian on the wire: the ramp (steps of 256) is mostly in the high byte,
        # here with 0xff in the low byte; decoding big-endian gives 0xff as the high byte
        ("aravis-fake-mono16-64x32.hex", pixels.MONO16, lambda b: _ramp(b, 65535, 256)),
    ],
)
def test_frames_captured_from_aravis_fake_camera_decode_to_its_pattern(
    name, pixel_format, expected
):
    packets = _vector(name)
    assembler = gvsp.FrameAssembler(576, expect=gvsp.Expect(pixel_format, 64, 32))
    (frame,) = _frames(_feed(assembler, packets))
    assert frame.pixel_format == pixel_format and frame.image.shape == (32, 64)
    assert np.array_equal(frame.image, expected(frame.block_id))
    assert assembler.lost == 0 and assembler.malformed == 0
    # and our encoder makes the same payload bytes as the camera
    ours = gvsp.frame_packets(frame.block_id, frame.image, 0, 576, pixel_format)
    assert ours[1:-1] == packets[1:-1]


def test_pfnc_packed_layouts():
    # PFNC's examples: Mono12p packs 0x123, 0x456 as 23 61 45; Mono10p four pixels in 5 bytes
    assert pixels.encode(np.array([[0x123, 0x456]]), pixels.MONO12P).hex() == "236145"
    assert pixels.encode(np.array([[0x3FF, 0, 0x3FF, 0]]), pixels.MONO10P).hex() == "ff03f03f00"
    assert pixels.encode(np.array([[0x3FF, 0x100]]), pixels.MONO10).hex() == "ff030001"
    assert pixels.FORMATS[pixels.MONO10P].payload_size(5, 1) == 7  # 50 bits: 7 bytes
    with pytest.raises(pixels.PixelFormatError, match="0x02180014"):
        pixels.pixel_format(0x02180014)  # RGB8


@given(
    st.sampled_from(sorted(pixels.FORMATS)),
    st.integers(1, 9),
    st.integers(1, 5),
    st.integers(0, 2**32 - 1),
)
@settings(max_examples=120)
def test_every_pixel_format_round_trips(code, width, height, seed):
    fmt = pixels.FORMATS[code]
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 1 << fmt.bits, (height, width))
    image = image.astype(np.uint8 if fmt.bits == 8 else np.uint16)
    data = pixels.encode(image, code)
    assert len(data) == fmt.payload_size(width, height)
    decoded = pixels.decode(np.frombuffer(data, np.uint8), code, width, height)
    assert decoded.dtype == image.dtype and np.array_equal(decoded, image)


@pytest.mark.parametrize("code", sorted(pixels.FORMATS))
def test_frames_of_every_format_assemble(code):
    fmt = pixels.FORMATS[code]
    image = (np.arange(30 * 41).reshape(30, 41) % (1 << fmt.bits)).astype(
        np.uint8 if fmt.bits == 8 else np.uint16
    )
    assembler = gvsp.FrameAssembler(576, expect=gvsp.Expect(code, 41, 30))
    (frame,) = _frames(_feed(assembler, gvsp.frame_packets(9, image, 0, 576, code)))
    assert np.array_equal(frame.image, image)


def _image(k: int) -> np.ndarray:
    return np.full((8, 16), k % 251, np.uint8)


def _block(k: int) -> list[bytes]:
    return gvsp.frame_packets((k - 1) % gvsp.RING + 1, _image(k), k, 576)


def test_block_ids_wrap_from_65535_to_1_over_two_laps_without_loss():
    assembler = gvsp.FrameAssembler(576)
    ids = []
    for k in range(65530, 65530 + 2 * gvsp.RING + 10):
        for frame in _frames(_feed(assembler, _block(k), k * 1e-3)):
            ids.append(frame.block_id)
            assert np.all(frame.image == k % 251)
    assert len(ids) == 2 * gvsp.RING + 10 and 0 not in ids
    assert ids[5:7] == [65535, 1]
    assert assembler.lost == 0 and assembler.frames == len(ids)


def test_block_id_gaps_and_lost_leaders_are_counted_even_over_the_wrap():
    assembler = gvsp.FrameAssembler(576, timeout=0.1)
    events = _feed(assembler, _block(65534), 0.0)
    # 65535 and 1 never arrive at all; 2 loses its leader; 3 comes complete
    events += _feed(assembler, _block(65535 + 2)[1:], 0.01)
    events += _feed(assembler, _block(65535 + 3), 0.02)
    assert len(_frames(events)) == 2 and assembler.lost == 0  # still waiting: may be reordered
    events += assembler.poll(0.5)
    assert (assembler.skipped, assembler.leaderless, assembler.lost) == (2, 1, 3)
    dropped = sorted(e.block_id for e in events if isinstance(e, gvsp.Dropped))
    assert dropped == [1, 2, 65535]
    assert not assembler.poll(1.0)  # each counted once


def test_a_leader_reordered_behind_its_packets_still_makes_the_frame():
    assembler = gvsp.FrameAssembler(576)
    packets = _block(7)
    events = _feed(assembler, [packets[1], packets[0], *packets[2:]])
    (resend,) = [e for e in events if isinstance(e, gvsp.Resend)]
    assert (resend.first, resend.last) == (1, 1)
    events = _feed(assembler, [packets[1]], 0.01)
    assert len(_frames(events)) == 1 and assembler.resent == 1 and assembler.lost == 0


def test_a_frame_incomplete_after_its_resend_timeout_is_counted_lost():
    assembler = gvsp.FrameAssembler(576, timeout=0.1)
    packets = gvsp.frame_packets(3, np.zeros((40, 40), np.uint8), 0, 576)
    _feed(assembler, [p for i, p in enumerate(packets) if i != 2])
    assert [type(e) for e in assembler.poll(0.5)] == [gvsp.Incomplete]
    assert (assembler.incomplete, assembler.lost) == (1, 1)


def test_a_huge_leader_is_refused_without_reserving_its_memory():
    assembler = gvsp.FrameAssembler(576, max_payload=640 * 480 * 2)
    huge = gvsp.leader(1, 0, pixels.MONO16, 65536, 65536)  # 8 GiB
    (dropped,) = assembler.feed(huge, 0.0)
    assert isinstance(dropped, gvsp.Dropped) and "8589934592 bytes" in dropped.reason
    assert assembler.refused == 1 and not assembler._blocks
    # its payload packets go nowhere, and the next frame is fine
    assert not assembler.feed(gvsp.header(1, gvsp.PAYLOAD, 1) + bytes(540), 0.0)
    assert len(_frames(_feed(assembler, _block(2)))) == 1


def test_a_frame_in_another_format_or_size_than_the_camera_was_told_is_refused():
    assembler = gvsp.FrameAssembler(576, expect=gvsp.Expect(pixels.MONO8, 16, 8))
    wide = gvsp.frame_packets(1, np.zeros((8, 32), np.uint8), 0, 576)
    deep = gvsp.frame_packets(2, np.zeros((8, 16), np.uint16), 0, 576)
    events = _feed(assembler, wide + deep + _block(3))
    reasons = [e.reason for e in events if isinstance(e, gvsp.Dropped)]
    assert "32×8, the camera was set to 16×8" in reasons[0]
    assert "pixel format Mono16, the camera was set to Mono8" in reasons[1]
    assert assembler.refused == 2 and len(_frames(events)) == 1
    assert "Mono16" in assembler.last_refusal


def test_a_camera_that_restarts_its_counter_is_followed():
    assembler = gvsp.FrameAssembler(576)
    _feed(assembler, _block(5000))
    assert len(_frames(_feed(assembler, _block(1) + _block(2)))) == 2


@given(st.lists(st.binary(max_size=80), max_size=40), st.integers(1, 0xFFFF))
@settings(max_examples=200)
def test_the_assembler_stays_bounded_on_any_datagrams(datagrams, block_id):
    assembler = gvsp.FrameAssembler(576, max_payload=4096)
    for k, data in enumerate(datagrams):
        data = gvsp.header(block_id + k, data[0] % 4 if data else 1, k) + data
        assembler.feed(data, k * 0.01)
        assert len(assembler._blocks) <= assembler.max_blocks
        assert len(assembler._awaited) <= gvsp.TRACKED and len(assembler._done) <= gvsp.TRACKED
    assembler.poll(10.0)
    assembler.flush()  # every block id accounted for once
    assert assembler.frames + assembler.lost + assembler.cut == assembler.blocks


def test_frames_on_their_way_when_the_stream_stops_are_cut_off_not_lost():
    assembler = gvsp.FrameAssembler(576)
    big = gvsp.frame_packets(1, np.zeros((40, 40), np.uint8), 0, 576)
    _feed(assembler, big[:2] + _block(3)[1:2])  # 1 open, 2 and 3 awaited
    assert assembler.flush() == 3 and (assembler.cut, assembler.lost) == (3, 0)
    assert not assembler.poll(10.0) and not assembler._blocks


def test_frames_come_out_in_order_a_later_one_waits_for_an_older_ones_resend():
    assembler = gvsp.FrameAssembler(576, timeout=0.1)
    first = gvsp.frame_packets(1, np.full((40, 40), 1, np.uint8), 0, 576)
    events = _feed(assembler, [p for i, p in enumerate(first) if i != 2])  # 2 asked again
    events += _feed(assembler, _block(2), 0.01)
    assert not _frames(events)  # block 2 is complete but waits for block 1
    events = _feed(assembler, [first[2]], 0.02)  # the resend arrives
    assert [f.block_id for f in _frames(events)] == [1, 2]
    # an older block that never completes holds a newer one only until its timeout
    _feed(assembler, _block(3)[:1], 0.03)
    assert not _frames(_feed(assembler, _block(4), 0.04))
    assert [f.block_id for f in _frames(assembler.poll(0.2))] == [4]
    assert (assembler.incomplete, assembler.lost) == (1, 1)


def test_a_resend_that_is_lost_too_is_asked_for_again_until_the_timeout():
    # on a busy machine the kernel drops resent packets as it dropped the first ones: one
    # round of PACKETRESEND is not enough; rounds are spaced a quarter of the timeout
    assembler = gvsp.FrameAssembler(576, timeout=0.2)
    packets = gvsp.frame_packets(3, np.full((40, 40), 7, np.uint8), 0, 576)
    events = _feed(assembler, [p for i, p in enumerate(packets) if i not in (1, 2)])
    assert [(e.first, e.last) for e in events if isinstance(e, gvsp.Resend)] == [(1, 2)]
    events = _feed(assembler, [packets[1]], 0.01)  # packet 2's resend is lost as well
    assert not assembler.poll(0.04)  # not yet: the first round may still be on its way
    again = assembler.poll(0.06)
    assert [(e.first, e.last) for e in again if isinstance(e, gvsp.Resend)] == [(2, 2)]
    assert [f.block_id for f in _frames(_feed(assembler, [packets[2]], 0.07))] == [3]
    assert (assembler.frames, assembler.lost, assembler.resent) == (1, 0, 2)


def _summary(events: list) -> list:
    """Events comparable across two assemblers (frames by their pixels)."""
    return [
        (type(e).__name__, e.block_id, e.image.tobytes()) if isinstance(e, gvsp.Frame) else e
        for e in events
    ]


@given(
    st.lists(st.integers(0, 200), max_size=300),
    st.lists(st.binary(max_size=40), max_size=5),
    st.integers(0, 2**32 - 1),
)
@settings(max_examples=100, deadline=None)
def test_datagrams_from_a_reused_receive_buffer_assemble_as_fed_one_by_one(picks, junk, seed):
    """feed_view (the receive thread's path: the datagram still in its receive buffer)
    makes the same frames, events and counters as feed, whatever the order, repeats,
    losses and garbage."""
    rng = np.random.default_rng(seed)
    frames = [rng.integers(0, 255, (12, 50), np.uint8) for _ in range(3)]
    packets = [p for k, f in enumerate(frames) for p in gvsp.frame_packets(k + 1, f, 0, 200)]
    stream = [packets[i % len(packets)] for i in picks] + junk + packets
    by_bytes, by_view = (gvsp.FrameAssembler(200, max_payload=4096) for _ in range(2))
    buffer = bytearray(65536)
    view = memoryview(buffer)
    for k, data in enumerate(stream):
        buffer[: len(data)] = data
        buffer[len(data) : len(data) + 8] = b"\xff" * 8  # what a longer datagram left there
        now = k * 0.001
        assert _summary(by_view.feed_view(view, len(data), now)) == _summary(
            by_bytes.feed(data, now)
        )
    counters = ("frames", "malformed", "incomplete", "skipped", "leaderless", "late", "resent")
    assert [getattr(by_view, c) for c in counters] == [getattr(by_bytes, c) for c in counters]
