"""GigE Vision input from the network that must neither stop nor fool the camera driver:
forged stream packets, giant leaders, GenICam files that are not, and a camera that refuses
control (issue 17's reproducers)."""

from __future__ import annotations

import asyncio
import contextlib
import io
import socket
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from drivers.gige import gvcp, gvsp
from drivers.gige.camera import GigECamera
from drivers.gige.genicam import GenICam, GenICamError, unpack
from drivers.sensor import DriverError, Health
from simulators.gige_camera import XML, GigECameraSimulator


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def _bomb(mib: int) -> bytes:
    buffer = io.BytesIO()
    with (
        zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as archive,
        archive.open("camera.xml", "w", force_zip64=True) as member,
    ):
        for _ in range(mib):
            member.write(bytes(1 << 20))
    return buffer.getvalue()


@pytest.mark.parametrize(
    "name, data, message",
    [
        ("camera.zip", _bomb(64), "inflates to more than"),
        ("camera.zip", b"PK\x03\x04 this is no zip at all", "not a readable zip"),
        ("camera.zip", _zip({}), "the zip is empty"),
    ],
)
def test_genicam_downloads_that_are_not_a_file_are_one_error(name, data, message):
    with pytest.raises(GenICamError, match=message):
        unpack(name, data)


@pytest.mark.parametrize(
    "xml, message",
    [
        ("<Reg", "does not parse"),
        ('<?xml version="1.0"?><!DOCTYPE r [<!ELEMENT r ANY>]><r/>', "does not parse"),
        ('<?xml version="1.0" encoding="utf-8p"?><r/>', "unknown encoding"),
        (
            '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><r>&a;</r>',
            "does not parse",
        ),
        (XML.decode().replace("<Address>0x20000</Address>", "<Address>zz</Address>"), "'zz'"),
    ],
)
def test_malformed_genicam_xml_is_one_error(xml, message):
    with pytest.raises(GenICamError, match=message):
        GenICam(xml).register("Width")


def test_a_nameless_enum_entry_is_not_offered_as_a_choice():
    # an EnumEntry without a Name was listed under None, and the resolver's "has no
    # entry … (has A, B)" message then failed with a TypeError joining the names
    mono8 = '<EnumEntry Name="Mono8"'
    xml = XML.decode().replace(mono8, "<EnumEntry><Value>7</Value></EnumEntry>" + mono8, 1)
    assert xml != XML.decode()
    entries = GenICam(xml).enum_entries("PixelFormat")
    assert None not in entries
    assert entries["Mono8"] == gvsp.MONO8
    assert ", ".join(entries)


def test_protocol_errors_are_driver_errors_so_the_driver_reconnects():
    assert issubclass(GenICamError, DriverError)
    assert issubclass(gvcp.GvcpStatusError, DriverError)


def test_a_camera_used_before_it_connects_says_so():
    # it was an AttributeError on None (logged as a bug), not the driver's own error
    camera = GigECamera("cam", "127.0.0.1")
    with pytest.raises(DriverError, match="not connected"):
        asyncio.run(camera.read_register(gvcp.CCP))
    with pytest.raises(DriverError, match="not connected"):
        asyncio.run(camera.get_feature("Width"))


def test_the_hand_written_resolver_refuses_a_fraction_for_its_integer_registers():
    # GenApi converts a Float feature; our resolver has only integer registers, and a
    # float reached struct.pack (struct.error) instead of one clear error
    camera = GigECamera("cam", "127.0.0.1")
    camera.features = GenICam(XML.decode())
    with pytest.raises(GenICamError, match=r"Width: the vsd resolver writes integers, not 3\.5"):
        asyncio.run(camera.set_feature("Width", 3.5))
    assert issubclass(gvcp.GvcpFormatError, DriverError)


async def _run_camera(sim: GigECameraSimulator, seconds: float, during=None, **kw):
    camera = GigECamera("cam", "127.0.0.1", port=sim.address[1], rate=sim.rate, **kw)
    frames = []
    camera.subscribe(frames.append)
    task = asyncio.create_task(camera.run())
    try:
        if during is not None:
            await during(camera)
        await asyncio.sleep(seconds)
        assert not task.done(), "the driver task ended"
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return camera, frames


