"""GVSP (UDP) packets and frame assembly, sans-IO.

The camera splits a frame (a block) into a leader, payload packets and a trailer, each with
the block id and a packet id. ``FrameAssembler`` fills a preallocated buffer by packet id
(packets may come in any order, twice, or not at all), asks for resends of missing ranges
when the camera supports it (again every ``ROUND`` of the timeout while some are missing:
resent packets get lost too), and after ``timeout`` gives up on a block: a frame is either
complete or reported lost, never handed on torn.

Headers are big-endian; multi-byte pixels little-endian (``drivers.gige.pixels``).

Errors: ``parse_packet`` and ``parse_leader`` raise only ``GvspFormatError`` (a
``ValueError``); ``FrameAssembler.feed`` and ``poll`` never raise on any bytes: what does not
parse is counted in ``malformed``, and memory stays bounded by ``max_payload`` ×
``max_blocks`` whatever a leader announces.

Every frame that does not come out complete is counted once in exactly one of: ``skipped``
(no packet of its block id arrived: a gap in the 16-bit counter, which wraps from 65535 to
1), ``leaderless`` (packets arrived but never its leader), ``incomplete`` (the leader
arrived, not every packet before the timeout, resends included) and ``refused`` (its leader
announced a format or size other than the camera was set to) and ``late`` (completed
after a newer frame was handed on). ``lost`` is their sum; frames still on their way when
the stream stops are ``cut`` by ``flush``; after it, ``frames + lost + cut == blocks``, the
block ids the counter went through. Frames come out in block order: a complete frame
waits while an older block is still open (a resend may complete it), at most that block's
``timeout``.
"""

from __future__ import annotations

import struct
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from drivers.gige import pixels
from drivers.gige.pixels import MONO8, MONO16, PixelFormatError

LEADER, TRAILER, PAYLOAD = 1, 2, 3
HEADER = struct.Struct(">HHI")
LEADER_BODY = struct.Struct(
    ">HHIIIIIIIHH"
)  # flags, type, ts high, ts low, format, w, h, ox, oy, px, py
OVERHEAD = 20 + 8 + 8  # IP, UDP, GVSP header: SCPS − OVERHEAD is the payload per packet
RING = 0xFFFF  # block ids 1…65535; 0 is reserved
__all__ = ["MONO8", "MONO16", "PixelFormatError"]  # re-exported from drivers.gige.pixels
MAX_PAYLOAD = 64 * 1024 * 1024  # bytes: the largest frame any caller gets without saying so
TRACKED = 64  # block ids remembered as done or awaited (bounded memory, any traffic)
ROUND = 0.25  # of the timeout between PACKETRESEND rounds for a block (resends get lost too)


class GvspFormatError(ValueError):
    """A datagram that is not a GVSP packet we understand."""


@dataclass(frozen=True)
class Packet:
    status: int
    block_id: int
    kind: int
    packet_id: int
    data: bytes  # what follows the 8-byte header


def parse_packet(data: bytes) -> Packet:
    if len(data) < 8:
        raise GvspFormatError(f"{len(data)} bytes: shorter than a GVSP header")
    status, block_id, word = HEADER.unpack_from(data)
    if word & 0x80000000:
        raise GvspFormatError("extended ids are not supported")
    if block_id == 0:
        raise GvspFormatError("block id 0 is reserved")
    return Packet(status, block_id, (word >> 24) & 0x7F, word & 0xFFFFFF, data[8:])


def header(block_id: int, kind: int, packet_id: int, status: int = 0) -> bytes:
    return HEADER.pack(status, block_id & 0xFFFF, (kind << 24) | (packet_id & 0xFFFFFF))


@dataclass(frozen=True)
class Leader:
    timestamp: int
    pixel_format: int
    width: int
    height: int
    offset_x: int
    offset_y: int


def leader(
    block_id: int,
    timestamp: int,
    pixel_format: int,
    width: int,
    height: int,
    offset_x: int = 0,
    offset_y: int = 0,
) -> bytes:
    body = LEADER_BODY.pack(
        0,
        1,
        timestamp >> 32,
        timestamp & 0xFFFFFFFF,
        pixel_format,
        width,
        height,
        offset_x,
        offset_y,
        0,
        0,
    )
    return header(block_id, LEADER, 0) + body


def parse_leader(packet: Packet) -> Leader:
    if len(packet.data) < LEADER_BODY.size:
        raise GvspFormatError("leader too short")
    _, kind, high, low, fmt, w, h, ox, oy, _, _ = LEADER_BODY.unpack_from(packet.data)
    if kind & 0xFF != 1:
        raise GvspFormatError(f"payload type {kind:#06x} is not an image")
    if not (0 < w <= 1 << 16 and 0 < h <= 1 << 16):
        raise GvspFormatError(f"image of {w}×{h}")
    return Leader((high << 32) | low, fmt, w, h, ox, oy)


