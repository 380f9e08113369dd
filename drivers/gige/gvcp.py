"""GVCP (UDP 3956) packets, sans-IO: commands and acknowledgements, both directions (the
driver builds commands and reads acks; the camera simulator the other way round).
Big-endian. Malformed packets raise ``GvcpFormatError`` (every decoder here raises only
that, on any bytes); an ack with an error status is turned into ``GvcpStatusError`` by
``check``. Both are ``drivers.sensor.DriverError``s (the peer's fault: the driver reconnects
with back-off and its health names the reason); a ``ValueError`` means we misused an
encoder."""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

from drivers.sensor import DriverError

PORT = 3956
KEY = 0x42
ACK_REQUIRED, BROADCAST_ACK = 0x01, 0x10

DISCOVERY, READREG, WRITEREG, READMEM, WRITEMEM, PACKETRESEND = (
    0x0002,
    0x0080,
    0x0082,
    0x0084,
    0x0086,
    0x0040,
)
PENDING_ACK = 0x0089

STATUS = {
    0x0000: "success",
    0x8001: "not implemented",
    0x8002: "invalid parameter",
    0x8003: "invalid address",
    0x8004: "write protect",
    0x8005: "bad alignment",
    0x8006: "access denied",
    0x8007: "busy",
    0x8FFF: "generic error",
}
ACCESS_DENIED = 0x8006

# bootstrap registers
VERSION, DEVICE_MODE, MAC_HIGH, MAC_LOW = 0x0000, 0x0004, 0x0008, 0x000C
CURRENT_IP = 0x0024
MANUFACTURER, MODEL, DEVICE_VERSION, SERIAL, USER_NAME = 0x0048, 0x0068, 0x0088, 0x00D8, 0x00E8
FIRST_URL, SECOND_URL = 0x0200, 0x0400
STREAM_CHANNELS = 0x0904
GVCP_CAPABILITY, HEARTBEAT_TIMEOUT = 0x0934, 0x0938
TICK_HIGH, TICK_LOW = 0x093C, 0x0940
# timestamp control (write LATCH: the counter into the latched value, RESET: the counter to
# 0) and the latched value, high and low word (GigE Vision bootstrap, optional)
TIMESTAMP_CONTROL, TIMESTAMP_HIGH, TIMESTAMP_LOW = 0x0944, 0x0948, 0x094C
TIMESTAMP_RESET, TIMESTAMP_LATCH = 0x1, 0x2
CCP = 0x0A00
SCP0, SCPS0, SCPD0, SCDA0, SCSP0 = 0x0D00, 0x0D04, 0x0D08, 0x0D18, 0x0D1C
CAPABILITY_RESEND, CAPABILITY_WRITEMEM = 0x4, 0x2
MAX_MEMORY_READ = 512


class GvcpFormatError(DriverError, ValueError):
    """A datagram that is not a GVCP packet."""


class GvcpStatusError(DriverError):
    """The camera refused a command (access denied, invalid address …)."""

    def __init__(self, status: int, command: str):
        self.status = status
        super().__init__(f"{command}: {STATUS.get(status, f'status {status:#06x}')}")


@dataclass(frozen=True)
class Command:
    flags: int
    command: int
    req_id: int
    payload: bytes


@dataclass(frozen=True)
class Ack:
    status: int
    answer: int
    ack_id: int
    payload: bytes

    def check(self, what: str) -> Ack:
        if self.status != 0:
            raise GvcpStatusError(self.status, what)
        return self


def encode_command(
    command: int, req_id: int, payload: bytes = b"", flags: int = ACK_REQUIRED
) -> bytes:
    if not 1 <= req_id <= 0xFFFF:
        raise ValueError(f"request ids are 1…65535, not {req_id}")
    return struct.pack(">BBHHH", KEY, flags, command, len(payload), req_id) + payload


def decode_command(data: bytes) -> Command:
    if len(data) < 8:
        raise GvcpFormatError(f"{len(data)} bytes: shorter than a GVCP header")
    key, flags, command, length, req_id = struct.unpack_from(">BBHHH", data)
    if key != KEY:
        raise GvcpFormatError(f"key {key:#04x}, expected 0x42")
    if len(data) < 8 + length:
        raise GvcpFormatError(f"payload of {length} bytes announced, {len(data) - 8} present")
    return Command(flags, command, req_id, data[8 : 8 + length])


def encode_ack(status: int, answer: int, ack_id: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HHHH", status, answer, len(payload), ack_id) + payload


def decode_ack(data: bytes) -> Ack:
    if len(data) < 8:
        raise GvcpFormatError(f"{len(data)} bytes: shorter than a GVCP ack")
    status, answer, length, ack_id = struct.unpack_from(">HHHH", data)
    if len(data) < 8 + length:
        raise GvcpFormatError(f"ack payload of {length} bytes announced, {len(data) - 8} present")
    return Ack(status, answer, ack_id, data[8 : 8 + length])


# payloads -----------------------------------------------------------------------------------
def readreg(addresses: Iterable[int]) -> bytes:
    return b"".join(struct.pack(">I", a) for a in addresses)


def writereg(pairs: Iterable[tuple[int, int]]) -> bytes:
    return b"".join(struct.pack(">II", a, v) for a, v in pairs)


def readmem(address: int, count: int) -> bytes:
    if count % 4 or not 0 < count <= MAX_MEMORY_READ:
        raise ValueError(f"READMEM counts are multiples of 4 up to {MAX_MEMORY_READ}")
    return struct.pack(">IHH", address, 0, count)


def writemem(address: int, data: bytes) -> bytes:
    if len(data) % 4:
        raise ValueError("WRITEMEM data is a multiple of 4 bytes")
    return struct.pack(">I", address) + data


def packetresend(channel: int, block_id: int, first: int, last: int) -> bytes:
    return struct.pack(">HHII", channel, block_id & 0xFFFF, first, last)


def memory(payload: bytes, address: int, count: int) -> bytes:
    """The data of a READMEM ack, checked to be the ``count`` bytes asked for at
    ``address``."""
    if len(payload) != 4 + count:
        raise GvcpFormatError(f"READMEM {address:#x}: {len(payload) - 4} bytes, asked {count}")
    (echo,) = struct.unpack_from(">I", payload)
    if echo != address:
        raise GvcpFormatError(f"READMEM {address:#x}: the ack is for {echo:#x}")
    return payload[4:]


def words(payload: bytes) -> list[int]:
    if len(payload) % 4:
        raise GvcpFormatError("register payload is not a whole number of words")
    return list(struct.unpack(f">{len(payload) // 4}I", payload))


def ticks(payload: bytes, length: int = 8, big_endian: bool = True) -> int:
    """A timestamp counter read back (the latched value): ``length`` bytes (4 or 8) of a
    READREG ack's words or a READMEM's data, in the register's byte order."""
    if length not in (4, 8) or len(payload) != length:
        raise GvcpFormatError(f"a timestamp of {len(payload)} bytes, expected {length}")
    return int.from_bytes(payload, "big" if big_endian else "little")
