"""GigE Vision: packet layouts, decoders on arbitrary bytes, frame assembly under loss and
reordering, the driver against our camera simulator, control privilege, Aravis both ways,
and the image evaluations on rendered images."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.gige import gvcp, gvsp
from drivers.gige.camera import GigECamera, _Control
from drivers.gige.genicam import GenICam, parse_url
from drivers.sensor import driver_class
from simulators.gige_camera import XML, Faults, GigECameraSimulator
from tests.aravis_peer import FAKE, fake_camera, needs_fake, stream_until
from vsd.evaluation.image import edge_along_line, edge_distance, hole_centre


def test_gvcp_layouts():
    assert (
        gvcp.encode_command(gvcp.READREG, 1, gvcp.readreg([0x938])).hex()
        == "4201008000040001" + "00000938"
    )
    assert gvcp.readmem(0x200, 512).hex() == "00000200" + "0000" + "0200"
    ack = gvcp.decode_ack(bytes.fromhex("0000008100040001") + struct.pack(">I", 3000))
    assert ack.answer == gvcp.READREG + 1 and gvcp.words(ack.payload) == [3000]
    with pytest.raises(gvcp.GvcpStatusError, match="access denied"):
        gvcp.decode_ack(gvcp.encode_ack(0x8006, 0x83, 5)).check("WRITEREG CCP")
    assert gvcp.packetresend(0, 7, 3, 9).hex() == "0000" + "0007" + "00000003" + "00000009"


def test_gvsp_layouts():
    lead = gvsp.leader(5, (1 << 40) + 7, gvsp.MONO8, 640, 480, 2, 3)
    assert len(lead) == 44 and lead[:8].hex() == "0000000501000000"
    assert struct.unpack_from(">H", lead, 10)[0] == 1  # payload type: image
    assert struct.unpack_from(">III", lead, 20) == (gvsp.MONO8, 640, 480)
    parsed = gvsp.parse_leader(gvsp.parse_packet(lead))
    assert parsed.timestamp == (1 << 40) + 7 and (parsed.offset_x, parsed.offset_y) == (2, 3)
    trailer = gvsp.trailer(5, 9, 480)
    assert len(trailer) == 16 and trailer[4] == gvsp.TRAILER
    packets = gvsp.frame_packets(1, np.zeros((10, 100), np.uint8), 0, 536)
    assert [len(p) - 8 for p in packets[1:-1]] == [500, 500]  # SCPS − 36 data per packet


@given(st.binary(max_size=100))
def test_gvcp_decoders_raise_only_their_error(data):
    for decode in (gvcp.decode_ack, gvcp.decode_command):
        with contextlib.suppress(gvcp.GvcpFormatError):
            decode(data)


@given(st.lists(st.binary(max_size=80), max_size=30))
@settings(max_examples=150)
def test_the_assembler_survives_any_datagrams(datagrams):
    assembler = gvsp.FrameAssembler(576)
    for k, data in enumerate(datagrams):
        assembler.feed(data, k * 0.01)
    assembler.poll(10.0)


def _image(k: int) -> np.ndarray:
    """A frame whose every pixel says which frame it is (torn frames would show)."""
    return np.full((48, 64), k % 251, np.uint8)


def test_assembly_in_any_order_with_repeats_and_a_resend_for_what_is_missing(rng):
    packets = gvsp.frame_packets(3, _image(3), 1234, 536)
    assembler = gvsp.FrameAssembler(536)
    middle = packets[1:-1]
    order = rng.permutation(len(middle))
    lost = set(order[:2])
    events = assembler.feed(packets[0], 0.0)
    for i in order:
        if i not in lost:
            events += assembler.feed(middle[i], 0.0)
            events += assembler.feed(middle[i], 0.0)  # a duplicate
    events += assembler.feed(packets[-1], 0.0)
    asked = [e for e in events if isinstance(e, gvsp.Resend)]
    assert sorted(i + 1 for i in lost) == [p for r in asked for p in range(r.first, r.last + 1)]
    for i in lost:
        events += assembler.feed(middle[i], 0.01)
    frames = [e for e in events if isinstance(e, gvsp.Frame)]
    assert len(frames) == 1 and np.array_equal(frames[0].image, _image(3))
    # a block that never completes is reported, not delivered
    assembler.feed(gvsp.frame_packets(4, _image(4), 0, 536)[0], 1.0)
    assert [type(e) for e in assembler.poll(1.5)] == [gvsp.Incomplete]


async def _stream(simulator: GigECameraSimulator, enough: int, **kw):
    """The driver against the simulator until ``enough`` frames came (not for a fixed
    time: connecting, the XML and GenApi's first load take long on a busy machine)."""
    await simulator.start()
    camera = GigECamera("cam", "127.0.0.1", port=simulator.address[1], rate=simulator.rate, **kw)
    frames = await stream_until(camera, lambda frames: len(frames) >= enough)
    owner = simulator.owner
    await simulator.close()
    return camera, frames, owner


@pytest.mark.parametrize("loss", [0.0, 0.03])
def test_driver_gets_every_frame_complete_despite_loss_and_reordering(loss):
    sim = GigECameraSimulator(
        lambda t: _image(int(t * 1000)),
        width=64,
        height=48,
        rate=40,
        faults=Faults(loss=loss, reorder=0.05, seed=3),
    )
    camera, frames, owner = asyncio.run(_stream(sim, 40, packet_size=576))
    assert camera.model == "vsd simulated camera" and owner is None  # control released
    # every frame from the first to the last received one arrived (by block id, not by
    # the clock: the ones still on their way at the end are not missing)
    assert len(frames) == frames[-1].counter - frames[0].counter + 1 <= sim.frames_sent
    assert camera.incomplete == 0
    for frame in frames:  # never a torn frame: every pixel from the same source frame
        assert frame.value.shape == (48, 64) and np.all(frame.value == frame.value[0, 0])
    if loss:
        assert camera.resend_requests > 0 and sim.packets_resent > 0
    stamps = [f.device_time for f in frames]
    assert stamps == sorted(stamps)


def test_without_resend_a_lossy_frame_is_reported_incomplete_never_delivered_torn():
    sim = GigECameraSimulator(
        lambda t: _image(int(t * 1000)),
        width=64,
        height=48,
        rate=40,
        faults=Faults(loss=0.05, seed=5),
    )
    sim.registers[gvcp.GVCP_CAPABILITY] = 0  # this camera cannot resend
    camera, frames, _ = asyncio.run(_stream(sim, 40, packet_size=576, frame_timeout=0.1))
    assert camera.incomplete > 0 and camera.resend_requests == 0
    assert all(np.all(f.value == f.value[0, 0]) for f in frames)


def test_only_the_controller_may_write_and_a_lost_heartbeat_frees_the_camera():
    async def run():
        sim = await GigECameraSimulator(heartbeat_ms=300).start()
        loop = asyncio.get_running_loop()
        _, first = await loop.create_datagram_endpoint(_Control, remote_addr=sim.address)
        _, second = await loop.create_datagram_endpoint(_Control, remote_addr=sim.address)
        await first.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.CCP, 2)]))
        with pytest.raises(gvcp.GvcpStatusError, match="access denied"):
            await second.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.CCP, 2)]))
        await asyncio.sleep(0.4)  # the first stops its heartbeat
        await second.request(gvcp.WRITEREG, gvcp.writereg([(gvcp.CCP, 2)]))
        owner, taker = sim.owner, second.transport.get_extra_info("sockname")
        for protocol in (first, second):
            protocol.transport.close()
        await sim.close()
        return owner, taker

    owner, taker = asyncio.run(run())
    assert tuple(owner) == tuple(taker)  # the second client has control now


