"""The 3964R link on a serial port: the engine driven by asyncio over pyserial, and the
request/response API the daemon uses (a robot telegram arrives, the daemon's answer goes out).

The port is opened with ``serial.serial_for_url`` (so ``/dev/ttyS0``, a pty path,
``socket://host:port`` and ``loop://`` all work), in an executor because opening can block.
A reader thread feeds received bytes into the event loop; writes go through one writer task,
each flushed, so that the partner gets its DLE well inside QVZ. Timers are the engine's
deadlines, scheduled on the loop.

A port that goes away (a USB adapter unplugged, the peer of a pty or socket gone) is opened
again by the reader thread with back-off (``REOPEN_FIRST`` doubling to ``REOPEN_LONGEST``),
counted in ``reopens`` with ``port_error`` naming the last cause and logged once per outage;
blocks in flight meanwhile fail by the engine's own timeouts (QVZ), as on a broken line.
The port is locked for this link (``drivers.serial_port``): an open while another reader
holds it is refused in one line naming the port ("serial port … is in use by another
reader"), counted in ``port_in_use``, at the start as when opening it again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from dataclasses import dataclass
from typing import Any

import serial

from drivers.serial3964.engine import Engine3964, Event, Lost, Received, SendFailed, Sent, Settings
from drivers.serial3964.telegrams import Telegram, TelegramFormatError, decode_request, fail
from drivers.serial_port import PortInUseError, open_exclusive

PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}
REOPEN_FIRST, REOPEN_LONGEST = 0.1, 5.0  # s between attempts to open a lost port again
log = logging.getLogger("vsd.serial3964")


class SendError(RuntimeError):
    """A block could not be delivered (the engine gave up after its attempts)."""


@dataclass(frozen=True)
class PortSettings:
    url: str
    baudrate: int = 9600
    parity: str = "E"
    stopbits: int = 1
    bytesize: int = 8

    def __post_init__(self) -> None:
        if self.parity not in PARITIES:
            raise ValueError(f"parity is one of {', '.join(PARITIES)}, not {self.parity!r}")
        if self.stopbits not in (1, 2) or self.bytesize not in (7, 8) or self.baudrate <= 0:
            raise ValueError("stop bits 1 or 2, 7 or 8 data bits, a positive baud rate")


class Link3964:
    def __init__(self, port: PortSettings, settings: Settings | None = None):
        self.port_settings = port
        # vsd's telegrams alternate (request, answer): the engine may use that
        self.engine = Engine3964(settings or Settings(alternating=True))
        self.lost = 0
        self.reopens = 0  # the port went away and was opened again
        self.port_in_use = 0  # opens refused: another reader held the port
        self.port_error = ""  # why it last went away ("" while it never did)
        self.port_down = False
        self._taken = False  # the last attempt to open the port again was refused: in use
        self.write_errors = 0
        self._serial: Any = None  # a pyserial port once open (pyserial has no types)
        self._loop: asyncio.AbstractEventLoop = None  # type: ignore[assignment]  # open() sets it
        self._inbox: asyncio.Queue[bytes] = asyncio.Queue()
        self._writes: asyncio.Queue[bytes | None] = asyncio.Queue()
        self._sending: list[tuple[bytes, asyncio.Future[None]]] = []
        self._timer: asyncio.TimerHandle | None = None
        self._reader: threading.Thread | None = None
        self._writer: asyncio.Task[None] | None = None
        self._running = threading.Event()
        self._stopping = threading.Event()  # wakes a reader waiting to reopen

    def _open_port(self) -> Any:
        """The port, for this link alone (``drivers.serial_port``); PortInUseError, counted,
        when another reader holds it."""
        p = self.port_settings
        try:
            return open_exclusive(
                p.url,
                baudrate=p.baudrate,
                parity=PARITIES[p.parity],
                stopbits=p.stopbits,
                bytesize=p.bytesize,
                timeout=0.02,
                write_timeout=2.0,
            )
        except PortInUseError:
            self.port_in_use += 1
            raise

    @property
    def down_reason(self) -> str:
        """Why the port is down ("" while it is up): in use by another reader, or gone."""
        if not self.port_down:
            return ""
        if self._taken:
            return self.port_error
        return f"the serial port {self.port_settings.url} is gone"

    async def open(self) -> Link3964:
        self._loop = asyncio.get_running_loop()
        self._serial = await self._loop.run_in_executor(None, self._open_port)
        self._stopping.clear()
        self._running.set()
        self._reader = threading.Thread(target=self._read_forever, name="3964r-reader", daemon=True)
        self._reader.start()
        self._writer = asyncio.create_task(self._write_forever())
        return self

    async def close(self) -> None:
        self._running.clear()
        self._stopping.set()
        if self._timer is not None:
            self._timer.cancel()
        if self._writer is not None:
            await self._writes.put(None)
            await self._writer
        if self._reader is not None:
            await self._loop.run_in_executor(None, self._reader.join, 2.0)
        if self._serial is not None:
            await self._loop.run_in_executor(None, self._serial.close)
        for _, future in self._sending:
            if not future.done():
                future.set_exception(SendError("the link was closed"))

    async def __aenter__(self) -> Link3964:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # blocks ---------------------------------------------------------------------------
    async def send(self, payload: bytes) -> None:
        """Deliver one block; raises SendError when the partner never took it."""
        future = self._loop.create_future()
        self._sending.append((payload, future))
        self._handle(self.engine.send(payload, self._loop.time()))
        await future

    async def receive(self) -> bytes:
        payload = await self._inbox.get()
        self.engine.taken()
        return payload

    # plumbing -------------------------------------------------------------------------
    def _read_forever(self) -> None:
        while self._running.is_set():
            try:
                data = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._running.is_set() or not self._reopen(exc):
                    break  # closing: close() cleans up
                continue
            if data:
                self._loop.call_soon_threadsafe(self._on_bytes, data)

    def _reopen(self, cause: Exception) -> bool:
        """The port went away: open it again, with back-off, until it opens (True) or the
        link is closed (False). Runs in the reader thread: opening may block."""
        self.port_down, self.port_error = True, f"{type(cause).__name__}: {cause}"
        log.error("3964R port %s lost (%s); opening it again", self.port_settings.url, cause)
        with contextlib.suppress(Exception):
            self._serial.close()
        delay = REOPEN_FIRST
        while not self._stopping.wait(delay):
            try:
                port = self._open_port()
            except PortInUseError as exc:  # said once an outage, in its own words
                if not self._taken:
                    log.error("3964R: %s; opening it again once it is free", exc)
                self.port_error, self._taken = str(exc), True
                delay = min(2 * delay, REOPEN_LONGEST)
                continue
            except Exception as exc:  # any failed open is tried again: termios.error (no
                # OSError: pyserial opening a Linux pty again with parity E) ended the thread
                self.port_error, self._taken = f"{type(exc).__name__}: {exc}", False
                delay = min(2 * delay, REOPEN_LONGEST)
                continue
            self._serial, self.port_down, self._taken = port, False, False
            self.reopens += 1
            log.warning("3964R port %s open again", self.port_settings.url)
            return True
        return False

    def _on_bytes(self, data: bytes) -> None:
        self._handle(self.engine.receive(data, self._loop.time()))

    def _on_timer(self) -> None:
        self._timer = None
        self._handle(self.engine.poll(self._loop.time()))

    def _handle(self, events: list[Event]) -> None:
        for event in events:
            if isinstance(event, Received):
                self._inbox.put_nowait(event.payload)
            elif isinstance(event, Sent | SendFailed):
                self._settle(event)
            elif isinstance(event, Lost):
                self.lost += 1
        out = self.engine.data_to_send()
        if out:
            self._writes.put_nowait(out)
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        deadline = self.engine.next_deadline()
        if deadline is not None:
            self._timer = self._loop.call_at(deadline, self._on_timer)

    def _settle(self, event: Sent | SendFailed) -> None:
        for index, (payload, future) in enumerate(self._sending):
            if payload == event.payload and not future.done():
                del self._sending[index]
                if isinstance(event, Sent):
                    future.set_result(None)
                else:
                    future.set_exception(SendError(event.reason))
                return

    async def _write_forever(self) -> None:
        while (data := await self._writes.get()) is not None:
            try:
                await self._loop.run_in_executor(None, self._write, data)
            except Exception:  # a port going away (or anything): these bytes are lost, the
                self.write_errors += 1  # engine's timers repeat them; the writer goes on

    def _write(self, data: bytes) -> None:
        self._serial.write(data)
        self._serial.flush()


class RobotChannel:
    """The daemon's side of the vsd telegram layer: robot requests in, answers out.

    A request that is not one of ours is answered ``FAIL BADMSG <reason>`` here and counted;
    the caller only sees valid ones. The same request again right after its answer means the
    robot did not get the answer (it arrived garbled): it gets the same answer again, and the
    caller never sees the repeat — a robot that asks twice does not move twice. So a daemon
    must never expect the same request twice in a row (answer DONE, not a zero MOVE)."""

    def __init__(self, link: Link3964):
        self.link = link
        self.bad_telegrams = 0
        self.repeated_requests = 0
        self._last: tuple[bytes, bytes] | None = None  # (request, its answer)
        self._request: bytes | None = None

    async def request(self) -> Telegram:
        while True:
            data = await self.link.receive()
            if self._last is not None and data == self._last[0]:
                self.repeated_requests += 1
                await self.link.send(self._last[1])
                continue
            try:
                telegram = decode_request(data)
            except TelegramFormatError as exc:
                self.bad_telegrams += 1
                await self.link.send(fail("BADMSG", str(exc)))
                continue
            self._request = data
            return telegram

    async def answer(self, telegram: bytes) -> None:
        if self._request is not None:
            self._last = (self._request, telegram)
        await self.link.send(telegram)
