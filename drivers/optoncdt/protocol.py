"""optoNCDT serial protocol, sans-IO: measured values out of a byte stream, commands in.

Two families (facts from the vendors' manuals):

- ILD1402 (and ILD1401 mode): 2 bytes per 14-bit value, H = 1 D13..D7, L = 0 D6..D0;
  binary command packets "+++\\r" "ILD1" word…; replies "ILD1" 0xA0… data "  \\r\\n".
- ILD1320/ILD1420 (and ILD1750): 3 bytes per value (L 00xxxxxx, M 01xxxxxx, H 1x xxxxxx);
  ASCII commands, replies end with the prompt "->".

The decoders resynchronise on the flag bits: a byte that does not fit where it arrives is
dropped and counted as a framing error, so a valid value after any garbage is decoded.

ILD1402 replies are told from values byte by byte (``REPLY_HEADER``, a table): a reply
starts at a value boundary with "ILD1", 0xA0, a known command's code, a small word count,
and carries only bytes with bit 7 clear up to its terminator. The first byte that does not
fit ends the candidate, and its bytes are read again as values: an "ILD1" inside garbage
delays values by at most the one byte that disproves it, never until a buffer is full.

ILD1320 replies are expected only after a command was sent (``expect_reply``); a value that
arrives meanwhile is still decoded (its H byte cannot be ASCII; its L and M bytes are taken
back out of the reply text).

Errors: feeding bytes to a decoder never raises (garbage is counted in
``framing_errors``); ``ProtocolError`` (a ValueError) is only raised for local misuse, such
as building a command that does not exist or encoding a value out of range. Buffers are
bounded (``MAX_REPLY``, ``MAX_TEXT_REPLY``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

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
MAX_REPLY = 512  # bytes of a reply, header to terminator: GET_INFO's text is far shorter
MAX_BUFFER = MAX_REPLY  # the old name
BLOCK = 32  # bytes from which decoding with array operations is the quicker
_CODES = frozenset(code & 0xFF for code in COMMANDS_1402.values())
# what each byte of a reply's first 8 can be: "ILD1", the command word with bit 31 set
# (0xA0 = 0x20 | 0x80 for every code), the code, then the word count (2 + data words)
REPLY_HEADER = (
    frozenset({0x49}),
    frozenset({0x4C}),
    frozenset({0x44}),
    frozenset({0x31}),
    frozenset({0xA0}),
    _CODES,
    frozenset({0x00}),
    frozenset(range(2, 18)),
)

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
MAX_TEXT_REPLY = 4096  # bytes of an ASCII reply (GETINFO lists every setting)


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


def ild1402_distances(values, measuring_range: float, mid: bool = False) -> tuple:
    """``ild1402_distance`` of many values at once: distances (NaN for error codes) and
    each error's reason → the indices of the values it made missing."""
    raw = np.asarray(values, np.int64)
    bad = raw >= 16370
    offset = 0.51 if mid else 0.01
    distances = np.where(bad, np.nan, (raw * 1.02 / 16368 - offset) * measuring_range)
    return distances, _reasons(raw, bad, ILD1402_ERRORS)


def _reasons(raw: np.ndarray, bad: np.ndarray, table: dict) -> dict[str, np.ndarray]:
    """Each error code's reason → the indices of the values that carry it."""
    if not bad.any():
        return {}
    reasons: dict[str, np.ndarray] = {}
    for code in np.unique(raw[bad]).tolist():
        why = table.get(code, f"error code {code}")
        at = np.flatnonzero(raw == code)
        reasons[why] = np.union1d(reasons[why], at) if why in reasons else at
    return reasons


def ild1402_value(distance: float, measuring_range: float) -> int:
    """The digital value of a distance from the start of the range (inverse of the above)."""
    return round((distance / measuring_range + 0.01) * 16368 / 1.02)


