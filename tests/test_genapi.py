"""GenICam features through the EMVA GenApi (``genicam``) with our GVCP client as its port:
against our simulator and Aravis' fake camera (each XML fetched from the camera over GVCP,
as from a real one), and against two richer GenICam files written for these tests
(selectors, masked registers, a StructReg, pIsAvailable; SwissKnife, IntSwissKnife,
Converter, IntConverter, pValue and pAddress indirection, 8-byte and little-endian
registers). The hand-written resolver stays as the tested fallback."""

from __future__ import annotations

import asyncio
import contextlib
import struct
from pathlib import Path

import pytest

from drivers.gige import gvcp, pixels
from drivers.gige.camera import GigECamera
from drivers.gige.genapi import Features, register_io
from drivers.gige.genicam import GenICamError
from simulators.gige_camera import REG, GigECameraSimulator
from tests.aravis_peer import fake_camera, needs_fake

DATA = Path(__file__).parent / "data" / "genicam"


class Memory:
    """A device's register space as bytes: the port of the file tests."""

    def __init__(self, size: int):
        self.bytes = bytearray(size)
        self.reads = 0

    def read(self, address: int, length: int) -> bytes:
        self.reads += 1
        return bytes(self.bytes[address : address + length])

    def write(self, address: int, data: bytes) -> None:
        self.bytes[address : address + len(data)] = data

    def word(self, address: int) -> int:
        return struct.unpack_from(">I", self.bytes, address)[0]


def _features(name: str, memory: Memory) -> Features:
    return Features((DATA / name).read_text(), memory.read, memory.write)


def test_selectors_masked_bits_struct_entries_and_availability():
    memory = Memory(0x6000)
    f = _features("selectors.xml", memory)
    # a selector: each channel's gain in its own register, 4 bytes apart
    f.set("GainSelector", "Blue")
    f.set("Gain", 100)
    f.set("GainSelector", "Red")
    f.set("Gain", 8)
    assert [memory.word(0x3000 + 4 * k) for k in range(4)] == [0, 8, 0, 100]
    f.set("GainSelector", "Blue")
    assert f.get("Gain") == 100
    with pytest.raises(GenICamError, match="dividable without rest by Inc = 2"):
        f.set("Gain", 7)
    with pytest.raises(GenICamError, match="Max = 480"):
        f.set("Gain", 482)
    # three features in one control word, bits counted from the MSB
    f.set("TriggerMode", "On")
    f.set("TriggerSource", "Line0")
    f.set("TriggerDelay", 500)
    assert memory.word(0x2000) == 500 << 16 | 1 << 4 | 1
    # an entry available only when the camera says so
    assert f.limits("TriggerSource") == ("Software", "Line0")
    with pytest.raises(GenICamError, match="TriggerSource"):
        f.set("TriggerSource", "Line1")
    memory.bytes[0x5003] = 1  # the status register: a second line is fitted
    assert "Line1" in f.limits("TriggerSource")
    f.set("TriggerSource", "Line1")
    assert memory.word(0x2000) == 500 << 16 | 2 << 4 | 1 and f.get("TriggerMode") == "On"
    # a little-endian StructReg: two 4-bit fields and a flag
    f.set("BinningHorizontal", 2)
    f.set("BinningVertical", 4)
    f.set("ReverseX", True)
    assert memory.bytes[0x4000:0x4004].hex() == "02040080"
    assert (f.get("BinningVertical"), f.get("ReverseX")) == (4, True)