def _wait_for(predicate, timeout: float = 30.0):  # a deadline for a busy machine
    async def wait():
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not predicate() and loop.time() < end:
            await asyncio.sleep(0.02)

    return wait()


def test_stream_packets_from_another_address_are_dropped_and_giant_leaders_refused():
    forged = np.full((48, 64), 7, np.uint8)
    after = []

    async def attack(camera):
        await _wait_for(lambda: camera.counters.samples > 2)
        port = camera._stream_socket.getsockname()[1]
        ahead = camera.last_sample.counter + 3
        huge = gvsp.leader(ahead + 1, 0, gvsp.MONO16, 65536, 65536)  # 8 GiB
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.3", 0))  # a forged frame ahead of the camera's counter
            for packet in [*gvsp.frame_packets(ahead, forged, 0, 576), huge]:
                attacker.sendto(packet, ("127.0.0.1", port))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))  # the camera's address: cannot be told apart …
            attacker.sendto(huge, ("127.0.0.1", port))  # … but it asks too much
        after.append(camera.counters.samples)
        await _wait_for(lambda: camera.counters.samples > after[0] + 5)  # it goes on

    async def scenario():
        sim = await GigECameraSimulator(
            lambda t: np.full((48, 64), 200, np.uint8), width=64, height=48, rate=40
        ).start()
        try:
            return await _run_camera(sim, 0.0, attack, packet_size=576)
        finally:
            await sim.close()

    camera, frames = asyncio.run(scenario())
    forged_packets = len(gvsp.frame_packets(1, forged, 0, 576)) + 1
    assert camera.stream.foreign == forged_packets  # every datagram from 127.0.0.3
    assert all(np.all(f.value == 200) for f in frames)  # the forged frame never
    assert camera.stream.refused == 1 and camera.counters.samples > after[0] + 5  # goes on
    assert camera.health == Health.STREAMING and camera.counters.reconnects == 0


def test_a_camera_that_denies_control_is_retried_and_health_says_why():
    async def scenario():
        sim = await GigECameraSimulator(rate=40, width=64, height=48).start()
        sim.owner, sim.last_contact = ("127.0.0.9", 5), float("inf")  # someone else has it

        async def release(camera):
            await _wait_for(lambda: camera.counters.reconnects >= 2)
            state = (camera.health, camera.counters.last_error)
            sim.owner = None
            await _wait_for(lambda: camera.counters.samples > 0)
            states.append(state)

        states = []
        try:
            camera, _ = await _run_camera(sim, 0.1, release, backoff=(0.05, 0.1))
        finally:
            await sim.close()
        return camera, states[0]

    camera, (health, reason) = asyncio.run(scenario())
    assert health == Health.FAILED and "another application has control" in reason
    assert camera.counters.samples > 0  # and once released, the driver took over


def test_a_camera_with_malformed_genicam_xml_keeps_the_driver_retrying():
    async def scenario():
        sim = GigECameraSimulator(rate=40, width=64, height=48)
        sim.xml = sim.xml.replace(b"<Address>0x20000</Address>", b"<Address>zz</Address>")
        await sim.start()
        try:
            return await _run_camera(
                sim,
                0.0,
                lambda camera: _wait_for(lambda: camera.counters.reconnects >= 2),
                backoff=(0.05, 0.1),
            )
        finally:
            await sim.close()

    camera, _ = asyncio.run(scenario())
    assert camera.health == Health.FAILED and "'zz'" in camera.counters.last_error


def test_a_zip_with_a_corrupt_deflate_stream_is_one_error():
    good = _zip({"camera.xml": XML})
    # keep the headers, spoil the compressed data (found by the fuzzer as zlib.error)
    start = good.index(b"camera.xml") + len("camera.xml")
    spoiled = (
        good[:start] + bytes(b ^ 0x5A for b in good[start : start + 200]) + good[start + 200 :]
    )
    with pytest.raises(GenICamError, match="not a readable zip"):
        unpack("camera.zip", spoiled)