def test_genicam_features_of_the_simulator():
    features = GenICam(XML.decode())
    assert features.register("Width").address == 0x20000
    register, value = features.command("AcquisitionStart")
    assert (register.address, value) == (0x20018, 1)
    assert features.enum_entries("PixelFormat")["Mono8"] == gvsp.MONO8
    assert parse_url("Local:arv-fake-camera.xml;10000;3e67") == (
        "arv-fake-camera.xml",
        0x10000,
        0x3E67,
    )
    assert driver_class("gige") is GigECamera


ARV_TOOL = shutil.which("arv-tool-0.8")


@needs_fake
def test_aravis_fake_camera_streams_to_our_driver():
    with fake_camera("VSDTEST"):
        camera = GigECamera("fake", "127.0.0.1", rate=25)
        frames = asyncio.run(stream_until(camera, lambda frames: len(frames) >= 3))
    # a stream; the fake camera cannot resend, so a frame the kernel dropped packets of on
    # a busy machine is lost, but never silently: each one between the first and the last
    # received (block ids) is counted
    assert len(frames) >= 3 and frames[-1].value.shape == (512, 512)
    span = frames[-1].counter - frames[0].counter + 1
    assert len(frames) + camera.counters.lost >= span and "Fake" in camera.model


@pytest.mark.skipif(
    ARV_TOOL is None, reason="Aravis' arv-tool is not installed (apt-get install aravis-tools-cli)"
)
def test_aravis_arv_tool_reads_and_writes_our_simulator():
    async def run():
        sim = await GigECameraSimulator().start("127.0.0.2", gvcp.PORT)
        try:
            results = []
            for args in (
                ["control", "R[0x938]"],
                ["features"],
                ["control", "Width=320", "Width", "PixelFormat"],
            ):
                proc = await asyncio.create_subprocess_exec(
                    ARV_TOOL,
                    "-a",
                    "127.0.0.2",
                    *args,
                    stdout=asyncio.subprocess.PIPE,
                    stderr=asyncio.subprocess.STDOUT,
                )
                out, _ = await asyncio.wait_for(proc.communicate(), 10)
                results.append(out.decode())
            return results, sim.registers[0x20000]
        finally:
            await sim.close()

    (heartbeat, features, control), width = asyncio.run(run())
    assert "0x00000bb8" in heartbeat  # 3000 ms
    assert "AcquisitionStart" in features and "PixelFormat" in features
    assert "Width = 320" in control and "PixelFormat = Mono8" in control and width == 320