def trailer(block_id: int, packet_id: int, height: int) -> bytes:
    return header(block_id, TRAILER, packet_id) + struct.pack(">II", 1, height)


def bytes_per_pixel(pixel_format: int) -> int:
    """Whole bytes per pixel of an unpacked format (``GvspFormatError`` otherwise)."""
    try:
        fmt = pixels.pixel_format(pixel_format)
    except PixelFormatError as exc:
        raise GvspFormatError(str(exc)) from None
    if fmt.packed:
        raise GvspFormatError(f"{fmt.name} is packed: no whole bytes per pixel")
    return 1 if fmt.bits == 8 else 2


def frame_packets(
    block_id: int,
    image: npt.NDArray[np.integer[Any]],
    timestamp: int,
    packet_size: int,
    pixel_format: int | None = None,
) -> list[bytes]:
    """The datagrams of one frame, encoded as a camera does (the simulator sends them).
    Without ``pixel_format``: Mono8 for uint8 images, Mono16 otherwise."""
    if pixel_format is None:
        pixel_format = MONO8 if image.dtype == np.uint8 else MONO16
    data = pixels.encode(image, pixel_format)
    chunk = packet_size - OVERHEAD
    out = [leader(block_id, timestamp, pixel_format, image.shape[1], image.shape[0])]
    for i, start in enumerate(range(0, len(data), chunk), start=1):
        out.append(header(block_id, PAYLOAD, i) + data[start : start + chunk])
    out.append(trailer(block_id, len(out), image.shape[0]))
    return out


@dataclass(frozen=True)
class Frame:
    block_id: int
    image: pixels.Image
    timestamp: int  # camera ticks
    received: float
    resent_packets: int
    pixel_format: int = MONO8


@dataclass(frozen=True)
class Incomplete:
    block_id: int
    missing: int  # packets never received


@dataclass(frozen=True)
class Dropped:
    """Frames that never started: skipped block ids, a lost leader, a refused leader."""

    block_id: int
    reason: str
    count: int = 1


@dataclass(frozen=True)
class Resend:
    block_id: int
    first: int
    last: int


@dataclass(frozen=True)
class Expect:
    """What the camera was told to send; ``None`` accepts what the leader says."""

    pixel_format: int | None = None
    width: int | None = None
    height: int | None = None


Event: TypeAlias = Frame | Incomplete | Dropped | Resend  # what the assembler reports


def ahead(newer: int, older: int) -> int:
    """How many blocks ``newer`` is after ``older`` on the 1…65535 ring; negative when it
    is before (within half a lap)."""
    distance = (newer - older) % RING
    return distance if distance < RING // 2 else distance - RING


