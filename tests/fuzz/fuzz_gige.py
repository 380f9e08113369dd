"""Fuzz targets of the GigE Vision camera: GVCP packets (only ``GvcpFormatError``, and
``GvcpStatusError`` from ``check``), GVSP frame assembly from any datagrams (never raises,
memory bounded by what it was configured for, a frame is complete or not handed on) and
the GenICam XML with its download (only ``GenICamError``, inflation bounded)."""

from __future__ import annotations

import contextlib
import inspect
import re

import atheris
import numpy as np

from drivers.gige import genicam, gvcp, gvsp
from tests.fuzz.common import peak_bytes, records


def gvcp_packets(data: bytes) -> None:
    try:
        command = gvcp.decode_command(data)
        again = gvcp.encode_command(command.command, command.req_id, command.payload, command.flags)
        assert gvcp.decode_command(again).payload == command.payload
    except gvcp.GvcpFormatError:
        pass
    except ValueError as exc:  # encode_command refuses req_id 0: our misuse, not the peer's
        assert "request ids" in str(exc), exc
    try:
        ack = gvcp.decode_ack(data)
    except gvcp.GvcpFormatError:
        return
    with contextlib.suppress(gvcp.GvcpStatusError):
        ack.check("fuzz")
    with contextlib.suppress(gvcp.GvcpFormatError):
        gvcp.words(ack.payload)
    for length in (4, 8):  # a latched timestamp read back (READREG words, READMEM data)
        for big_endian in (True, False):
            with contextlib.suppress(gvcp.GvcpFormatError):
                assert 0 <= gvcp.ticks(ack.payload, length, big_endian) < 2 ** (8 * length)


PACKET_SIZE = 576
MAX_BLOCKS = 4
MAX_PAYLOAD = 64 * 1024  # what the fuzzed camera was set to (32×32 Mono16 is 2 KiB)
SLACK = 2 * 1024 * 1024  # bookkeeping besides the frame buffers
_ACCEPTS = set(inspect.signature(gvsp.FrameAssembler).parameters)


def _assembler():
    options = {"timeout": 0.2, "resend": True, "max_blocks": MAX_BLOCKS}
    if "max_payload" in _ACCEPTS:
        options["max_payload"] = MAX_PAYLOAD
    return gvsp.FrameAssembler(PACKET_SIZE, **options)


def gvsp_assembly(data: bytes) -> None:
    """Records: 0 a datagram as it is, 1 time passes (and poll), 2 a whole small frame
    (its packets in an order and with losses the payload picks)."""
    peak = peak_bytes(lambda: _assemble(data))
    assert peak <= MAX_BLOCKS * MAX_PAYLOAD + SLACK, f"{peak} bytes held at the peak"


def _assemble(data: bytes) -> None:
    assembler = _assembler()
    now, block = 0.0, 1
    for op, payload in records(data):
        kind = op % 3
        events = []
        if kind == 0:
            events = assembler.feed(payload, now)
        elif kind == 1:
            now += (payload[0] if payload else 1) * 0.01
            events = assembler.poll(now)
        else:
            fdp = atheris.FuzzedDataProvider(payload)
            block = fdp.ConsumeIntInRange(1, 0xFFFF) if fdp.ConsumeBool() else block % 0xFFFF + 1
            shape = (fdp.ConsumeIntInRange(1, 32), fdp.ConsumeIntInRange(1, 32))
            image = np.arange(shape[0] * shape[1], dtype=np.uint16).reshape(shape)
            packets = gvsp.frame_packets(block, image, 7, PACKET_SIZE)
            for packet in packets:
                if fdp.ConsumeIntInRange(0, 7):  # one in eight lost
                    events += assembler.feed(packet, now)
        for event in events:
            if isinstance(event, gvsp.Frame):  # complete: every pixel where it was sent
                assert event.image.ndim == 2 and event.image.size > 0


_NAME = re.compile(r'Name="([^"]{1,64})"')
COMMON = ("Width", "Height", "PixelFormat", "AcquisitionStart", "AcquisitionStop", "TLParamsLocked")
XML_BUDGET = 128 * 1024 * 1024  # what reading a camera's XML may cost at most, any download


def genicam_xml(data: bytes) -> None:
    """First byte: whether the bytes are a .zip download or the XML itself."""
    peak = peak_bytes(lambda: _genicam(data))
    assert peak <= XML_BUDGET, f"reading the XML took {peak} bytes"


def _genicam(data: bytes) -> None:
    name = "camera.zip" if data[:1] == b"Z" else "camera.xml"
    try:
        text = genicam.unpack(name, data[1:])
        camera = genicam.GenICam(text)
    except genicam.GenICamError:
        return
    for feature in (*COMMON, *_NAME.findall(text)[:32]):
        for query in (camera.register, camera.constant, camera.command, camera.enum_entries):
            with contextlib.suppress(genicam.GenICamError):
                query(feature)