class Ild1402Decoder:
    """Bytes in; decoded 14-bit values and command replies out."""

    def __init__(self):
        self._high: int | None = None  # an H byte waiting for its L byte
        self._reply = bytearray()  # a reply candidate: what matched REPLY_HEADER so far …
        self.framing_errors = 0

    def feed(self, data: bytes) -> tuple[list[int], list[bytes]]:
        values: list[int] = []
        replies: list[bytes] = []
        if not self._reply and len(data) >= BLOCK and 0x49 not in data:
            self._decode_block(data, values)  # no reply can start here: values only
            return values, replies
        sources = [iter(data)]  # bytes of a disproved reply are read again first
        while sources:
            for byte in sources[-1]:
                if self._reply or (byte == 0x49 and self._high is None):
                    again = self._reply_byte(byte, replies)
                    if again is not None:
                        self._value_byte(again[0], values)
                        sources.append(iter(again[1:]))
                        break
                else:
                    self._value_byte(byte, values)
            else:
                sources.pop()
        return values, replies

    def _reply_byte(self, byte: int, replies: list[bytes]) -> bytes | None:
        """One more byte of a reply candidate; the candidate's bytes when it is none."""
        reply = self._reply
        reply.append(byte)
        if len(reply) <= len(REPLY_HEADER):
            if byte in REPLY_HEADER[len(reply) - 1]:
                return None
        elif not byte & 0x80 and len(reply) <= MAX_REPLY:
            if reply.endswith(REPLY_END):
                replies.append(bytes(reply))
                reply.clear()
            return None
        again = bytes(reply)
        reply.clear()
        return again

    def _decode_block(self, data: bytes, values: list[int]) -> None:
        """What ``_value_byte`` does for each byte, with array operations: a value is an
        H byte followed by an L byte; every other byte is a framing error, but for a last
        H byte, which waits for its L byte."""
        block = np.frombuffer(data, np.uint8)
        if self._high is not None:
            block = np.concatenate([np.array([0x80 | self._high], np.uint8), block])
        high = block >= 0x80
        at = np.flatnonzero(high[:-1] & ~high[1:])
        pairs = ((block[at].astype(np.int64) & 0x7F) << 7) | block[at + 1]
        waiting = bool(high[-1])
        self._high = int(block[-1]) & 0x7F if waiting else None
        self.framing_errors += len(block) - 2 * len(at) - waiting
        values.extend(pairs.tolist())

    def _value_byte(self, byte: int, values: list[int]) -> None:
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


def ild1320_distances(values, measuring_range: float) -> tuple:
    """``ild1320_distance`` of many values at once (see ``ild1402_distances``)."""
    raw = np.asarray(values, np.int64)
    bad = raw > 65520  # every error code is above the range
    distances = np.where(bad, np.nan, (raw * 102 / 65520 - 1) * measuring_range / 100)
    return distances, _reasons(raw, bad, ILD1320_ERRORS)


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
            if self.awaiting and byte & 0x80:
                self._value_in_reply(byte, values)
                continue
            if self.awaiting:
                self._reply.append(byte)
                if self._reply.endswith(PROMPT):
                    replies.append(bytes(self._reply))
                    self._reply.clear()
                    self.awaiting -= 1
                elif len(self._reply) > MAX_TEXT_REPLY:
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
                    values.append(self._low | self._mid << 6 | self._high_bits(byte))
                self._low = self._mid = None
        return values, replies

    def _value_in_reply(self, high: int, values: list[int]) -> None:
        """An H byte while a reply is expected: a value streamed amid the reply, whose L and
        M bytes are the reply's last two (ASCII has no byte with bit 7 set)."""
        reply = self._reply
        if len(reply) >= 2 and reply[-2] >> 6 == 0 and reply[-1] >> 6 == 1:
            values.append(reply[-2] | (reply[-1] & 0x3F) << 6 | self._high_bits(high))
            del reply[-2:]
        else:
            self.framing_errors += 1

    @staticmethod
    def _high_bits(byte: int) -> int:
        return (byte & 0x0F) << 12 | ((byte >> 4) & 0x03) << 16


def ild1320_command(text: str) -> bytes:
    if not text or any(c in text for c in "\r\n") or not text.isascii():
        raise ProtocolError(f"not a command line: {text!r}")
    return text.encode("ascii") + b"\r\n"
