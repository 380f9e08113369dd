"""Gocator protocol, sans-IO (docs/protocols/gocator.md): control commands and replies,
and the data channel's message stream (stamps, uniform and point-cloud profiles,
measurements) cut into messages and decoded. Little-endian throughout.

``DataParser.feed(bytes)`` returns decoded messages; a message that cannot be one (a size
smaller than its header or larger than the limit) raises ``GocatorProtocolError`` (the
peer's fault): the stream cannot be resynchronised and the channel must be reconnected.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

CONTROL_PORT, UPGRADE_PORT, HEALTH_PORT, DATA_PORT = 3190, 3192, 3194, 3196
COMMANDS = {
    "start": 0x100D,
    "stop": 0x1001,
    "trigger": 0x4510,
    "get_states": 0x4525,
    "protocol_version": 0x4511,
    "ping": 0x100E,
    "get_timestamp": 0x100A,
    "get_encoder": 0x101C,
    "reset": 0x4300,
}
STATUS = {
    1: "ok",
    0: "failed",
    -1000: "invalid state",
    -999: "not found",
    -998: "invalid command",
    -997: "invalid parameter",
    -996: "not supported",
}
STAMP, POINT_CLOUD, UNIFORM_PROFILE, INTENSITY, MEASUREMENT = 1, 5, 6, 7, 10
NULL16 = -32768
MAX_MESSAGE = 8 * 1024 * 1024  # bytes; 1280 points × a few rows is far below
STAMP_FIELDS = struct.Struct("<QQqqQI")  # frame index, timestamp µs, encoder, at Z, status, serial
PROFILE_HEADER = struct.Struct("<HIIIIiiBI")  # from @6: attrSize, count, width, scales, offsets…
ATTRIBUTE_SIZE = 40  # older firmware; newer sends 48: the field tells


class GocatorProtocolError(ValueError):
    """The sensor sent something that is not a Gocator message."""


# control channel -------------------------------------------------------------------------
def command(name: str, payload: bytes = b"") -> bytes:
    code = COMMANDS[name]
    return struct.pack("<IH", 6 + len(payload), code) + payload


def ping(timeout_us: int) -> bytes:
    return command("ping", struct.pack("<Q", timeout_us))


def reply(code: int, status: int = 1, data: bytes = b"") -> bytes:
    return struct.pack("<IHi", 10 + len(data), code, status) + data


@dataclass(frozen=True)
class Reply:
    code: int
    status: int
    data: bytes

    @property
    def ok(self) -> bool:
        return self.status == 1

    @property
    def reason(self) -> str:
        return STATUS.get(self.status, f"status {self.status}")


class FrameParser:
    """Length-prefixed frames (u32 length counting itself) of either channel."""

    def __init__(self, minimum: int, limit: int = MAX_MESSAGE):
        self._buffer = bytearray()
        self.minimum, self.limit = minimum, limit

    def feed(self, data: bytes) -> list[bytes]:
        self._buffer += data
        frames = []
        while len(self._buffer) >= 4:
            (size,) = struct.unpack_from("<I", self._buffer)
            if size < self.minimum or size > self.limit:
                self._buffer.clear()
                raise GocatorProtocolError(f"message size {size} out of range")
            if len(self._buffer) < size:
                break
            frames.append(bytes(self._buffer[:size]))
            del self._buffer[:size]
        return frames


def parse_reply(frame: bytes) -> Reply:
    if len(frame) < 10:
        raise GocatorProtocolError(f"reply of {len(frame)} bytes is too short")
    _, code, status = struct.unpack_from("<IHi", frame)
    return Reply(code, status, frame[10:])


class ControlParser(FrameParser):
    def __init__(self):
        super().__init__(minimum=10, limit=64 * 1024)

    def replies(self, data: bytes) -> list[Reply]:
        return [parse_reply(f) for f in self.feed(data)]


# data channel -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stamp:
    frame: int
    timestamp_us: int
    encoder: int
    status: int
    last_in_group: bool


@dataclass(frozen=True)
class Profile:
    """Points in mm (NaN where the sensor saw nothing), one row of a profile message."""

    x: np.ndarray
    z: np.ndarray
    uniform: bool
    exposure_ns: int
    last_in_group: bool


@dataclass(frozen=True)
class Other:
    kind: int
    last_in_group: bool


def parse_message(frame: bytes):
    if len(frame) < 6:
        raise GocatorProtocolError(f"message of {len(frame)} bytes is too short")
    (control,) = struct.unpack_from("<H", frame, 4)
    kind, last = control & 0x7FFF, bool(control & 0x8000)
    if kind == STAMP:
        if len(frame) < 14:
            raise GocatorProtocolError("stamp message too short")
        count, size = struct.unpack_from("<IH", frame, 6)
        if count < 1 or size < STAMP_FIELDS.size or len(frame) < 14 + count * size:
            raise GocatorProtocolError(f"stamp message of {len(frame)} bytes for {count} stamps")
        frame_index, timestamp, encoder, _, status, _ = STAMP_FIELDS.unpack_from(frame, 14)
        return Stamp(frame_index, timestamp, encoder, status, last)
    if kind in (UNIFORM_PROFILE, POINT_CLOUD):
        return _profile(frame, kind, last)
    return Other(kind, last)


def _profile(frame: bytes, kind: int, last: bool) -> Profile:
    if len(frame) < 6 + PROFILE_HEADER.size:
        raise GocatorProtocolError("profile message too short")
    attr, count, width, xs, zs, xo, zo, _, exposure = PROFILE_HEADER.unpack_from(frame, 6)
    start = 8 + attr
    per_point = 2 if kind == UNIFORM_PROFILE else 4
    if attr < PROFILE_HEADER.size - 2 or count < 1 or width > 1 << 16:
        raise GocatorProtocolError(f"profile header: attributes {attr}, {count}×{width}")
    if len(frame) < start + count * width * per_point:
        raise GocatorProtocolError(f"profile of {count}×{width} does not fit {len(frame)} bytes")
    values = np.frombuffer(frame, "<i2", count=width * (per_point // 2), offset=start)
    if kind == UNIFORM_PROFILE:
        raw_z = values.astype(float)
        x = xo / 1000 + np.arange(width) * xs / 1e6
    else:
        raw_x, raw_z = values[0::2].astype(float), values[1::2].astype(float)
        x = np.where(raw_x == NULL16, np.nan, xo / 1000 + raw_x * xs / 1e6)
    z = np.where(raw_z == NULL16, np.nan, zo / 1000 + raw_z * zs / 1e6)
    return Profile(x, z, kind == UNIFORM_PROFILE, exposure, last)


class DataParser(FrameParser):
    def __init__(self):
        super().__init__(minimum=6)

    def messages(self, data: bytes) -> list:
        return [parse_message(f) for f in self.feed(data)]


# building (the simulator) --------------------------------------------------------------------
def stamp_message(frame: int, timestamp_us: int, last: bool = False) -> bytes:
    body = STAMP_FIELDS.pack(frame, timestamp_us, 0, 0, 0, 12345).ljust(56, b"\0")
    control = STAMP | (0x8000 if last else 0)
    return struct.pack("<IHIHB", 14 + len(body), control, 1, 56, 0) + b"\0" + body


def profile_message(
    x_start: float,
    x_step: float,
    z: np.ndarray,
    *,
    z_scale_mm=0.002,
    uniform: bool = True,
    x=None,
    last: bool = True,
    exposure_ns: int = 100_000,
    attribute_size: int = ATTRIBUTE_SIZE,
) -> bytes:
    """One profile row: uniform (z on an x grid) or point cloud (x, z pairs); NaN → null.
    The z offset is the profile's middle, so that int16 steps of ``z_scale_mm`` reach
    ±65 mm around it (at 2 µm); point-cloud x uses the same step from ``x_start``."""
    z = np.asarray(z, float)
    finite = z[np.isfinite(z)]
    z_offset = float(np.round(np.median(finite))) if len(finite) else 0.0
    z_raw = _int16((z - z_offset) / z_scale_mm)
    x_scale_nm = round(x_step * 1e6) if uniform else round(z_scale_mm * 1e6)
    header = PROFILE_HEADER.pack(
        attribute_size,
        1,
        len(z),
        x_scale_nm,
        round(z_scale_mm * 1e6),
        round(x_start * 1000),
        round(z_offset * 1000),
        0,
        exposure_ns,
    )
    header = header.ljust(attribute_size + 2, b"\0")  # attributes from @6 to @8+attrSize
    if uniform:
        data = z_raw.tobytes()
    else:
        x_raw = _int16((np.asarray(x, float) - x_start) / z_scale_mm)
        data = np.column_stack([x_raw, z_raw]).astype("<i2").tobytes()
    kind = (UNIFORM_PROFILE if uniform else POINT_CLOUD) | (0x8000 if last else 0)
    body = header + data
    return struct.pack("<IH", 6 + len(body), kind) + body


def _int16(values: np.ndarray) -> np.ndarray:
    """Protocol integers: rounded; NaN and anything beyond int16 become the null value (a
    point out of range is no point, never a clipped wrong one)."""
    raw = np.round(np.where(np.isfinite(values), values, np.inf))
    fits = np.abs(raw) <= 32767
    return np.where(fits, np.where(fits, raw, 0), NULL16).astype("<i2")