class _Block:
    def __init__(self, lead: Leader, size: int, chunk: int, now: float):
        self.leader = lead
        self.size = size
        self.buffer = np.empty(self.size, np.uint8)
        self.view = self.buffer.data  # payloads are copied in through this memoryview
        self.count = -(-self.size // chunk)  # payload packets
        self.seen = np.zeros(self.count + 1, bool)
        self.seen[0] = True
        self.missing = self.count
        self.started = now
        self.trailer = False
        self.asked_at: float | None = None  # the last PACKETRESEND round
        self.resent = 0


class FrameAssembler:
    def __init__(
        self,
        packet_size: int,
        timeout: float = 0.2,
        resend: bool = True,
        max_blocks: int = 8,
        max_payload: int = MAX_PAYLOAD,
        expect: Expect | None = None,
    ):
        self.chunk = packet_size - OVERHEAD
        if self.chunk <= 0:
            raise ValueError("the packet size leaves no room for data")
        self.timeout, self.resend, self.max_blocks = timeout, resend, max_blocks
        self.max_payload, self.expect = max_payload, expect or Expect()
        self._blocks: dict[int, _Block] = {}
        self._done: OrderedDict[int, None] = OrderedDict()
        self._awaited: OrderedDict[int, tuple[float, bool]] = OrderedDict()  # id → (t, seen)
        self._newest: int | None = None
        self.malformed = self.refused = self.skipped = self.leaderless = 0
        self.incomplete = self.resent = self.frames = self.cut = self.late = 0
        self.blocks = 0  # block ids the counter went through (gaps included)
        self._ready: dict[int, _Block] = {}  # complete, waiting for older blocks
        self._settled = False  # a block was completed or given up since the last release
        self._last_out: int | None = None
        self.last_refusal = ""

    @property
    def lost(self) -> int:
        """Frames that did not come out complete, for whatever reason."""
        return self.skipped + self.leaderless + self.incomplete + self.refused + self.late

    def feed(self, data: bytes, now: float) -> list[Event]:
        events = self._feed(data, now)
        if self._settled:  # a block left the open ones: held frames may go now
            events += self._release(now)
        return events

    def feed_view(self, view: memoryview, size: int, now: float) -> list[Event]:
        """``feed`` for a datagram in a receive buffer (``view[:size]``): a payload packet
        of an open block (nearly every packet) is copied once, from the receive buffer
        straight into its frame, with no packet object; anything else goes to ``feed``."""
        if size >= HEADER.size:
            _, block_id, word = HEADER.unpack_from(view)
            block = self._blocks.get(block_id)
            if block is not None and word >> 24 == PAYLOAD:  # not an extended id either
                events = self._payload(block_id, block, word & 0xFFFFFF, view[8:size], now)
                if self._settled:
                    events += self._release(now)
                return events
        return self.feed(bytes(view[:size]), now)

    def _feed(self, data: bytes, now: float) -> list[Event]:
        try:
            packet = parse_packet(data)
        except GvspFormatError:
            self.malformed += 1
            return []
        block_id = packet.block_id
        block = self._blocks.get(block_id)
        if block is not None and packet.kind == PAYLOAD:  # the common case, kept short
            return self._payload(block_id, block, packet.packet_id, packet.data, now)
        out = self._track(block_id, packet.kind == LEADER, now)
        if packet.kind == LEADER:
            if block is None and block_id in self._awaited:
                del self._awaited[block_id]
                out += self._open(block_id, packet, now)
            return out
        if block is None:
            return out  # its leader is missing (or the frame is already out): cannot place it
        if packet.kind == PAYLOAD:
            return out + self._payload(block_id, block, packet.packet_id, packet.data, now)
        if packet.kind == TRAILER:
            block.trailer = True
            return out + self._progress(block_id, block, now)
        return out

    def _track(self, block_id: int, is_leader: bool, now: float) -> list[Event]:
        """Note a block id: a new one opens a wait for its leader, and every id skipped
        on the way is awaited too (a reordered leader may still come)."""
        step = 1 if self._newest is None else ahead(block_id, self._newest)
        if step < -TRACKED and is_leader:  # far behind: the camera restarted its counter
            step, self._last_out = 1, None
        if step <= 0:
            if block_id in self._awaited and not is_leader:
                self._awaited[block_id] = (self._awaited[block_id][0], True)
            return []
        out: list[Event] = []
        self.blocks += step
        if step > TRACKED:  # a jump: the far ids are gone for good, count them now
            self.skipped += step - TRACKED
            out.append(Dropped(block_id, "block ids skipped", step - TRACKED))
            step = TRACKED
        for back in range(step - 1, -1, -1):
            awaited = (block_id - 1 - back) % RING + 1
            self._done.pop(awaited, None)  # an id from the last lap is a new block
            stale = self._blocks.pop(awaited, None)
            if stale is not None:
                out += self._give_up(awaited, stale)
            self._awaited[awaited] = (now, back == 0 and not is_leader)
        self._newest = block_id
        while len(self._awaited) > TRACKED:
            out += self._expire_awaited(*self._awaited.popitem(last=False))
        return out

    def _open(self, block_id: int, packet: Packet, now: float) -> list[Event]:
        try:
            lead = parse_leader(packet)
            size = pixels.pixel_format(lead.pixel_format).payload_size(lead.width, lead.height)
        except (GvspFormatError, PixelFormatError) as exc:
            return self._refuse(block_id, str(exc))
        e = self.expect
        if e.pixel_format is not None and lead.pixel_format != e.pixel_format:
            return self._refuse(
                block_id,
                f"pixel format {_name(lead.pixel_format)}, the camera was set to "
                f"{_name(e.pixel_format)}",
            )
        if (e.width is not None and lead.width != e.width) or (
            e.height is not None and lead.height != e.height
        ):
            return self._refuse(
                block_id, f"{lead.width}×{lead.height}, the camera was set to {e.width}×{e.height}"
            )
        if size > self.max_payload:
            return self._refuse(
                block_id, f"{lead.width}×{lead.height} is {size} bytes, over {self.max_payload}"
            )
        self._blocks[block_id] = _Block(lead, size, self.chunk, now)
        return self._evict()

    def _refuse(self, block_id: int, reason: str) -> list[Event]:
        self.refused += 1
        self.last_refusal = f"frame {block_id} refused: {reason}"
        self._finish(block_id)
        return [Dropped(block_id, self.last_refusal)]

    def _payload(
        self, block_id: int, block: _Block, i: int, data: bytes | memoryview, now: float
    ) -> list[Event]:
        if not 1 <= i <= block.count or block.seen[i]:
            return []
        start = (i - 1) * self.chunk
        end = start + len(data)
        if end - start != min(self.chunk, block.size - start):
            self.malformed += 1
            return []
        block.view[start:end] = data
        block.seen[i] = True
        block.missing -= 1
        if block.asked_at is not None:
            block.resent += 1
            self.resent += 1
        return self._progress(block_id, block, now)

    def _progress(self, block_id: int, block: _Block, now: float) -> list[Event]:
        if block.missing == 0:
            del self._blocks[block_id]
            self._settled = True
            self._finish(block_id)
            if self._last_out is not None and ahead(block_id, self._last_out) <= 0:
                self.late += 1  # a newer frame went out while it waited: order comes first
                return [Dropped(block_id, "completed after a newer frame")]
            self._ready[block_id] = block
            return []  # released in order by feed/poll
        if block.trailer and self.resend and block.asked_at is None:
            return self._ask(block_id, block, now)
        return []

    def _ask(self, block_id: int, block: _Block, now: float) -> list[Event]:
        block.asked_at = now
        return [Resend(block_id, first, last) for first, last in _ranges(~block.seen)]

    def _release(self, now: float) -> list[Event]:
        """Complete frames in block order: one waits while an older block is still open
        (its resend may yet come), at most until that block's timeout."""
        out: list[Event] = []
        self._settled = False
        newest = self._newest
        assert newest is not None  # blocks settled, so a block id was seen
        while self._ready:
            oldest = max(self._ready, key=lambda b: ahead(newest, b))
            age = ahead(newest, oldest)
            if any(ahead(newest, b) > age for b in self._blocks):
                break
            block = self._ready.pop(oldest)
            lead = block.leader
            image = pixels.decode(block.buffer, lead.pixel_format, lead.width, lead.height)
            self.frames += 1
            self._last_out = oldest
            out.append(Frame(oldest, image, lead.timestamp, now, block.resent, lead.pixel_format))
        return out

    def _finish(self, block_id: int) -> None:
        self._done[block_id] = None
        while len(self._done) > TRACKED:
            self._done.popitem(last=False)

    def _give_up(self, block_id: int, block: _Block) -> list[Event]:
        self.incomplete += 1
        self._settled = True
        self._finish(block_id)
        return [Incomplete(block_id, int((~block.seen).sum()))]

    def _expire_awaited(self, block_id: int, state: tuple[float, bool]) -> list[Event]:
        if state[1]:
            self.leaderless += 1
            return [Dropped(block_id, "its leader never arrived")]
        self.skipped += 1
        return [Dropped(block_id, "no packet of it arrived")]

    def poll(self, now: float) -> list[Event]:
        out: list[Event] = []
        for block_id, block in list(self._blocks.items()):
            if now - block.started > self.timeout:
                del self._blocks[block_id]
                out += self._give_up(block_id, block)
            elif self.resend and (
                (block.asked_at is None and now - block.started > self.timeout / 2)
                or (block.asked_at is not None and now - block.asked_at > self.timeout * ROUND)
            ):  # no trailer yet, or the last round's packets did not all come: ask again
                out += self._ask(block_id, block, now)
        while self._awaited:
            block_id, state = next(iter(self._awaited.items()))
            if now - state[0] <= self.timeout:
                break
            del self._awaited[block_id]
            out += self._expire_awaited(block_id, state)
        if self._settled:
            out += self._release(now)
        return out

    def flush(self) -> int:
        """The stream ended: the frames still open or awaited are cut off (counted in
        ``cut``, not ``lost``: they were on their way, not lost on it). Returns how many."""
        cut = len(self._blocks) + len(self._awaited) + len(self._ready)
        for block_id in list(self._blocks):
            del self._blocks[block_id]
            self._finish(block_id)
        self._awaited.clear()
        self._ready.clear()
        self.cut += cut
        return cut

    def _evict(self) -> list[Event]:
        out: list[Event] = []
        while len(self._blocks) > self.max_blocks:
            oldest = min(self._blocks, key=lambda b: self._blocks[b].started)
            out += self._give_up(oldest, self._blocks.pop(oldest))
        return out


def _name(code: int) -> str:
    fmt = pixels.FORMATS.get(code)
    return fmt.name if fmt else f"{code:#010x}"


def _ranges(missing: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    ids = np.flatnonzero(missing)
    if not len(ids):
        return []
    breaks = np.flatnonzero(np.diff(ids) > 1)
    starts = np.concatenate([[ids[0]], ids[breaks + 1]])
    ends = np.concatenate([ids[breaks], [ids[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]
