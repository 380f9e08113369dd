"""Gocator protocol, sans-IO: control commands and replies, and the data channel's message
stream (stamps, uniform and point-cloud profiles, measurements) cut into messages and
decoded. Little-endian throughout (facts from the Gocator manual's protocol chapter).

Both channels carry length-prefixed messages without a sync word, so a wrong length field
could swallow the stream. The parsers therefore only start a message where its header is
plausible (``DATA_TYPES``: the message type is one we know, and the size agrees exactly with
the counts in its own header, bounded by what a profile can be: ``MAX_POINTS`` ×
``MAX_ROWS``; a control reply has a known status and at most ``MAX_REPLY`` bytes), and a
message that does not decode is not one either. Anything else is skipped up to the next
plausible header: that is one resynchronisation, counted in ``errors`` (bytes in
``skipped``, the reason in ``last_error``). A parser holds at most one message.

Errors: ``feed``/``messages``/``replies`` never raise on any input; ``parse_message`` and
``parse_reply`` (one message each) raise ``GocatorProtocolError`` (a ValueError, the peer's
fault); building a command that does not exist raises ``KeyError`` (local misuse).
"""

from __future__ import annotations

import functools
import re
import struct
from dataclasses import dataclass, field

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
MAX_POINTS = 8192  # points of a profile row: the widest Gocator has 4,096 (resampled ×2)
MAX_ROWS = 16  # rows (profiles, buddy sensors) in one message
MAX_STAMPS = 16
MAX_MEASUREMENTS = 1024
MAX_REPLY = 64 * 1024  # bytes of a control reply (Get States and the like are far below)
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
    """Length-prefixed frames (u32 size counting itself) out of a stream that may hold
    garbage: a frame starts only where ``_size`` finds a plausible header and ``_decode``
    accepts the whole frame; other bytes are skipped (see the module docstring).
    ``_marks`` (a regex for bytes at ``_mark_at`` of every header) finds the next position
    worth judging at C speed, so that garbage costs little to skip."""

    _marks: re.Pattern | None = None
    _mark_at = 0

    def __init__(self, minimum: int = 6, limit: int = 65536):
        self._buffer = bytearray()
        self.minimum, self.limit = minimum, limit
        self.errors = self.skipped = 0
        self.last_error = ""
        self._skipping = False  # inside a run of skipped bytes (counted once)

    def feed(self, data: bytes) -> list:
        buffer = self._buffer
        buffer += data
        out = []
        at = 0
        while len(buffer) - at >= 4:
            size = self._size(buffer, at)
            if size is None:
                break  # not enough bytes to judge this position yet
            if isinstance(size, str):
                at = self._skip(at, size)
                continue
            if len(buffer) - at < size:
                break  # a plausible message, still arriving
            try:
                item = self._decode(bytes(buffer[at : at + size]))
            except GocatorProtocolError as exc:
                at = self._skip(at, str(exc))
                continue
            out.append(item)
            self._skipping = False
            at += size
        del buffer[:at]
        return out

    def _skip(self, at: int, reason: str) -> int:
        """Past a position that starts no message, to the next one worth judging; one error
        per run of skipped bytes."""
        if not self._skipping:
            self._skipping = True
            self.errors += 1
            self.last_error = reason
        following = at + 1
        if self._marks is not None:
            found = self._marks.search(self._buffer, following + self._mark_at)
            if found is not None:
                following = found.start() - self._mark_at
            else:  # keep only what could still begin a header
                following = max(following, len(self._buffer) - self._mark_at - 8)
        self.skipped += following - at
        return following

    def _size(self, buffer: bytearray, at: int) -> int | str | None:
        """The size of the message at ``at``; why it is none; None: not enough bytes."""
        (size,) = struct.unpack_from("<I", buffer, at)
        if not self.minimum <= size <= self.limit:
            return f"message size {size} out of range {self.minimum}..{self.limit}"
        return size

    def _decode(self, frame: bytes):
        return frame


def _stamp_size(buffer, at: int, size: int) -> str | int | None:
    if len(buffer) - at < 14:
        return None
    count, each = struct.unpack_from("<IH", buffer, at + 6)
    if not (1 <= count <= MAX_STAMPS and STAMP_FIELDS.size <= each <= 128):
        return f"stamp header: {count} stamps of {each} bytes"
    return 14 + count * each