def test_formulas_converters_and_indirection():
    memory = Memory(0x1000)
    struct.pack_into(">IIII", memory.bytes, 0x100, 640, 480, pixels.MONO8, 1)
    struct.pack_into(">Q", memory.bytes, 0x118, 0x123456789AB)
    struct.pack_into(">I", memory.bytes, 0x200, 0x800)  # where the user block is
    struct.pack_into(">I", memory.bytes, 0x800, 77)
    f = _features("formulas.xml", memory)
    assert f.limits("Width") == (16, 2048, 16) and f.get("PayloadSize") == 640 * 480
    f.set("BinningHorizontal", 2)  # WidthMax is a formula of the binning
    assert f.limits("Width") == (16, 1024, 16)
    with pytest.raises(GenICamError, match="Max = 1024"):
        f.set("Width", 1040)
    f.set("BinnedWidth", 1280)  # an IntConverter: written back through the binning
    assert f.get("Width") == 640 and memory.word(0x100) == 640
    f.set("PixelFormat", "Mono12p")
    assert f.get("PayloadSize") == 640 * 480 * 3 // 2  # the conditional formula
    assert f.get_int("PixelFormat") == pixels.MONO12P
    f.set("ExposureTime", 2015.0)  # a Converter to 20 µs ticks after 15 µs
    assert memory.word(0x110) == 100 and f.get("ExposureTime") == 2015.0
    assert f.get("AcquisitionFrameRateMax") == pytest.approx(1e6 / (2015 + 4800))
    f.set("Gain", 6.5)
    assert struct.unpack_from("<f", memory.bytes, 0x120)[0] == 6.5
    assert f.get("Timestamp") == 0x123456789AB  # 8 bytes
    assert f.get("UserID") == 77  # pAddress: the register's address read from 0x200
    f.set("UserID", 5)
    assert memory.word(0x800) == 5
    with pytest.raises(GenICamError, match="not writable"):
        f.set("Timestamp", 5)
    with pytest.raises(GenICamError, match="not a finite number"):
        f.set("Gain", float("nan"))
    with pytest.raises(GenICamError, match="no feature 'Nope'"):
        f.get("Nope")
    assert (f.kind("ExposureTime"), f.kind("PayloadSize")) == ("Float", "Integer")


def test_a_port_failure_is_one_genicam_error_with_the_transport_message():
    memory = Memory(0x1000)

    def broken(address, length):
        raise gvcp.GvcpStatusError(0x8003, f"READMEM {address:#x}")

    f = Features((DATA / "formulas.xml").read_text(), broken, memory.write)
    with pytest.raises(GenICamError, match="READMEM 0x100: invalid address"):
        f.get("Width")
    with pytest.raises(GenICamError, match="does not parse"):
        Features("<Reg", memory.read, memory.write)


@contextlib.asynccontextmanager
async def _connected(sim: GigECameraSimulator | None, **kw):
    port = sim.address[1] if sim is not None else gvcp.PORT
    camera = GigECamera("cam", "127.0.0.1", port=port, rate=25, **kw)
    await camera._connect()
    try:
        yield camera
    finally:
        await camera._disconnect()


def test_our_simulator_through_genapi_over_gvcp():
    async def scenario():
        sim = await GigECameraSimulator(width=640, height=480, rate=10).start()
        try:
            async with _connected(sim, width=320, height=240, pixel_format="Mono16") as cam:
                assert cam.feature_source == "GenApi"
                g = cam.genapi
                r = sim.registers

                async def call(function, *args):
                    return await cam._in_genapi(function, *args)

                assert (r[REG["Width"]], r[REG["Height"]]) == (320, 240)
                assert r[REG["PixelFormat"]] == pixels.MONO16
                assert await call(g.get, "PayloadSize") == 320 * 240 * 2
                assert await call(g.limits, "Width") == (4, 640, 4)
                with pytest.raises(GenICamError, match="Inc = 4"):
                    await cam.set_feature("Width", 322)
                await cam.set_feature("OffsetX", 64)  # Width's maximum follows the offset
                assert await call(g.limits, "Width") == (4, 576, 4)
                assert await call(g.limits, "OffsetX") == (0, 320, 4)
                with pytest.raises(GenICamError, match="Max = 576"):
                    await cam.set_feature("Width", 580)
                await cam.set_feature("OffsetY", 8)
                await cam.set_feature("ExposureTime", 2500.0)
                assert struct.unpack(">f", struct.pack(">I", r[REG["ExposureTime"]]))[0] == 2500
                await cam.set_feature("Gain", 3.5)  # the Converter writes tenths of a dB
                assert r[REG["GainRaw"]] == 35
                await cam.set_feature("GevSCPSPacketSize", 1400)  # masked: low 16 bits
                assert r[gvcp.SCPS0] & 0xFFFF == 1400
                await cam.set_feature("TriggerMode", "On")
                await cam.command("TriggerSoftware")
                assert sim.triggers == 1 and r[REG["TriggerMode"]] == 1
                await cam.command("AcquisitionStop")
                assert r[REG["Acquisition"]] == 0
                await cam.command("AcquisitionStart")
                assert r[REG["Acquisition"]] == 1
                assert await cam.get_feature("PixelFormat") == pixels.MONO16
                # the timestamp latch through GenApi: executed, one value by both names
                # (two words by a formula, one 8-byte register)
                latches = sim.latches
                await cam.command("GevTimestampControlLatch")
                assert sim.latches == latches + 1
                value = await cam.get_feature("GevTimestampValue")
                assert value > 0 and await cam.get_feature("TimestampLatchValue") == value
        finally:
            await sim.close()

    asyncio.run(scenario())


