"""optoNCDT serial protocol, sans-IO: measured values out of a byte stream, commands in.

Two families (docs/protocols/optoncdt.md):

- ILD1402 (and ILD1401 mode): 2 bytes per 14-bit value, H = 1 D13..D7, L = 0 D6..D0;
  binary command packets "+++\\r" "ILD1" word…; replies "ILD1" 0xA0… data "  \\r\\n".
- ILD1320/ILD1420 (and ILD1750): 3 bytes per value (L 00xxxxxx, M 01xxxxxx, H 1x xxxxxx);
  ASCII commands, replies end with the prompt "->".

The decoders resynchronise on the flag bits: a byte that does not fit where it arrives is
dropped and counted as a framing error. Command replies are cut out of the stream before
the values are decoded. Buffers are bounded.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

# ILD1402 ---------------------------------------------------------------------------------
ILD1402_ERRORS = {
    16370: "no object",
    16372: "too close",
    16374: "too far",
    16376: "cannot evaluate",
    16380: "target moving towards sensor",
    16382: "target moving away",
}
COMMANDS_1402 = {
    "GET_INFO": 0x2049,
    "DAT_OUT_ON": 0x2077,
    "DAT_OUT_OFF": 0x2076,
    "SET_OUTPUT_CHANNEL": 0x2090,
    "SET_SCANRATE": 0x2085,
    "SET_BAUDRATE": 0x2080,
    "LASER_ON": 0x2087,
    "LASER_OFF": 0x2086,
}
SCANRATES_1402 = {1500: 0, 1000: 1, 750: 2, 375: 3, 50: 4}
HEADER_1402 = struct.pack(">II", 0x2B2B2B0D, 0x494C4431)
REPLY_START, REPLY_END = b"ILD1", b"  \r\n"
MAX_BUFFER = 4096

# ILD1320 / ILD1420 ----------------------------------------------------------------------------
ILD1320_ERRORS = {
    262075: "data too big for baud rate",
    262076: "no peak",
    262077: "peak before range",
    262078: "peak after range",
    262080: "cannot calculate",
    262081: "peak too large",
    262082: "laser off",
}
PROMPT = b"->"


class ProtocolError(ValueError):
    """We were asked to build a command that does not exist (local misuse)."""


@dataclass(frozen=True)
class Reading:
    """One decoded value: the distance in mm (NaN for an error code) and the reason."""

    raw: int
    distance: float
    error: str | None = None


def ild1402_command(name: str, *data: int) -> bytes:
    """A command packet: the header, (code << 16) | (data words + 2), the data words."""
    if name not in COMMANDS_1402:
        raise ProtocolError(f"unknown ILD1402 command {name!r}")
    word = (COMMANDS_1402[name] << 16) | (len(data) + 2)
    return HEADER_1402 + struct.pack(f">I{len(data)}I", word, *data)


def ild1402_reply(name: str, data: bytes = b"") -> bytes:
    """What the sensor answers (the simulator and the tests use it)."""
    word = ((COMMANDS_1402[name] << 16) | 2) | 0x80000000
    return REPLY_START + struct.pack(">I", word) + data + REPLY_END


def ild1402_encode(value: int) -> bytes:
    if not 0 <= value < 1 << 14:
        raise ProtocolError(f"ILD1402 values have 14 bits, got {value}")
    return bytes([0x80 | (value >> 7), value & 0x7F])


def ild1402_distance(value: int, measuring_range: float, mid: bool = False) -> Reading:
    if value in ILD1402_ERRORS or value >= 16370:
        return Reading(value, math.nan, ILD1402_ERRORS.get(value, f"error code {value}"))
    offset = 0.51 if mid else 0.01
    return Reading(value, (value * 1.02 / 16368 - offset) * measuring_range)


def ild1402_value(distance: float, measuring_range: float) -> int:
    """The digital value of a distance from the start of the range (inverse of the above)."""
    return round((distance / measuring_range + 0.01) * 16368 / 1.02)


class Ild1402Decoder:
    """Bytes in; decoded 14-bit values and command replies out."""

    def __init__(self):
        self._buffer = bytearray()
        self._high: int | None = None
        self.framing_errors = 0

    def feed(self, data: bytes) -> tuple[list[int], list[bytes]]:
        self._buffer += data
        values: list[int] = []
        replies: list[bytes] = []
        while True:
            start = self._buffer.find(REPLY_START)
            if start < 0:
                # keep a possible beginning of "ILD1" for the next call
                keep = next((k for k in (3, 2, 1) if self._buffer.endswith(REPLY_START[:k])), 0)
                self._decode(self._buffer[: len(self._buffer) - keep], values)
                if self._high is not None:  # the held bytes complete a value: no reply start
                    self._decode(self._buffer[len(self._buffer) - keep :], values)
                    keep = 0
                del self._buffer[: len(self._buffer) - keep]
                break
            self._decode(self._buffer[:start], values)
            end = self._buffer.find(REPLY_END, start + len(REPLY_START))
            if end < 0:
                del self._buffer[:start]
                if len(self._buffer) > MAX_BUFFER:  # a reply that never ends
                    self.framing_errors += len(self._buffer)
                    self._buffer.clear()
                break
            replies.append(bytes(self._buffer[start : end + len(REPLY_END)]))
            del self._buffer[: end + len(REPLY_END)]
        return values, replies

    def _decode(self, chunk, values: list[int]) -> None:
        for byte in chunk:
            if byte & 0x80:
                if self._high is not None:
                    self.framing_errors += 1  # an H byte not followed by an L byte
                self._high = byte & 0x7F
            elif self._high is None:
                self.framing_errors += 1  # a lone L byte
            else:
                values.append((self._high << 7) | byte)
                self._high = None


def ild1320_encode(value: int) -> bytes:
    if not 0 <= value < 1 << 18:
        raise ProtocolError(f"ILD1320 values have 18 bits, got {value}")
    return bytes(
        [
            value & 0x3F,
            0x40 | ((value >> 6) & 0x3F),
            0x80 | ((value >> 12) & 0x0F) | (((value >> 16) & 0x03) << 4),
        ]
    )


def ild1320_distance(value: int, measuring_range: float) -> Reading:
    if value in ILD1320_ERRORS or value > 65520:
        return Reading(value, math.nan, ILD1320_ERRORS.get(value, f"error code {value}"))
    return Reading(value, (value * 102 / 65520 - 1) * measuring_range / 100)


def ild1320_value(distance: float, measuring_range: float) -> int:
    return round((distance * 100 / measuring_range + 1) * 65520 / 102)


class Ild1320Decoder:
    """Bytes in; decoded 18-bit values and ASCII replies (up to and including "->") out.
    A reply starts with a printable character other than a value byte's pattern; since
    value bytes can be printable too, replies are only expected after a command was sent
    (``expect_reply``)."""

    def __init__(self):
        self._low: int | None = None
        self._mid: int | None = None
        self._reply = bytearray()
        self.awaiting = 0
        self.framing_errors = 0

    def expect_reply(self) -> None:
        self.awaiting += 1

    def feed(self, data: bytes) -> tuple[list[int], list[bytes]]:
        values: list[int] = []
        replies: list[bytes] = []
        for byte in data:
            if self.awaiting:
                self._reply.append(byte)
                if self._reply.endswith(PROMPT):
                    replies.append(bytes(self._reply))
                    self._reply.clear()
                    self.awaiting -= 1
                elif len(self._reply) > MAX_BUFFER:
                    self.framing_errors += len(self._reply)
                    self._reply.clear()
                    self.awaiting = 0
                continue
            kind = byte >> 6
            if kind == 0:
                if self._low is not None:
                    self.framing_errors += 1
                self._low, self._mid = byte & 0x3F, None
            elif kind == 1:
                if self._low is None or self._mid is not None:
                    self.framing_errors += 1
                    self._low = self._mid = None
                else:
                    self._mid = byte & 0x3F
            else:
                if self._low is None or self._mid is None:
                    self.framing_errors += 1
                else:
                    values.append(
                        self._low
                        | self._mid << 6
                        | (byte & 0x0F) << 12
                        | ((byte >> 4) & 0x03) << 16
                    )
                self._low = self._mid = None
        return values, replies


def ild1320_command(text: str) -> bytes:
    if not text or any(c in text for c in "\r\n") or not text.isascii():
        raise ProtocolError(f"not a command line: {text!r}")
    return text.encode("ascii") + b"\r\n"