def _profile_size(per_point: int):
    def size_of(buffer, at: int, size: int) -> str | int | None:
        if len(buffer) - at < 16:
            return None
        attr, count, width = struct.unpack_from("<HII", buffer, at + 6)
        if not (PROFILE_HEADER.size - 2 <= attr <= 128 and 1 <= count <= MAX_ROWS):
            return f"profile header: attributes {attr}, {count} rows"
        if not 1 <= width <= MAX_POINTS:
            return f"profile header: {width} points"
        return 8 + attr + count * width * per_point

    return size_of


def _measurement_size(buffer, at: int, size: int) -> str | int | None:
    if len(buffer) - at < 10:
        return None
    (count,) = struct.unpack_from("<I", buffer, at + 6)
    if not 1 <= count <= MAX_MEASUREMENTS:
        return f"measurement header: {count} items"
    return 14 + count * 8


# data message types we know → the size their own header gives (None: wait for more bytes)
DATA_TYPES = {
    STAMP: _stamp_size,
    POINT_CLOUD: _profile_size(4),
    UNIFORM_PROFILE: _profile_size(2),
    INTENSITY: _profile_size(1),
    MEASUREMENT: _measurement_size,
}


def parse_reply(frame: bytes) -> Reply:
    if len(frame) < 10:
        raise GocatorProtocolError(f"reply of {len(frame)} bytes is too short")
    _, code, status = struct.unpack_from("<IHi", frame)
    return Reply(code, status, frame[10:])


class ControlParser(FrameParser):
    """Replies: a size of 10 to ``MAX_REPLY`` bytes and a status of ``STATUS``."""

    _marks = re.compile(b"|".join(re.escape(struct.pack("<i", k)) for k in STATUS))
    _mark_at = 6

    def __init__(self):
        super().__init__(minimum=10, limit=MAX_REPLY)

    def _size(self, buffer, at: int) -> int | str | None:
        size = super()._size(buffer, at)
        if isinstance(size, str) or len(buffer) - at < 10:
            return size if isinstance(size, str) else None
        (status,) = struct.unpack_from("<i", buffer, at + 6)
        return size if status in STATUS else f"reply status {status} unknown"

    def _decode(self, frame: bytes) -> Reply:
        return parse_reply(frame)

    def replies(self, data: bytes) -> list[Reply]:
        return self.feed(data)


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
    """Points in mm (NaN where the sensor saw nothing), one row of a profile message. The
    message is checked when parsed; its values become ``x`` and ``z`` when first asked for
    (an idle driver publishes a read's newest profile only: the others are counted, never
    converted)."""

    uniform: bool
    exposure_ns: int
    last_in_group: bool
    values: np.ndarray = field(repr=False)  # the row's int16 values, as sent
    resolution: tuple[int, int, int, int] = field(repr=False)  # x, z scale (nm); offset (µm)

    @functools.cached_property
    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) in mm."""
        xs, zs, xo, zo = self.resolution
        if self.uniform:
            raw_z = self.values.astype(float)
            x = xo / 1000 + np.arange(len(self.values)) * xs / 1e6
        else:
            raw_x, raw_z = self.values[0::2].astype(float), self.values[1::2].astype(float)
            x = np.where(raw_x == NULL16, np.nan, xo / 1000 + raw_x * xs / 1e6)
        z = np.where(raw_z == NULL16, np.nan, zo / 1000 + raw_z * zs / 1e6)
        return x, z

    @property
    def x(self) -> np.ndarray:
        return self.points[0]

    @property
    def z(self) -> np.ndarray:
        return self.points[1]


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
    return Profile(kind == UNIFORM_PROFILE, exposure, last, values, (xs, zs, xo, zo))


class DataParser(FrameParser):
    """Data messages of the types in ``DATA_TYPES``, each as big as its header says."""

    _marks = re.compile(
        b"[" + b"".join(re.escape(bytes([k])) for k in DATA_TYPES) + b"][\\x00\\x80]"
    )
    _mark_at = 4

    def __init__(self):
        limit = 8 + 128 + MAX_ROWS * MAX_POINTS * 4  # the largest point cloud
        super().__init__(minimum=6, limit=limit)

    def _size(self, buffer, at: int) -> int | str | None:
        if len(buffer) - at < 6:
            return None
        size, control = struct.unpack_from("<IH", buffer, at)
        size_of = DATA_TYPES.get(control & 0x7FFF)
        if size_of is None:
            return f"message type {control & 0x7FFF} unknown"
        expected = size_of(buffer, at, size)
        if expected is None or isinstance(expected, str):
            return expected
        if size != expected:
            return f"message size {size}, its header says {expected}"
        return size

    def _decode(self, frame: bytes):
        return parse_message(frame)

    def messages(self, data: bytes) -> list:
        return self.feed(data)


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
