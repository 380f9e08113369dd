"""The Siemens 3964R procedure (and 3964 without BCC), sans-IO (docs/protocols/3964r.md).

Feed received bytes with ``receive(data, now)``, let time pass with ``poll(now)``, queue
blocks with ``send(payload, now)``; collect the bytes to write with ``data_to_send()``.
``next_deadline()`` tells an adapter when to poll. Remote trouble (NAK, timeouts, BCC
errors, garbage) never raises: it is retried, and reported as events and counters.

Error types: ``receive`` and ``poll`` never raise, whatever the bytes (a fuzz target may
allow nothing); ``send`` raises ``TypeError``/``ValueError`` for misuse (not bytes, longer
than ``MAX_BLOCK``). Bounds: a received block holds at most ``MAX_BLOCK`` payload bytes —
counted after DLE undoubling, so 2 MB of DLE DLE is refused (NAK) at byte 2048, not held —
and its wire copy for the BCC at most 2·MAX_BLOCK + 3; at most ``max_pending`` received
blocks wait to be taken.

States and transitions (QVZ: acknowledgement delay, ZVZ: character delay):

    state          input                        next            output
    -------------  ---------------------------  --------------  --------------------------
    idle           send() / queued block        wait_dle        STX
    idle           STX                          data            DLE
    idle           NAK                          idle            —
    idle           other byte                   drain           — (NAK after ZVZ of quiet)
    wait_dle       DLE                          wait_ack        data (DLE doubled) DLE ETX BCC
    wait_dle       STX, low priority            data            DLE (our block waits)
    wait_dle       STX, high priority           wait_dle        — (ignored)
    wait_dle       other / QVZ                  wait_dle        STX again, or NAK + failure
    wait_ack       DLE                          idle            — (block delivered)
    wait_ack       NAK / other / QVZ            wait_dle        STX again, or NAK + failure
    data           DLE                          data_dle        —
    data           other byte                   data            —
    data_dle       DLE                          data            — (one 0x10)
    data_dle       ETX                          bcc (3964R)     — / DLE + deliver (3964)
    data_dle       other byte                   repeat_wait     NAK
    bcc            BCC right / wrong            idle / r_wait   DLE + deliver / NAK
    data…bcc       ZVZ                          repeat_wait     NAK
    repeat_wait    STX                          data            DLE
    repeat_wait    block wait time              idle            — (block lost, reported)
    drain          ZVZ of quiet                 idle            NAK
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

STX, DLE, ETX, NAK = 0x02, 0x10, 0x03, 0x15
MAX_BLOCK = 1024  # payload bytes; KRL strings are far shorter

IDLE, WAIT_DLE, WAIT_ACK = "idle", "wait_dle", "wait_ack"
DATA, DATA_DLE, BCC, REPEAT_WAIT, DRAIN = "data", "data_dle", "bcc", "repeat_wait", "drain"


@dataclass(frozen=True)
class Settings:
    """Timers in seconds and attempt counts; the Siemens defaults."""

    priority: str = "low"  # the partner must have the other one
    bcc: bool = True  # 3964R; False: 3964
    zvz: float = 0.22
    qvz: float | None = None  # default: 2.0 s (3964R), 0.55 s (3964)
    connection_attempts: int = 6
    transmission_attempts: int = 6
    block_wait: float = 4.0
    max_pending: int = 64  # received blocks not yet taken; beyond: NAK
    # A lost final DLE makes the partner send the block again: the same block, with nothing
    # sent by us in between and within two QVZ, is acknowledged but not delivered twice.
    # (Beyond Siemens' procedure; it makes request/response traffic exactly-once.)
    drop_repeats: bool = True
    # Strictly alternating traffic (request/response, as vsd's telegrams): a block from the
    # partner while ours is being repeated after a full transmission proves that ours
    # arrived (the partner answers only what it got), so it is not sent again.
    alternating: bool = False

    def __post_init__(self) -> None:
        if self.priority not in ("low", "high"):
            raise ValueError("priority is low or high")
        if min(self.zvz, self.block_wait) <= 0 or (self.qvz is not None and self.qvz <= 0):
            raise ValueError("timers must be > 0 s")
        if self.connection_attempts < 1 or self.transmission_attempts < 1:
            raise ValueError("at least one attempt is needed")

    @property
    def acknowledgement_delay(self) -> float:
        return self.qvz if self.qvz is not None else (2.0 if self.bcc else 0.55)


@dataclass(frozen=True)
class Received:
    payload: bytes


@dataclass(frozen=True)
class Sent:
    payload: bytes


@dataclass(frozen=True)
class SendFailed:
    payload: bytes
    reason: str


@dataclass(frozen=True)
class Lost:
    """A block the partner began but never completed (no repeat within the block wait)."""

    reason: str


Event = Received | Sent | SendFailed | Lost  # what receive(), poll() and send() report


@dataclass
class Counters:
    blocks_sent: int = 0
    blocks_received: int = 0
    send_failures: int = 0
    retries: int = 0  # STX sent again (connection or transmission attempt)
    naks_received: int = 0
    naks_sent: int = 0
    bcc_errors: int = 0
    timeouts: int = 0  # QVZ, ZVZ and block wait expiries
    conflicts: int = 0
    junk_bytes: int = 0
    blocks_lost: int = 0
    repeats_dropped: int = 0
    implicit_acks: int = 0


def bcc_of(wire: bytes | bytearray) -> int:
    value = 0
    for byte in wire:
        value ^= byte
    return value


def frame(payload: bytes, with_bcc: bool = True) -> bytes:
    """The bytes after the partner's DLE: data with DLE doubled, DLE ETX, the BCC."""
    wire = payload.replace(b"\x10", b"\x10\x10") + b"\x10\x03"
    return wire + bytes([bcc_of(wire)]) if with_bcc else wire


