"""The GigE Vision camera driver: GVCP control (asyncio UDP), GenICam features from the
device's own XML evaluated by the EMVA GenApi (``drivers.gige.genapi``; the hand-written
``drivers.gige.genicam`` resolver where GenApi refuses a file), GVSP frames from a
dedicated receive thread (the event loop need not keep up with a gigabit stream) handed to
the loop complete, in the pixel format and size the camera was set to, every other frame
counted (``stream_counts``). Stream packets from any other address than the camera's are
dropped.

Errors: the camera's faults (GVCP status, malformed answers, a GenICam file that is not)
are ``DriverError`` subclasses, so ``SensorDriver.run`` reconnects with back-off and
``counters.last_error`` says why.

Control is taken by writing CCP and kept with a heartbeat (READREG of CCP at half the
camera's heartbeat timeout); it is released on disconnect. Missing packets are asked for
again with PACKETRESEND when the camera says it can resend.

Time: a frame's timestamp (ticks over the camera's tick frequency) is its exposure on the
camera's clock; ``drivers.sensor.SampleClock`` puts it on ours. Where the camera's XML has a
timestamp latch (``drivers.gige.timestamp``), the driver latches every ``LATCH_PERIOD``
seconds, taking our time right before the write and when its acknowledgement came, and
gives the clock that round trip and the value latched: the offset between the clocks lies
between the two, however late the frames themselves arrive. A camera without a latch, or
one that refuses it, is stamped by its frames' arrivals alone.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any, TypedDict, TypeVar, TypeVarTuple, Unpack, cast

import numpy as np

from drivers.gige import genapi, gvcp, gvsp, pixels, timestamp
from drivers.gige.discovery import Discovered, discover
from drivers.gige.genicam import GenICam, GenICamError, parse_url, unpack
from drivers.sensor import DriverError, Sample, SensorDriver, cancel_if_asked

__all__ = ["Discovered", "GigECamera", "StreamCounts", "discover"]  # discovery re-exported

T = TypeVar("T")
Ts = TypeVarTuple("Ts")


class _DriverOptions(TypedDict, total=False):
    """The keyword arguments ``SensorDriver.__init__`` takes, passed on as they are."""

    stale_after_periods: float
    backoff: tuple[float, float]


class _Control(asyncio.DatagramProtocol):
    """Request/ack with request ids, retries, timeouts and PENDING_ACK."""

    def __init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self._waiting: dict[int, asyncio.Future[gvcp.Ack]] = {}
        self._answered: dict[int, float] = {}  # request id → when its answer came (monotonic)
        self._req_id = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)  # a datagram endpoint's

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            ack = gvcp.decode_ack(data)
        except gvcp.GvcpFormatError:
            return
        future = self._waiting.get(ack.ack_id)
        if future is not None and not future.done():
            self._answered[ack.ack_id] = time.monotonic()
            future.set_result(ack)

    async def request(
        self,
        command: int,
        payload: bytes = b"",
        timeout: float = 0.5,
        retries: int = 3,
        what: str = "",
        answered: list[float] | None = None,
    ) -> gvcp.Ack:
        """Send ``command`` and wait for its acknowledgement; with ``answered``, the
        monotonic time the acknowledgement came (not when this task resumed) is appended."""
        if self.transport is None:
            raise DriverError(f"{what or hex(command)}: the GVCP socket is not open")
        self._req_id = self._req_id % 0xFFFF + 1
        req_id = self._req_id
        packet = gvcp.encode_command(command, req_id, payload)
        loop = asyncio.get_running_loop()
        for _ in range(retries):
            future: asyncio.Future[gvcp.Ack] = loop.create_future()
            self._waiting[req_id] = future
            self.transport.sendto(packet)
            wait = timeout
            while True:
                try:
                    ack = await asyncio.wait_for(future, wait)
                except TimeoutError:
                    cancel_if_asked()
                    break
                # an answer that came as the task was cancelled: 3.11's wait_for returns it
                # and drops the cancel; the heartbeat would then ask forever
                cancel_if_asked()
                if ack.answer == gvcp.PENDING_ACK:  # the camera asks for more time
                    wait = (
                        struct.unpack_from(">HH", ack.payload)[1] / 1000
                        if len(ack.payload) >= 4
                        else timeout
                    )
                    future = loop.create_future()
                    self._waiting[req_id] = future
                    continue
                self._waiting.pop(req_id, None)
                at = self._answered.pop(req_id, None)
                if answered is not None:
                    answered.append(time.monotonic() if at is None else at)
                return ack.check(what or f"command {command:#06x}")
        self._waiting.pop(req_id, None)
        self._answered.pop(req_id, None)
        raise DriverError(f"no answer to {what or hex(command)} after {retries} tries")


POLL_PERIOD = 0.002  # s between the assembler's time-out checks in the receive thread
WAKE_MS = 20  # the receive thread's longest sleep: how soon it sees the driver stop
DRAIN = 256  # datagrams read per wake-up at most (then time-outs are looked at)
RECEIVE_BUFFER = 16 * 1024 * 1024  # bytes: about 0.13 s of a 1 Gbit/s stream
TRIGGERS = ("free", "software")  # free run at the camera's rate, or a frame per trigger
MAX_XML = 16 * 1024 * 1024  # bytes: the largest GenICam download we fetch over GVCP
MIN_OPEN = 8  # blocks the assembler keeps open at least
LATCH_PERIOD = 1.0  # s between timestamp latches (drift of 100 ppm moves the clocks 0.1 ms)
LATCH_FIRST = 3  # latches while connecting: the first frames are stamped by the best
OPEN_BUDGET = 256 * 1024 * 1024  # bytes: open blocks' buffers at most


@dataclass
class StreamCounts:
    """What became of the frames the camera sent (see ``drivers.gige.gvsp``)."""

    blocks: int = 0  # block ids the camera's counter went through (frames + lost + cut)
    frames: int = 0  # complete
    skipped: int = 0  # no packet of the block arrived (block-id gap)
    leaderless: int = 0  # packets, but never the leader
    incomplete: int = 0  # leader, but not every packet before the resend timeout
    refused: int = 0  # another format or size than the camera was set to
    late: int = 0  # completed after a newer frame went out
    cut: int = 0  # on their way when the stream stopped (not lost)
    resent: int = 0  # packets that came again after a PACKETRESEND
    resend_requests: int = 0
    malformed: int = 0  # datagrams that are not GVSP
    foreign: int = 0  # datagrams from another address than the camera's

    @property
    def lost(self) -> int:
        return self.skipped + self.leaderless + self.incomplete + self.refused + self.late


_ASSEMBLER_COUNTS = (
    "blocks",
    "frames",
    "skipped",
    "leaderless",
    "incomplete",
    "refused",
    "late",
    "resent",
    "cut",
)


class GigECamera(SensorDriver):
    kind = "gige"

    def __init__(
        self,
        name: str,
        host: str,
        *,
        port: int = gvcp.PORT,
        rate: float = 25.0,
        packet_size: int = 1500,
        width: int | None = None,
        height: int | None = None,
        pixel_format: str | None = None,
        trigger: str = "free",
        frame_timeout: float = 0.2,
        local_address: str | None = None,
        **kw: Unpack[_DriverOptions],
    ) -> None:
        super().__init__(name, rate, **kw)
        if pixel_format is not None and pixel_format not in pixels.BY_NAME:
            raise ValueError(
                f"camera {name!r}: pixel format {pixel_format!r} is not one of "
                f"{', '.join(pixels.BY_NAME)}"
            )
        self.host, self.port, self.packet_size = host, port, packet_size
        self.width, self.height, self.frame_timeout = width, height, frame_timeout
        self.pixel_format = pixel_format
        if trigger not in TRIGGERS:
            raise ValueError(f"camera {name!r}: trigger {trigger!r} is not one of {TRIGGERS}")
        self.trigger_mode = trigger
        self._trigger_lock = asyncio.Lock()
        self._awaited_frame: asyncio.Future[Sample] | None = None
        self.local_address = local_address  # None: the address the camera is reached from
        self.model = ""
        self.features: GenICam | None = None  # the hand-written resolver (fallback)
        self.genapi: genapi.Features | None = None  # GenApi over our GVCP port
        self.feature_source = ""
        self._genapi_lock = asyncio.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self.tick_frequency = 1.0
        self.latch: timestamp.Latch | None = None  # this connection's timestamp latch
        self.latch_note = ""  # why the camera's frames are not tied by a latch ("" if they are)
        self.latch_counts = {"latched": 0, "unanswered": 0}  # over all connections
        self.stream = StreamCounts()  # over all connections
        self.expect = gvsp.Expect()
        self.receive_buffer = 0  # bytes the kernel granted the stream socket
        self._address = ""  # the camera's IP: stream packets from elsewhere are dropped
        self._stream_address = ""  # ours, where the camera sends the stream
        self._control: _Control | None = None
        self._heartbeat: asyncio.Task[None] | None = None
        self._stream_socket: socket.socket | None = None
        self._receiver: threading.Thread | None = None
        self._running = threading.Event()

    @property
    def incomplete(self) -> int:
        return self.stream.incomplete

    @property
    def resend_requests(self) -> int:
        return self.stream.resend_requests

    def stream_counts(self) -> dict[str, int]:
        """The stream's frame accounting for reports and metrics."""
        counts = {name: getattr(self.stream, name) for name in StreamCounts.__dataclass_fields__}
        counts["lost"] = self.stream.lost
        return counts

    # control ---------------------------------------------------------------------------
    def _link(self) -> _Control:
        if self._control is None:
            raise DriverError(f"camera {self.name}: not connected")
        return self._control

    async def read_register(self, address: int) -> int:
        ack = await self._link().request(
            gvcp.READREG, gvcp.readreg([address]), what=f"READREG {address:#x}"
        )
        values = gvcp.words(ack.payload)
        if len(values) != 1:
            raise gvcp.GvcpFormatError(f"READREG {address:#x}: {len(values)} values in the ack")
        return values[0]

    async def write_register(self, address: int, value: int) -> None:
        await self._link().request(
            gvcp.WRITEREG, gvcp.writereg([(address, value)]), what=f"WRITEREG {address:#x}"
        )

    async def read_memory(self, address: int, size: int) -> bytes:
        out = bytearray()
        while len(out) < size:
            count = min(gvcp.MAX_MEMORY_READ, -(-(size - len(out)) // 4) * 4)
            at = address + len(out)
            ack = await self._link().request(
                gvcp.READMEM, gvcp.readmem(at, count), what=f"READMEM {at:#x}"
            )
            out += gvcp.memory(ack.payload, at, count)
        return bytes(out[:size])

    async def write_memory(self, address: int, data: bytes) -> None:
        for offset in range(0, len(data), gvcp.MAX_MEMORY_READ):
            chunk = data[offset : offset + gvcp.MAX_MEMORY_READ]
            await self._link().request(
                gvcp.WRITEMEM,
                gvcp.writemem(address + offset, chunk),
                what=f"WRITEMEM {address + offset:#x}",
            )

    # features: GenApi where it loads the camera's XML, else the hand-written resolver ----
    def _resolver(self) -> GenICam:
        if self.features is None:
            raise DriverError(f"camera {self.name}: not connected, no GenICam features")
        return self.features

    async def get_feature(self, name: str) -> int:
        """A feature's value (an enumeration's integer value: PixelFormat gives its
        PFNC code)."""
        if self.genapi is not None:
            return await self._in_genapi(self.genapi.get_int, name)
        register = self._resolver().register(name)
        return await self.read_register(register.address)

    async def set_feature(self, name: str, value: int | float | str) -> None:
        """Set by name; an enumeration takes its entry's name. GenApi checks the
        feature's limits and increment first (``GenICamError`` names them)."""
        if self.genapi is not None:
            await self._in_genapi(self.genapi.set, name, value)
            return
        features = self._resolver()
        if isinstance(value, str):
            entries = features.enum_entries(name)
            if value not in entries:
                raise GenICamError(f"{name} has no entry {value!r} (has {', '.join(entries)})")
            value = entries[value]
        if isinstance(value, float):  # a register of ours holds an integer
            raise GenICamError(f"{name}: the vsd resolver writes integers, not {value!r}")
        register = features.register(name)
        await self.write_register(register.address, value)

    async def command(self, name: str) -> None:
        if self.genapi is not None:
            await self._in_genapi(self.genapi.execute, name)
            return
        register, value = self._resolver().command(name)
        await self.write_register(register.address, value)

    async def _in_genapi(self, function: Callable[[*Ts], T], *args: *Ts) -> T:
        """GenApi blocks on its port: run it in a worker thread, one call at a time, while
        the loop answers the port's GVCP requests."""
        async with self._genapi_lock:
            return await asyncio.get_running_loop().run_in_executor(None, function, *args)

    def _blocking(self, coroutine: Coroutine[Any, Any, T], timeout: float = 10.0) -> T:
        """Run a GVCP coroutine on the driver's loop from GenApi's worker thread."""
        loop = self._loop
        if loop is None or threading.get_ident() == self._loop_thread:
            coroutine.close()
            where = "while not connected" if loop is None else "from the event loop thread"
            raise DriverError(f"camera {self.name}: GenApi port used {where}")
        return asyncio.run_coroutine_threadsafe(coroutine, loop).result(timeout)

    def _load_features(self, xml: str) -> None:
        """The hand-written resolver always (it is the fallback); GenApi on top where the
        package loads the file (a file GenApi refuses is said in ``feature_source``)."""
        self.features = GenICam(xml)
        self.genapi, self.feature_source = None, "vsd resolver (genicam not installed)"
        if not genapi.available():
            return
        read, write = genapi.register_io(
            lambda a: self._blocking(self.read_register(a)),
            lambda a, v: self._blocking(self.write_register(a, v)),
            lambda a, n: self._blocking(self.read_memory(a, n)),
            lambda a, d: self._blocking(self.write_memory(a, d)),
        )
        try:
            self.genapi = genapi.Features(xml, read, write)
            self.feature_source = "GenApi"
        except GenICamError as exc:
            self.feature_source = f"vsd resolver ({exc})"

    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(self.host, self.port, family=socket.AF_INET)
        self._address = str(infos[0][4][0])  # AF_INET: (host, port)
        transport, self._control = await loop.create_datagram_endpoint(
            _Control, remote_addr=(self._address, self.port)
        )
        # the stream goes to the interface the kernel routes to the camera through,
        # unless the configuration names one
        self._stream_address = self.local_address or transport.get_extra_info("sockname")[0]
        self.model = (await self.read_memory(gvcp.MODEL, 32)).split(b"\0")[0].decode("latin-1")
        url = (await self.read_memory(gvcp.FIRST_URL, 512)).split(b"\0")[0].decode("latin-1")
        name, address, size = parse_url(url)
        if size > MAX_XML:
            raise GenICamError(f"the camera announces a GenICam file of {size} bytes")
        self._loop, self._loop_thread = loop, threading.get_ident()
        xml = unpack(name, await self.read_memory(address, size))
        # GenApi tries the file in a child process first: not on the loop's thread
        await loop.run_in_executor(None, self._load_features, xml)
        try:
            await self.write_register(gvcp.CCP, 2)  # take control
        except gvcp.GvcpStatusError as exc:
            if exc.status != gvcp.ACCESS_DENIED:
                raise
            raise gvcp.GvcpStatusError(
                exc.status,
                f"camera {self._address}: another application has control (CCP)",
            ) from None
        timeout_ms = await self.read_register(gvcp.HEARTBEAT_TIMEOUT)
        self._heartbeat = asyncio.create_task(self._beat(max(timeout_ms, 200) / 2000))
        high = await self.read_register(gvcp.TICK_HIGH)
        low = await self.read_register(gvcp.TICK_LOW)
        self.tick_frequency = float((high << 32) | low) or 1.0
        self._find_latch()
        for _ in range(LATCH_FIRST):
            await self._latch_once()
        capability = await self.read_register(gvcp.GVCP_CAPABILITY)
        stream_socket = self._open_stream()
        await self.write_register(gvcp.SCPS0, self.packet_size)
        await self.write_register(gvcp.SCP0, stream_socket.getsockname()[1])
        ip = struct.unpack(">I", socket.inet_aton(self._stream_address))[0]
        await self.write_register(gvcp.SCDA0, ip)
        await self._configure()
        self._start_receiver(loop, stream_socket, resend=bool(capability & gvcp.CAPABILITY_RESEND))
        await self.command("AcquisitionStart")

    async def _configure(self) -> None:
        """Set what the configuration asks for, then read back what the camera will send:
        frames in any other format or size are refused."""
        if self.trigger_mode == "software":  # a frame per TriggerSoftware (SFNC)
            if self.genapi is not None and self.genapi.has("TriggerSelector"):
                await self.set_feature("TriggerSelector", "FrameStart")
            await self.set_feature("TriggerMode", "On")
            await self.set_feature("TriggerSource", "Software")
        if self.pixel_format:
            await self.set_feature("PixelFormat", self.pixel_format)
        if self.width:
            await self.set_feature("Width", self.width)
        if self.height:
            await self.set_feature("Height", self.height)
        code = await self.get_feature("PixelFormat")
        if code not in pixels.FORMATS:
            raise DriverError(
                f"camera {self._address} sends pixel format {code:#010x}; vsd decodes "
                f"{', '.join(pixels.BY_NAME)} (set pixel_format)"
            )
        self.expect = gvsp.Expect(
            code, await self.get_feature("Width"), await self.get_feature("Height")
        )

    # the timestamp latch ----------------------------------------------------------------
    def timestamp_report(self) -> dict[str, object]:
        """How this camera's frames are put on our clock, for reports: the latch feature
        used (None: by their arrivals alone, ``note`` says why), the width of the bound the
        kept round trips give now (s; None without one) and the latch counts."""
        bound = self.clock.bound(time.monotonic())
        return {
            "latch": None if self.latch is None else self.latch.feature,
            "note": self.latch_note,
            "bound_s": None if bound is None else bound[1] - bound[0],
            **self.latch_counts,
            "kept": self.clock.kept,
        }

    def latch_warning(self) -> str | None:
        """What to look at when the camera announces a timestamp latch but refused it."""
        if "refused" not in self.latch_note:
            return None
        return f"{self.latch_note}: its frames are stamped by their arrivals alone"

    def _find_latch(self) -> None:
        self.latch, self.latch_note = None, ""
        if self.tick_frequency <= 1.0:
            self.latch_note = "the camera reports no timestamp tick frequency"
            return
        self.latch = timestamp.find(self._resolver())
        if self.latch is None:
            self.latch_note = "the camera's XML has no timestamp latch"

    async def latch_timestamp(self) -> tuple[float, float, int]:
        """Latch the camera's timestamp counter and read it: (our time right before the
        latch was sent, our time its acknowledgement came, the ticks latched)."""
        latch = self.latch
        if latch is None:
            raise DriverError(f"camera {self.name}: no timestamp latch ({self.latch_note})")
        link, answered = self._link(), list[float]()
        sent = time.monotonic()
        await link.request(
            gvcp.WRITEREG,
            gvcp.writereg([(latch.register, latch.value)]),
            what=f"{latch.feature} (WRITEREG {latch.register:#x})",
            answered=answered,
        )
        if latch.words:
            addresses = range(latch.address, latch.address + latch.length, 4)
            ack = await link.request(
                gvcp.READREG, gvcp.readreg(addresses), what=f"READREG {latch.address:#x}"
            )
            payload = ack.payload
        else:
            payload = await self.read_memory(latch.address, latch.length)
        return sent, answered[0], gvcp.ticks(payload, latch.length, latch.big_endian)

    async def _latch_once(self) -> None:
        """One latch for the sample clock. A camera that refuses it (a status, an answer
        that is not a timestamp) is not latched again on this connection; one that does not
        answer is asked again next time (the heartbeat watches the link)."""
        if self.latch is None:
            return
        try:
            sent, received, ticks = await self.latch_timestamp()
        except (gvcp.GvcpStatusError, gvcp.GvcpFormatError) as exc:
            self.latch, self.latch_note = None, f"the camera refused the timestamp latch: {exc}"
            self.counters.last_error = self.latch_note
            self._log_once(
                "latch refused", exc, "timestamp latch refused, frames stamped by arrival"
            )
            return
        except DriverError:
            self.latch_counts["unanswered"] += 1
            return
        self.latch_counts["latched"] += 1
        self.clock.observe(sent, received, ticks / self.tick_frequency)

    async def _keep_latching(self) -> None:
        while self.latch is not None:
            await asyncio.sleep(LATCH_PERIOD)
            await self._latch_once()
        await asyncio.Event().wait()  # no latch: nothing to do until the stream ends

    async def _beat(self, period: float) -> None:
        while True:
            await asyncio.sleep(period)
            await self.read_register(gvcp.CCP)

    # stream -----------------------------------------------------------------------------
    def buffer_warning(self) -> str | None:
        """What to do when the kernel granted the stream socket less than it asked for."""
        if not self.receive_buffer or self.receive_buffer >= RECEIVE_BUFFER:
            return None
        return (
            f"stream receive buffer {self.receive_buffer // 1024} KiB, wanted "
            f"{RECEIVE_BUFFER // 1024} KiB: raise net.core.rmem_max (etc/sysctl.d/60-vsd.conf)"
        )

    def _open_stream(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        # the kernel caps it at net.core.rmem_max (and reports double what it granted):
        # a small buffer loses packets at line rate, so say so where an engineer looks
        self.receive_buffer = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
        warning = self.buffer_warning()
        if warning:
            self.counters.last_error = warning
        sock.bind((self._stream_address, 0))
        sock.setblocking(False)  # the receive thread polls, then drains a burst
        self._stream_socket = sock
        return sock

    def _assembler(self, resend: bool) -> gvsp.FrameAssembler:
        """Room for every block that can be open within the frame timeout at the
        configured rate (an older one evicted early would be lost while its resend is
        still on the way), within a memory budget."""
        e = self.expect
        if e.pixel_format is None or e.width is None or e.height is None:
            raise DriverError(f"camera {self.name}: format and size not read from the camera")
        payload = pixels.pixel_format(e.pixel_format).payload_size(e.width, e.height)
        in_flight = math.ceil(self.rate * self.frame_timeout) + 2
        return gvsp.FrameAssembler(
            self.packet_size,
            self.frame_timeout,
            resend=resend,
            max_blocks=max(MIN_OPEN, min(in_flight, OPEN_BUDGET // max(payload, 1))),
            max_payload=payload,
            expect=e,
        )

    def _start_receiver(
        self, loop: asyncio.AbstractEventLoop, sock: socket.socket, resend: bool
    ) -> None:
        assembler = self._assembler(resend)
        # an event per connection: a thread of the last one that outlived its join (a busy
        # machine) must not be kept going by this one's
        self._running = running = threading.Event()
        running.set()
        self._receiver = threading.Thread(
            target=self._receive,
            args=(loop, sock, assembler, running),
            name=f"gvsp-{self.name}",
            daemon=True,
        )
        self._receiver.start()

    def _receive(
        self,
        loop: asyncio.AbstractEventLoop,
        sock: socket.socket,
        assembler: gvsp.FrameAssembler,
        running: threading.Event,
    ) -> None:
        """The receive thread: packets into frames; complete frames go to the loop."""
        resend = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        buffer = bytearray(65536)
        view = memoryview(buffer)
        counts, camera = self.stream, self._address
        base = {name: getattr(counts, name) for name in _ASSEMBLER_COUNTS}
        malformed = counts.malformed
        polled = 0.0
        poller = select.poll()
        poller.register(sock, select.POLLIN)
        try:
            while running.is_set():
                events: list[gvsp.Event] = []
                if poller.poll(WAKE_MS):
                    # a burst: read what is there without a poll per datagram (one
                    # arrival time for the burst: its packets came within a millisecond)
                    arrived = time.monotonic()
                    for _ in range(DRAIN):
                        try:
                            n, (sender, _) = sock.recvfrom_into(buffer)
                        except BlockingIOError:
                            break
                        if sender != camera:
                            counts.foreign += 1
                            continue
                        events += assembler.feed_view(view, n, arrived)
                now = time.monotonic()
                if now - polled > POLL_PERIOD:  # time-outs and resends: not per packet
                    polled = now
                    events += assembler.poll(now)
                if events and self._events(loop, events, resend):
                    break  # the loop is gone: nobody to hand frames to
                if events:
                    for name in _ASSEMBLER_COUNTS:
                        setattr(counts, name, base[name] + getattr(assembler, name))
                counts.malformed = malformed + assembler.malformed
        except OSError:
            pass  # the socket was closed under us: the connection is going away
        finally:
            assembler.flush()  # frames on their way: counted as cut off, not lost
            for name in _ASSEMBLER_COUNTS:
                setattr(counts, name, base[name] + getattr(assembler, name))
            resend.close()

    def _events(
        self, loop: asyncio.AbstractEventLoop, events: list[gvsp.Event], resend: socket.socket
    ) -> bool:
        """Act on the assembler's events; True when the loop has closed (the driver
        stopped while this thread was still on its way out)."""
        for event in events:
            if isinstance(event, gvsp.Frame):
                try:
                    loop.call_soon_threadsafe(self._frame, event)
                except RuntimeError:  # the loop is closed
                    return True
            elif isinstance(event, gvsp.Resend):
                self.stream.resend_requests += 1
                packet = gvcp.encode_command(
                    gvcp.PACKETRESEND,
                    1,
                    gvcp.packetresend(0, event.block_id, event.first, event.last),
                    0,
                )
                with contextlib.suppress(OSError):
                    resend.sendto(packet, (self._address, self.port))
            else:  # Incomplete or Dropped: a frame that will not come
                self.counters.lost += event.count if isinstance(event, gvsp.Dropped) else 1
                if isinstance(event, gvsp.Dropped) and "refused" in event.reason:
                    self.counters.last_error = event.reason
        return False

    def _frame(self, frame: gvsp.Frame) -> None:
        device_time = frame.timestamp / self.tick_frequency
        received = frame.received
        if self.tick_frequency > 1.0:  # the camera told its tick rate: its timestamps count
            # the exposure on our clock (drivers/sensor.py), not when the last packet came
            received = float(self.clock.stamp(np.array([device_time]), received)[0])
        sample = Sample(
            self.name,
            received,
            frame.image,
            device_time=device_time,
            counter=frame.block_id,
        )
        self.publish(sample)
        if self._awaited_frame is not None and not self._awaited_frame.done():
            self._awaited_frame.set_result(sample)

    async def trigger(self, timeout: float = 1.0) -> Sample:
        """With ``trigger="software"``: expose a frame now (TriggerSoftware) and return it.
        Nothing else is triggered meanwhile, so the frame that comes is this one: a
        synchronous measurement gets a frame exposed after the robot stopped."""
        if self.trigger_mode != "software":
            raise DriverError(f"camera {self.name}: trigger() needs trigger: software")
        if self._control is None or (self.genapi is None and self.features is None):
            raise DriverError(f"camera {self.name}: not connected, no frame to trigger")
        async with self._trigger_lock:
            self._awaited_frame = asyncio.get_running_loop().create_future()
            try:
                await self.command("TriggerSoftware")
                frame = await asyncio.wait_for(self._awaited_frame, timeout)
                cancel_if_asked()  # a frame as the task was cancelled: the cancel stands
                return frame
            except TimeoutError:
                raise DriverError(
                    f"camera {self.name}: no complete frame {timeout:g} s after TriggerSoftware"
                ) from None
            finally:
                self._awaited_frame = None

    async def _keep_triggering(self) -> None:
        """In software-trigger mode, trigger at the configured rate between measurements,
        so the stream's health is watched as in free run (a lost frame is counted, not an
        error; three in a row are)."""
        misses = 0
        while True:
            await asyncio.sleep(1 / self.rate)
            try:
                await self.trigger(timeout=max(0.5, 3 / self.rate))
                misses = 0
            except DriverError:
                misses += 1
                if misses >= 3:
                    raise

    async def _stream(self) -> None:
        # both end only with an error: the camera stopped answering (or, triggered, sending)
        if self._heartbeat is None:
            raise DriverError(f"camera {self.name}: not connected, no heartbeat")
        tasks = [self._heartbeat, asyncio.create_task(self._keep_latching())]
        if self.trigger_mode == "software":
            tasks.append(asyncio.create_task(self._keep_triggering()))
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                task.result()
        finally:
            for task in tasks[1:]:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task

    async def _disconnect(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            with contextlib.suppress(asyncio.CancelledError, DriverError, Exception):
                await self._heartbeat
            self._heartbeat = None
        if self._control is not None and self._control.transport is not None:
            with contextlib.suppress(DriverError, gvcp.GvcpStatusError, Exception):
                await asyncio.wait_for(self.command("AcquisitionStop"), 1.0)
                await asyncio.wait_for(self.write_register(gvcp.CCP, 0), 1.0)  # release
            self._control.transport.close()
            self._control = None
        self._running.clear()
        if self._receiver is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._receiver.join, 1.0)
            self._receiver = None
        if self._stream_socket is not None:
            self._stream_socket.close()
            self._stream_socket = None