def test_the_hand_written_resolver_is_the_fallback_for_a_file_genapi_refuses():
    async def scenario():
        sim = GigECameraSimulator(width=64, height=48, rate=20)
        # elements out of the schema's order: GenApi refuses the file, ours reads it
        sim.xml = sim.xml.replace(
            b"<Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>",
            b"<AccessMode>RW</AccessMode><Length>4</Length><pPort>Device</pPort>",
            1,
        )
        await sim.start()
        try:
            async with _connected(sim, width=32) as cam:
                return cam.feature_source, sim.registers[REG["Width"]], cam.expect
        finally:
            await sim.close()

    source, width, expect = asyncio.run(scenario())
    assert source.startswith("vsd resolver (GenApi cannot load")
    assert width == 32 and (expect.width, expect.height) == (32, 48)


@needs_fake
def test_aravis_fake_camera_xml_through_genapi_over_gvcp():
    with fake_camera("GENAPI"):

        async def scenario():
            async with _connected(None, width=256, height=128, pixel_format="Mono16") as cam:
                g, out = cam.genapi, {}

                async def call(function, *args):
                    return await cam._in_genapi(function, *args)

                out["source"] = cam.feature_source
                out["size"] = (await cam.read_register(0x100), await cam.read_register(0x104))
                out["format"] = await cam.read_register(0x128)
                out["payload"] = await call(g.get, "PayloadSize")  # an IntSwissKnife
                await cam.set_feature("ExposureTimeAbs", 5000.0)  # Float over a Converter
                out["exposure"] = await cam.read_register(0x120)
                await cam.set_feature("AcquisitionFrameRate", 20.0)  # 1e6 / period
                out["period"] = await cam.read_register(0x138)
                await cam.set_feature("GainRaw", 3)
                out["gain"] = await cam.read_register(0x110)
                await cam.set_feature("TriggerMode", "On")
                out["trigger"] = await cam.read_register(0x300)
                out["vendor"] = await call(g.get, "DeviceVendorName")
                return out

        seen = asyncio.run(scenario())
    assert seen["source"] == "GenApi"
    assert seen["size"] == (256, 128) and seen["format"] == pixels.MONO16
    assert seen["payload"] == 256 * 128 * 2
    assert (seen["exposure"], seen["period"], seen["gain"]) == (5000, 50000, 3)
    assert seen["trigger"] == 1 and seen["vendor"] == "Aravis"


def test_register_io_uses_whole_words_and_read_modify_write_for_other_spans():
    words = {a: 0x11223344 + a for a in range(0, 64, 4)}
    calls = []

    def read_register(address):
        calls.append(("READREG", address))
        return words[address]

    def write_register(address, value):
        calls.append(("WRITEREG", address))
        words[address] = value

    def read_memory(address, count):
        calls.append(("READMEM", address, count))
        return b"".join(struct.pack(">I", words[a]) for a in range(address, address + count, 4))

    def write_memory(address, data):
        calls.append(("WRITEMEM", address, len(data)))
        for k in range(0, len(data), 4):
            words[address + k] = struct.unpack_from(">I", data, k)[0]

    read, write = register_io(read_register, write_register, read_memory, write_memory)
    assert read(8, 4) == struct.pack(">I", 0x11223344 + 8) and calls[-1] == ("READREG", 8)
    assert read(6, 4) == struct.pack(">II", 0x11223348, 0x1122334C)[2:6]
    assert calls[-1] == ("READMEM", 4, 8)
    write(16, b"\x00\x00\x00\x05")
    assert words[16] == 5 and calls[-1] == ("WRITEREG", 16)
    write(21, b"\xaa\xbb")  # two bytes inside a word: the rest of it kept
    assert words[20] == (0x11223344 + 20) & 0xFF0000FF | 0x00AABB00
    assert calls[-2:] == [("READMEM", 20, 4), ("WRITEMEM", 20, 4)]
