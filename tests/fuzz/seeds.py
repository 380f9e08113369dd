"""The inputs every fuzz run starts from: the reproducers of issue 17 and a few well-formed
inputs per target. Small ones are stored in ``corpus/<target>/`` (``python -m
tests.fuzz.seeds`` writes them again); large ones (a zip bomb, 100,000 nested brackets)
are made at run time by ``generated``."""

from __future__ import annotations

import io
import struct
import sys
import zipfile
import zlib
from pathlib import Path

from tests.fuzz.common import record
from tests.fuzz.targets import CORPUS, TARGETS

REPO = Path(__file__).resolve().parents[2]
STX, DLE, ETX = b"\x02", b"\x10", b"\x03"


def _telegram(ipoc: int, tech: str = "") -> bytes:
    return (
        f'<Rob Type="KUKA"><RIst X="1.5" Y="2" Z="3" A="0" B="0" C="0"/>'
        f'<Delay D="0"/><Tech C11="0"{tech}/><IPOC>{ipoc}</IPOC></Rob>'
    ).encode()


ENCODING_X = b'<?xml version="1.0" encoding="x"?><Rob><IPOC>1</IPOC></Rob>'
SUPERSCRIPT = "<Rob><IPOC>²</IPOC></Rob>".encode()
DOCTYPE_RSI = b'<!DOCTYPE Rob [<!ENTITY a "aaaaaaaa">]><Rob><IPOC>1</IPOC><X>&a;</X></Rob>'


def _bcc(wire: bytes) -> bytes:
    value = 0
    for byte in wire:
        value ^= byte
    return bytes([value])


def _block(payload: bytes) -> bytes:
    wire = payload.replace(DLE, DLE + DLE) + DLE + ETX
    return wire + _bcc(wire)


def _gvsp_leader(block: int, width: int, height: int, pixel_format: int = 0x01100007) -> bytes:
    header = struct.pack(">HHI", 0, block, 1 << 24)
    return header + struct.pack(">HHIIIIIIIHH", 0, 1, 0, 0, pixel_format, width, height, 0, 0, 0, 0)


GENICAM = b"""<?xml version="1.0"?>
<RegisterDescription xmlns="http://www.genicam.org/GenApi/Version_1_0">
<Integer Name="Width"><pValue>WidthReg</pValue></Integer>
<IntReg Name="WidthReg"><Address>0x10000</Address><Length>4</Length>
<AccessMode>RW</AccessMode><Endianess>BigEndian</Endianess></IntReg>
<Command Name="AcquisitionStart"><pValue>StartReg</pValue><CommandValue>1</CommandValue></Command>
<IntReg Name="StartReg"><Address>0x10004</Address><Length>4</Length></IntReg>
<Enumeration Name="PixelFormat"><EnumEntry Name="Mono8"><Value>0x01080001</Value></EnumEntry>
<pValue>WidthReg</pValue></Enumeration>
</RegisterDescription>
"""
ANCHOR_BOMB = "\n".join(
    [
        'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]',
        *(
            f"{name}: &{name} [{','.join([f'*{prev}'] * 9)}]"
            for prev, name in zip("abcde", "bcdef", strict=True)
        ),
    ]
).encode()