CRASHES_GENAPI = """
import sys
from drivers.gige.genapi import Features
from drivers.gige.genicam import GenICamError
from simulators.gige_camera import XML
# a register as the port of another register: GenApi 1.6 segfaults on connect
xml = XML.decode().replace("<pPort>Device</pPort>", "<pPort>GainRawReg</pPort>", 1)
try:
    Features(xml, lambda a, n: bytes(n), lambda a, d: None)
except GenICamError as exc:
    print(exc)
"""


def _in_child(code: str) -> list[str]:
    """Run in a child process (should a guard regress, the crash must not take pytest
    along): the lines it printed."""
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-400:]}"
    return done.stdout.splitlines()


def test_a_genicam_file_that_would_crash_genapi_is_refused_before_it_gets_there():
    (line,) = _in_child(CRASHES_GENAPI)
    assert "pPort names 'GainRawReg', a IntReg, not a port" in line


# a crash the reference check does not know: a pPort naming a ConfRom (a legal node, in
# the check's list of ports) segfaults GenApi 1.6 on load; GenApi must see the file first
# in a child process, so an unknown crash costs that child, not the driver
CRASHES_GENAPI_UNCHECKED = """
import sys
from drivers.gige.genapi import Features
from drivers.gige.genicam import GenICamError
from simulators.gige_camera import XML
rom = (
    '<ConfRom Name="Rom"><Unit>1</Unit><Address>0</Address><Length>4</Length>'
    '<pPort>Device</pPort></ConfRom><IntReg Name="OnRom"><Address>0</Address>'
    '<Length>4</Length><AccessMode>RO</AccessMode><pPort>Rom</pPort><Sign>Unsigned</Sign>'
    '<Endianess>BigEndian</Endianess></IntReg></RegisterDescription>'
)
xml = XML.decode().replace("</RegisterDescription>", rom)
for attempt in range(2):  # a refused file stays refused (only good ones are remembered)
    try:
        Features(xml, lambda a, n: bytes(n), lambda a, d: None)
    except GenICamError as exc:
        print(exc)
"""


def test_a_genicam_file_that_crashes_genapi_unforeseen_costs_a_child_not_the_driver():
    lines = _in_child(CRASHES_GENAPI_UNCHECKED)
    assert len(lines) == 2 and all("GenApi crashed" in line for line in lines), lines
    assert "SIGSEGV" in lines[0]


def test_the_stream_goes_to_the_address_the_camera_is_reached_from():
    # a camera on 127.0.0.2 (as a real one on its own network): without local_address the
    # driver tells it the interface address the kernel uses to reach it, not a fixed one
    async def scenario():
        sim = await GigECameraSimulator(width=64, height=48, rate=40).start("127.0.0.2", 0)
        camera = GigECamera("cam", "127.0.0.2", port=sim.address[1], rate=40)
        try:
            await camera._connect()
            await _wait_for(lambda: camera.counters.samples > 0)
            return sim.registers[gvcp.SCDA0], camera.counters.samples
        finally:
            await camera._disconnect()
            await sim.close()

    destination, samples = asyncio.run(scenario())
    assert socket.inet_ntoa(destination.to_bytes(4, "big")) == "127.0.0.1" and samples > 0


def test_a_frame_completed_after_the_loop_closed_does_not_kill_the_receive_thread():
    # the driver's loop may close while its receive thread still hands on a frame (a
    # busy machine: the join on disconnect timed out); the thread must end quietly
    camera = GigECamera("cam", "127.0.0.1")
    loop = asyncio.new_event_loop()
    loop.close()
    frame = gvsp.Frame(1, np.zeros((2, 2), np.uint8), 0, 0.0, 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as resend:
        assert camera._events(loop, [frame], resend) is True  # the thread is told to end


def test_the_assembler_keeps_open_every_block_its_timeout_can_hold():
    # 100 frames/s and a 0.5 s timeout: ~50 blocks may wait for a resend at once; evicting
    # all but 8 lost frames whose resend was on its way (bench_gige at 1 % loss)
    camera = GigECamera("cam", "127.0.0.1", rate=100, frame_timeout=0.5)
    camera.expect = gvsp.Expect(gvsp.MONO8, 1280, 1024)
    assert camera._assembler(resend=True).max_blocks >= 50
    camera.expect = gvsp.Expect(gvsp.MONO16, 8192, 8192)  # 128 MiB a frame: the budget
    assert camera._assembler(resend=True).max_blocks == 8