# -- image evaluations ---------------------------------------------------------------------


def test_hole_centre_on_a_rendered_image_is_sub_pixel_and_in_mm():
    from simulators.physics.example import CAMERA_MM_PER_PIXEL, example_cell

    cell = example_cell(noise=1.0)
    home = cell.robot.home.copy()
    found = []
    for dx in (0.0, 0.37):
        cell.robot.move_to(home + [dx, 0, 0, 0, 0, 0])
        cell.run_for(1.0)
        image = cell.latest("camera").data.image[0]
        found.append(hole_centre(image, "x", CAMERA_MM_PER_PIXEL).value)
    # the hole moves opposite to the tool, 1:1 in mm on the sheet (0.37 mm ≈ 0.64 px)
    assert found[0] - found[1] == pytest.approx(0.37, abs=0.02)
    assert not hole_centre(np.full((40, 40), 200, np.uint8)).ok


def test_edges_along_a_search_line_sub_pixel():
    from scipy.ndimage import gaussian_filter

    _, u = np.mgrid[0:60, 0:200].astype(float)
    for left, right in ((50.3, 120.7), (61.5, 90.25)):
        # a dark bar from x = left to x = right; each pixel (u ± 0.5) as dark as it is
        # covered, then the blur of an optic
        covered = np.clip(u + 0.5 - left, 0, 1) * np.clip(right - (u - 0.5), 0, 1)
        image = gaussian_filter(220.0 - 190.0 * covered, 1.0).astype(np.uint8)
        first = edge_along_line(image, (10, 30), (80, 30), scale=0.1)
        assert first.value == pytest.approx((left - 10) * 0.1, abs=0.02)  # 0.2 px
        width = edge_distance(image, (10, 30), (190, 30), scale=0.1)
        assert width.value == pytest.approx((right - left) * 0.1, abs=0.02)
    assert not edge_along_line(image, (10, 30), (400, 30)).ok  # leaves the image
    assert not edge_distance(np.full((60, 200), 100, np.uint8), (10, 30), (190, 30)).ok


def test_discovery_finds_our_simulator_and_aravis_fake_camera():
    from drivers.gige.camera import discover

    async def ours():
        sim = await GigECameraSimulator(serial="VSD-42").start("127.0.0.1", 0)
        try:
            return await discover("127.0.0.1", port=sim.address[1], timeout=0.3)
        finally:
            await sim.close()

    (found,) = asyncio.run(ours())
    assert (found.manufacturer, found.model, found.serial) == (
        "vsd",
        "vsd simulated camera",
        "VSD-42",
    )
    if FAKE is None:
        return
    with fake_camera("VSDDISC"):  # it answered DISCOVERY once: now as a client sees it
        cameras = asyncio.run(discover("127.0.0.1", timeout=0.5))
    assert [c.serial for c in cameras] == ["VSDDISC"]


def test_write_memory_and_register_round_trip():
    async def run():
        sim = await GigECameraSimulator().start()
        camera = GigECamera("cam", "127.0.0.1", port=sim.address[1])
        loop = asyncio.get_running_loop()
        _, camera._control = await loop.create_datagram_endpoint(_Control, remote_addr=sim.address)
        try:
            await camera.write_register(gvcp.CCP, 2)
            await camera.write_memory(0x20000, struct.pack(">II", 320, 200))  # Width, Height
            return (
                await camera.read_register(0x20000),
                await camera.read_register(0x20004),
                await camera.read_memory(gvcp.MODEL, 20),
            )
        finally:
            camera._control.transport.close()
            await sim.close()

    width, height, model = asyncio.run(run())
    assert (width, height) == (320, 200) and model == b"vsd simulated camera"