def _zip(members: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return out.getvalue()


def stored() -> dict[str, dict[str, bytes]]:
    """Per target: file name → content (``issue17-…`` are the issue's reproducers)."""
    valid_cell = (REPO / "etc" / "cell-example.yaml").read_bytes()
    return {
        "rsi_telegram": {
            "issue17-encoding-x": ENCODING_X,
            "issue17-superscript-two": SUPERSCRIPT,
            "issue17-doctype": DOCTYPE_RSI,
            "valid": _telegram(4711),
        },
        "rsi_framer": {
            "junk-and-telegrams": b"\0\0\n\n" + _telegram(1) + b"xx" + _telegram(2) + b"<Rob",
        },
        "rsi_endpoint": {
            "issue17-second-sender": b"\x01"
            + bytes(range(40, 52))
            + b"\0\0\0"
            + record(0, b"ok")
            + record(0x80, b"!" + ENCODING_X)
            + record(0x80, b"!" + SUPERSCRIPT)
            + record(0x80, b"\x01\x01")  # a job request from the other port
            + record(2, struct.pack("<6d", 50, 0, 0, 0, 0, 0))
            + b"".join(record(0, b"ok") + record(1, b"\x04") for _ in range(20)),
            # 30 telegrams at one instant, a far target: each was given the whole rate
            "found-rate-per-telegram": b"\x01"
            + bytes(range(40, 52))
            + b"\0\0\0"
            + record(0, b"ok")
            + record(1, b"\x04")
            + record(0x80, bytes([0x40] * 64))
            + b"".join(record(0, b"ok") for _ in range(30)),
            "issue17-nan-target": b"\x00"
            + bytes(range(40, 52))
            + b"\0\0\0"
            + record(0, b"ok")
            + record(2, struct.pack("<6d", float("nan"), float("inf"), 1, 1, 1, 1))
            + b"".join(record(0, b"ok") + record(1, b"\x04") for _ in range(10)),
        },
        "serial3964_engine": {
            "issue17-2000-byte-block": b"\x00"
            + record(0, STX)
            + record(0, _block(DLE * 1000 + b"x" * 1000))
            + record(3, b"\x01"),
            "valid-exchange": b"\x00"
            + record(2, b"CORR 1 2 3 4 5 6")
            + record(0, DLE)
            + record(0, DLE)
            + record(0, STX)
            + record(0, _block(b"MOVE 0 0 0 0 0 0")),
        },
        "serial3964_telegram": {
            "corr": b"CORR 1.5 -2 3 0 0 0",
            "hello": b"HELLO 1",
            "fail": b"FAIL BADMSG what went wrong",
            "nan": b"MOVE nan 0 0 0 0 1e999",
        },
        "optoncdt_ild1402": {
            "issue17-ild1-in-garbage": b"\x10\x20\x00" + b"\x81\x02ILD1\x85\x11\x00\x90" * 4,
            "reply": b"\x10\x20\x00" + b"ILD1\xa0\x49\x00\x00data  \r\n\x81\x02",
        },
        "optoncdt_ild1320": {
            "garbage": b"\x10\x20\x00" + bytes(range(256)),
            "prompt": b"\x10\x20\x00" + b"GETINFO\r\nName: ILD1320\r\n->",
        },
        "gocator_control": {
            "issue17-size-5": b"\x25\x45" + struct.pack("<IHi", 5, 0x4525, 1),
            "valid": b"\x25\x45" + struct.pack("<IHi", 10, 0x4525, 1),
        },
        "gocator_data": {
            "issue17-size-8MiB": b"\x07\x00\x00\x00" + struct.pack("<IH", 8 * 1024 * 1024, 1),
            "short-profile": b"\x07\x00\x00\x00" + struct.pack("<IHHIII", 26, 6, 38, 1, 5, 1000),
        },
        "gvcp": {
            "access-denied": struct.pack(">HHHH", 0x8006, 0x0083, 0, 1),
            "readreg-ack": struct.pack(">HHHHI", 0, 0x0081, 4, 1, 0x1234),
            "command": struct.pack(">BBHHHI", 0x42, 1, 0x0080, 4, 7, 0x0D04),
        },
        "gvsp_assembly": {
            "issue17-65536x65536-leader": record(0, _gvsp_leader(1, 65536, 65536)),
            "frames": record(2, b"\x01\x01\x08\x08" + b"\x07" * 40) + record(1, b"\x30"),
            "wrap": record(2, b"\x00\xff\xff\x04\x04" + b"\x07" * 30)
            + record(2, b"\x01\x00\x01\x04\x04" + b"\x07" * 30),
        },
        "genicam": {
            "valid": b"X" + GENICAM,
            "issue17-reg": b"X<Reg",
            "issue17-doctype": b'X<!DOCTYPE a [<!ENTITY e "x">]><a Name="e">&e;</a>',
            "issue17-address-zz": b"X" + GENICAM.replace(b"0x10000", b"zz"),
            "issue17-not-a-zip": b"Znot a zip at all",
            "issue17-empty-zip": b"Z" + _zip({}),
            "zip": b"Z" + _zip({"camera.xml": GENICAM}),
        },
        "config": {
            "valid": valid_cell,
            "issue17-self-alias": b"cell: &a [*a]\n",
            "issue17-nested": b"[" * 3000,
            "issue17-anchor-bomb": ANCHOR_BOMB,
            "issue17-top-level-list": b"- cell\n- robot\n",
            "issue17-not-utf8": b"cell: {name: \xff\xfe}\n",
            "issue17-section-shape": b"cell: [1, 2]\nrobot: 3\n",
        },
        "trace_csv": {
            "valid": (REPO / "vsd" / "examples" / "example-trace.csv").read_bytes()[:4000],
            "not-utf8": b"# vsd trace 1\n\xff\xfe",
        },
        "model_store": {
            "not-a-model": b'{"model": [], "sha256": 1}',
        },
        "operator_line": {
            "status": b'{"v": 1, "cmd": "status"}',
            "accept": b'{"v": 1, "cmd": "accept", "version": 3}',
            "not-json": b"\xff{",
        },
    }


def generated(target: str) -> dict[str, bytes]:
    """Reproducers too large to store, made when a run starts."""
    if target == "model_store":
        return {"issue17-100000-nested": b"[" * 100_000}
    if target == "operator_line":
        return {"issue17-30000-deep": b"[" * 30_000 + b"]" * 30_000}
    if target == "serial3964_engine":  # DLE DLE without end (the 2 MB, smaller)
        return {"issue17-dle-flood": b"\x00" + record(0, STX) + record(0, DLE * 65536)}
    if target == "genicam":
        return {"issue17-zip-bomb": b"Z" + zip_bomb(160 * 1024 * 1024)}  # past XML_BUDGET
    return {}


def zip_bomb(inflated: int) -> bytes:
    """A zip whose one member inflates to ``inflated`` zero bytes (about 1/1000 its size)."""
    compressor = zlib.compressobj(1, zlib.DEFLATED, -15, 9, zlib.Z_RLE)  # fast on zeros
    zeros = bytes(1024 * 1024)
    body = b"".join(compressor.compress(zeros) for _ in range(inflated // len(zeros)))
    body += compressor.flush()
    crc = 0
    for _ in range(inflated // len(zeros)):
        crc = zlib.crc32(zeros, crc)
    name = b"camera.xml"
    local = struct.pack(
        "<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0, crc, len(body), inflated, len(name), 0
    )
    central = struct.pack(
        "<IHHHHHHIIIHHHHHII",
        0x02014B50,
        20,
        20,
        0,
        8,
        0,
        0,
        crc,
        len(body),
        inflated,
        len(name),
        0,
        0,
        0,
        0,
        0,
        0,
    )
    end = struct.pack(
        "<IHHHHIIH",
        0x06054B50,
        0,
        0,
        1,
        1,
        len(central) + len(name),
        len(local) + len(name) + len(body),
        0,
    )
    return local + name + body + central + name + end


def write(directory: Path = CORPUS) -> None:
    for target, files in stored().items():
        assert target in TARGETS, target
        folder = directory / target
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            (folder / name).write_bytes(data)


if __name__ == "__main__":
    write(Path(sys.argv[1]) if len(sys.argv) > 1 else CORPUS)