@dataclass
class _Outgoing:
    payload: bytes
    connection_tries: int = 0
    transmissions: int = 0


class Engine3964:
    def __init__(self, settings: Settings | None = None):
        self.settings = settings or Settings()
        self.counters = Counters()
        self.state = IDLE
        self._queue: deque[_Outgoing] = deque()
        self._current: _Outgoing | None = None
        self._out = bytearray()
        self._deadline: float | None = None
        self._buffer = bytearray()
        self._wire = bytearray()  # received wire bytes for the BCC
        self.pending = 0  # blocks handed out but not yet taken by the caller
        self._last_received: tuple[bytes, float] | None = None  # for drop_repeats
        self._yielded: _Outgoing | None = None  # our block put back after a conflict

    @property
    def _sending(self) -> _Outgoing:
        """The block being sent: wait_dle and wait_ack have one."""
        assert self._current is not None, self.state
        return self._current

    # the caller's side --------------------------------------------------------------
    def send(self, payload: bytes, now: float) -> list[Event]:
        if not isinstance(payload, bytes | bytearray):
            raise TypeError("a block is bytes")
        if len(payload) > MAX_BLOCK:
            raise ValueError(f"block of {len(payload)} bytes exceeds {MAX_BLOCK}")
        self._queue.append(_Outgoing(bytes(payload)))
        return self._start_next(now)

    def data_to_send(self) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out

    def next_deadline(self) -> float | None:
        return self._deadline

    @property
    def busy(self) -> bool:
        return self.state != IDLE or bool(self._queue) or self._current is not None

    def taken(self, count: int = 1) -> None:
        """The caller has consumed received blocks (frees room for more)."""
        self.pending = max(0, self.pending - count)

    # time ---------------------------------------------------------------------------
    def poll(self, now: float) -> list[Event]:
        if self._deadline is None or now < self._deadline:
            return []
        self._deadline = None
        self.counters.timeouts += 1
        s = self.state
        if s in (WAIT_DLE, WAIT_ACK):
            return self._attempt_failed(now, "no DLE within QVZ")
        if s in (DATA, DATA_DLE, BCC):
            self._nak()
            return self._await_repeat(now)
        if s == REPEAT_WAIT:
            self.state = IDLE
            self.counters.blocks_lost += 1
            return [Lost("no repeat within the block wait time"), *self._start_next(now)]
        if s == DRAIN:
            self._nak()
            self.state = IDLE
            return self._start_next(now)
        return []

    # bytes in -------------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> list[Event]:
        events: list[Event] = []
        for byte in data:
            events.extend(self._byte(byte, now))
        return events

    def _byte(self, byte: int, now: float) -> list[Event]:
        s = self.state
        if s in (IDLE, REPEAT_WAIT):
            if byte == STX:
                return self._accept(now)
            if byte == NAK and s == IDLE:
                return []
            self.counters.junk_bytes += 1
            self.state, self._deadline = DRAIN, now + self.settings.zvz
            return []
        if s == DRAIN:
            self._deadline = now + self.settings.zvz  # wait for the line to go quiet
            return []
        if s == WAIT_DLE:
            if byte == DLE:
                self._transmit(now)
                return []
            if byte == STX:
                if self.settings.priority == "low":
                    self.counters.conflicts += 1
                    self._queue.appendleft(self._sending)  # ours goes again afterwards
                    self._yielded, self._current = self._current, None
                    return self._accept(now)
                return []  # high priority: wait on for the DLE
            if byte == NAK:
                self.counters.naks_received += 1
            return self._attempt_failed(now, f"answer {byte:#04x} instead of DLE")
        if s == WAIT_ACK:
            if byte == DLE:
                sent = self._sending.payload
                self._current, self.state, self._deadline = None, IDLE, None
                self.counters.blocks_sent += 1
                self._last_received = None  # a new exchange: an equal block is no repeat
                return [Sent(sent), *self._start_next(now)]
            if byte == NAK:
                self.counters.naks_received += 1
            return self._attempt_failed(
                now, f"answer {byte:#04x} instead of DLE after the block", transmission=True
            )
        # receiving a block
        self._deadline = now + self.settings.zvz
        if s == DATA:
            self._wire.append(byte)
            if byte == DLE:
                self.state = DATA_DLE
            elif len(self._buffer) >= MAX_BLOCK:
                self._nak()
                return self._await_repeat(now)
            else:
                self._buffer.append(byte)
            return []
        if s == DATA_DLE:
            self._wire.append(byte)
            if byte == DLE:
                if len(self._buffer) >= MAX_BLOCK:  # a doubled DLE is a data byte, too
                    self._nak()
                    return self._await_repeat(now)
                self._buffer.append(DLE)
                self.state = DATA
                return []
            if byte == ETX:
                if self.settings.bcc:
                    self.state = BCC
                    return []
                return self._deliver(now)
            self._nak()
            return self._await_repeat(now)
        if s == BCC:
            if byte == bcc_of(self._wire):
                return self._deliver(now)
            self.counters.bcc_errors += 1
            self._nak()
            return self._await_repeat(now)
        raise AssertionError(f"unknown state {s}")

    # the steps ------------------------------------------------------------------------
    def _start_next(self, now: float) -> list[Event]:
        if self.state != IDLE or self._current is not None or not self._queue:
            return []
        self._current = self._queue.popleft()
        self._yielded = None
        return self._connect(now)

    def _connect(self, now: float) -> list[Event]:
        self._sending.connection_tries += 1
        if self._sending.connection_tries > 1 or self._sending.transmissions > 0:
            self.counters.retries += 1
        self._out.append(STX)
        self.state, self._deadline = WAIT_DLE, now + self.settings.acknowledgement_delay
        return []

    def _transmit(self, now: float) -> None:
        self._sending.transmissions += 1
        self._out += frame(self._sending.payload, self.settings.bcc)
        self.state, self._deadline = WAIT_ACK, now + self.settings.acknowledgement_delay

    def _attempt_failed(self, now: float, reason: str, transmission: bool = False) -> list[Event]:
        block = self._sending
        if transmission or self.state == WAIT_ACK:
            block.connection_tries = 0  # a new transmission attempt starts from step 1
            if block.transmissions >= self.settings.transmission_attempts:
                return self._give_up(
                    now, f"{reason}; {block.transmissions} transmission attempts used"
                )
        elif block.connection_tries >= self.settings.connection_attempts:
            return self._give_up(
                now, f"{reason}; {block.connection_tries} connection attempts used"
            )
        return self._connect(now)

    def _give_up(self, now: float, reason: str) -> list[Event]:
        block, self._current = self._sending, None
        self._nak()
        self.state, self._deadline = IDLE, None
        self.counters.send_failures += 1
        return [SendFailed(block.payload, reason), *self._start_next(now)]

    def _accept(self, now: float) -> list[Event]:
        if self.pending >= self.settings.max_pending:
            self._nak()  # no free buffer
            self.state, self._deadline = IDLE, None
            return self._start_next(now)
        self._out.append(DLE)
        self._buffer.clear()
        self._wire.clear()
        self.state, self._deadline = DATA, now + self.settings.zvz
        return []

    def _deliver(self, now: float) -> list[Event]:
        self._out.append(DLE)
        payload = bytes(self._buffer)
        self.state, self._deadline = IDLE, None
        last = self._last_received
        window = 2 * self.settings.acknowledgement_delay + self.settings.zvz
        if (
            self.settings.drop_repeats
            and last is not None
            and last[0] == payload
            and now - last[1] <= window
        ):
            self.counters.repeats_dropped += 1
            self._last_received = (payload, now)
            return self._start_next(now)
        self._last_received = (payload, now)
        self.counters.blocks_received += 1
        self.pending += 1
        events: list[Event] = [Received(payload)]
        ours = self._yielded
        waiting = ours is not None and ours in self._queue
        if self.settings.alternating and waiting and ours is not None and ours.transmissions > 0:
            self._queue.remove(ours)
            self.counters.implicit_acks += 1
            self.counters.blocks_sent += 1
            events.append(Sent(ours.payload))
        self._yielded = None
        return [*events, *self._start_next(now)]

    def _await_repeat(self, now: float) -> list[Event]:
        self.state, self._deadline = REPEAT_WAIT, now + self.settings.block_wait
        return []

    def _nak(self) -> None:
        self._out.append(NAK)
        self.counters.naks_sent += 1
