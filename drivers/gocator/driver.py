"""The Gocator driver: control and data channels over asyncio TCP.

Connect both channels, check the protocol version, Start, then read message groups from the
data channel: each profile is paired with the stamp before it (the sensor's µs timestamp
and frame index; a jump in the frame index counts the profiles that were lost). A ping on
the control channel keeps it alive (the sensor drops a silent client). Garbage on the data
channel is skipped up to the next message and counted; any other error (a bad control
reply, a channel that closes) ends the connection, and the base class reconnects with
backoff.

While the cell waits for a job (``pace(False)``) the data channel is read at the ticks of
``IDLE_PAUSE`` on the loop's clock (the optoNCDT's idle reads and the job loop's idle looks
come at the same ticks: one wake-up for all) instead of as each profile arrives: the
transport stops reading in between (the profiles wait in the socket, the loop is not woken
for each), and of each such read only the newest profile is published — the older ones
waited, so the read's time is not theirs. Their frames still count (none is lost). While a
read waits for its tick, the profiles waiting in the socket count as heard (``_silent``), so
a pause as long as the stale time does not make a streaming sensor look stale however late
the loop runs the tick, and one that stopped is stale its stale time after its last
profile, read or waiting. A job reads at once again.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct

import numpy as np

from drivers.gocator import protocol as g
from drivers.sensor import (
    DriverError,
    Sample,
    SensorDriver,
    TickPause,
    bytes_waiting,
    cancel_if_asked,
)

IDLE_PAUSE = 0.1  # s between data-channel reads while the cell waits (their ticks' period)


class GocatorDriver(SensorDriver):
    kind = "gocator"

    def __init__(
        self,
        name: str,
        host: str,
        *,
        control_port: int = g.CONTROL_PORT,
        data_port: int = g.DATA_PORT,
        rate: float = 500.0,
        ping_interval: float = 1.0,
        reply_timeout: float = 2.0,
        **kw,
    ):
        super().__init__(name, rate, **kw)
        self.host, self.control_port, self.data_port = host, control_port, data_port
        self.ping_interval, self.reply_timeout = ping_interval, reply_timeout
        self.version: tuple[int, int] | None = None
        self._control = self._data = None
        self._replies = g.ControlParser()
        self._last_frame: int | None = None
        self._pause = 0.0  # s between data reads (0: read as profiles arrive)
        self._resting = TickPause()  # an idle read waiting for its tick
        self._data_fd: int | None = None  # the data socket, while connected
        self._group = 0  # bytes a profile takes on the data channel, its stamp included
        self._room = 0  # bytes the data socket's receive buffer holds (0: unknown)

    def pace(self, working: bool) -> None:
        self._pause = 0.0 if working else IDLE_PAUSE
        if working:
            self._resting.end()  # a job wants its profiles now

    def _silent(self) -> float:
        """Seconds without a profile. While an idle read waits for its tick, the profiles
        waiting in the data socket (as many as their bytes make whole profiles of the last
        read's size) were measured after the last one read, one a period: a streaming
        sensor is not silent however late the tick, one that stopped is silent since its
        last profile, read or waiting (as a read at once would tell)."""
        silent = super()._silent()
        resting = self._resting.waiting and self._data_fd is not None and self._group
        if silent > self.stale_after and resting:
            waiting = bytes_waiting(self._data_fd) // self._group
            silent = max(0.0, silent - waiting / self.rate)
        return silent

    async def _connect(self) -> None:
        self._control = await asyncio.wait_for(
            asyncio.open_connection(self.host, self.control_port), self.reply_timeout
        )
        self._data = await asyncio.wait_for(
            asyncio.open_connection(self.host, self.data_port), self.reply_timeout
        )
        data_socket = self._data[1].get_extra_info("socket")
        self._data_fd = data_socket.fileno()
        self._room = data_socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self._replies, self._last_frame, self._group = g.ControlParser(), None, 0
        version = await self._command("protocol_version")
        if len(version.data) < 2:
            raise DriverError(f"sensor {self.name}: no protocol version in the reply")
        self.version = (version.data[0], version.data[1])
        await self._command("start")

    async def _command(self, name: str, payload: bytes = b"") -> g.Reply:
        reader, writer = self._control
        writer.write(g.command(name, payload))
        await writer.drain()
        while True:
            data = await asyncio.wait_for(reader.read(65536), self.reply_timeout)
            cancel_if_asked()  # a reply as the task was cancelled: 3.11's wait_for drops the cancel
            if not data:
                raise DriverError(f"sensor {self.name}: the control channel closed")
            skipped = self._replies.skipped
            replies = self._replies.replies(data)
            if self._replies.skipped > skipped:  # a request/reply channel has no room for garbage
                raise DriverError(
                    f"sensor {self.name}: control channel: {self._replies.last_error}"
                )
            if replies:
                reply = replies[-1]
                if reply.code != g.COMMANDS[name]:
                    raise DriverError(f"sensor {self.name}: reply {reply.code:#x} to {name}")
                if not reply.ok:
                    raise DriverError(f"sensor {self.name}: {name} refused: {reply.reason}")
                return reply

    async def _stream(self) -> None:
        keepalive = asyncio.create_task(self._keep_alive())
        try:
            await self._receive()
        finally:
            keepalive.cancel()
            with contextlib.suppress(asyncio.CancelledError, DriverError, OSError, TimeoutError):
                await keepalive

    async def _keep_alive(self) -> None:
        timeout_us = int(self.ping_interval * 3 * 1e6)
        while True:
            await asyncio.sleep(self.ping_interval)
            await self._command("ping", struct.pack("<Q", timeout_us))

    async def _receive(self) -> None:
        reader, writer = self._data
        parser = g.DataParser()
        stamp: g.Stamp | None = None
        loop = asyncio.get_running_loop()
        waited = False  # the last read came after a pause: its older profiles waited
        while True:
            data = await reader.read(1 << 20)
            if not data:
                raise DriverError(f"sensor {self.name}: the data channel closed")
            received = loop.time()
            errors = parser.errors
            messages = parser.messages(data)
            if parser.errors > errors:  # skipped up to the next message: counted, streaming on
                self.counters.framing_errors += parser.errors - errors
                self.counters.last_error = f"data channel: {parser.last_error}"
            profiles: list[tuple[g.Stamp, g.Profile]] = []
            for message in messages:
                if isinstance(message, g.Stamp):
                    stamp = message
                elif isinstance(message, g.Profile) and stamp is not None:
                    self._count_gap(stamp.frame)
                    profiles.append((stamp, message))
                    stamp = None
            # when the sensor measured each, on our clock (drivers/sensor.py): every profile
            # of the read tells the clock, even those an idle read does not publish
            device_times = np.array([frame.timestamp_us / 1e6 for frame, _ in profiles])
            measured = self.clock.stamp(device_times, received)
            chosen = range(len(profiles))[-1:] if waited else range(len(profiles))
            for k in chosen:
                frame, profile = profiles[k]
                self.publish(
                    Sample(
                        self.name,
                        float(measured[k]),
                        (profile.x, profile.z),
                        device_time=float(device_times[k]),
                        counter=frame.frame,
                    )
                )
            if profiles:  # a profile's bytes, its stamp's included (a part of one's, too)
                self._group = len(data) // len(profiles)
            waited = self._pause > 0 and not reader.at_eof()
            if waited:  # idle: let the profiles wait in the socket, unread
                writer.transport.pause_reading()
                try:
                    await self._resting.until_tick(self.idle_pause())  # or a job's pace
                finally:
                    writer.transport.resume_reading()

    def idle_pause(self) -> float:
        """The idle reads' period: ``IDLE_PAUSE``, but never so long that the profiles
        waiting would fill half the data socket's receive buffer (a fast sensor's data
        would stall on the wire and frames be lost)."""
        if not (self._group and self._room):
            return self._pause
        return min(self._pause, self._room / 2 / (self._group * self.rate))

    def _count_gap(self, frame: int) -> None:
        if self._last_frame is not None and frame > self._last_frame + 1:
            self.counters.lost += frame - self._last_frame - 1
        self._last_frame = frame

    async def _disconnect(self) -> None:
        if self._control is not None:
            with contextlib.suppress(OSError, DriverError, TimeoutError, ConnectionError):
                await asyncio.wait_for(self._command("stop"), 0.5)
        for channel in (self._control, self._data):
            if channel is not None:
                channel[1].close()
                with contextlib.suppress(OSError, ConnectionError):
                    await channel[1].wait_closed()
        self._control = self._data = self._data_fd = None
