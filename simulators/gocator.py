"""A Gocator stand-in on loopback: control and data channels as asyncio servers, streaming
uniform profiles of a source (for example the cell physics stripe sensor) at the configured
rate once started, answering the control commands. Faults on request: lost frames (frame
index jumps), a data channel that drops, a control client that stops pinging is dropped,
profiles with a wrong size field.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.gocator import protocol as g

VERSION = (4, 1)


@dataclass
class Faults:
    lose_every: int = 0  # every n-th frame is not sent (its index is skipped)
    drop_data_after: int | None = None  # close the data connection after this many frames
    silent_until: float = 0.0  # monotonic time: no frames before it (a pulled cable)
    bad_size_every: int = 0  # every n-th profile's size field says 8 MiB (a corrupt header)


def resample(x, z, x_start: float, x_step: float, width: int) -> np.ndarray:
    """z on the uniform grid: the nearest spot within half a step, else NaN."""
    x, z = np.asarray(x, float), np.asarray(z, float)
    keep = np.isfinite(x) & np.isfinite(z)
    x, z = x[keep], z[keep]
    grid = x_start + np.arange(width) * x_step
    if not len(x):
        return np.full(width, np.nan)
    order = np.argsort(x)
    x, z = x[order], z[order]
    i = np.clip(np.searchsorted(x, grid), 1, len(x) - 1) if len(x) > 1 else np.zeros(width, int)
    left = np.maximum(i - 1, 0)
    nearest = np.where(np.abs(x[left] - grid) <= np.abs(x[i] - grid), left, i)
    return np.where(np.abs(x[nearest] - grid) <= x_step / 2, z[nearest], np.nan)


class GocatorSimulator:
    def __init__(
        self,
        source: Callable[[float], tuple],
        *,
        rate: float = 500.0,
        width: int = 1280,
        x_start: float = -32.0,
        x_step: float = 0.05,
        faults: Faults | None = None,
    ):
        self.source, self.rate, self.width = source, rate, width
        self.x_start, self.x_step = x_start, x_step
        self.faults = faults or Faults()
        self.running = False
        self.frame = 0
        self.sent = 0
        self.commands: list[int] = []
        self._servers: list[asyncio.base_events.Server] = []
        self._data_writers: list[asyncio.StreamWriter] = []
        self._tasks: set[asyncio.Task] = set()
        self._start = time.monotonic()
        self.control_port = self.data_port = 0

    async def start(self, host: str = "127.0.0.1") -> GocatorSimulator:
        control = await asyncio.start_server(self._control, host, 0)
        data = await asyncio.start_server(self._data, host, 0)
        self._servers = [control, data]
        self.control_port = control.sockets[0].getsockname()[1]
        self.data_port = data.sockets[0].getsockname()[1]
        self._spawn(self._stream())
        return self

    async def close(self) -> None:
        for server in self._servers:
            server.close()
        for writer in self._data_writers:
            writer.close()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await task
        for server in self._servers:
            # a client's connection the server still counts must not hang the shutdown
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 2.0)

    def _spawn(self, coroutine) -> None:
        task = asyncio.create_task(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # control channel -----------------------------------------------------------------
    async def _control(self, reader, writer) -> None:
        self._spawn(self._serve_control(reader, writer))

    async def _serve_control(self, reader, writer) -> None:
        parser = g.FrameParser(minimum=6, limit=65536)
        timeout: float | None = None
        try:
            while True:
                try:
                    data = await asyncio.wait_for(reader.read(65536), timeout)
                except TimeoutError:
                    break  # no ping in time: the sensor drops the client
                if not data:
                    break
                for frame in parser.feed(data):
                    _, code = struct.unpack_from("<IH", frame)
                    self.commands.append(code)
                    if code == g.COMMANDS["ping"] and len(frame) >= 14:
                        timeout = struct.unpack_from("<Q", frame, 6)[0] / 1e6
                    writer.write(self._answer(code))
                await writer.drain()
        except (ConnectionError, g.GocatorProtocolError):
            pass
        finally:
            writer.close()

    def _answer(self, code: int) -> bytes:
        c = g.COMMANDS
        if code == c["protocol_version"]:
            return g.reply(code, 1, bytes(VERSION))
        if code == c["start"]:
            self.running = True
            return g.reply(code)
        if code == c["stop"]:
            self.running = False
            return g.reply(code)
        if code == c["get_states"]:
            return g.reply(code, 1, struct.pack("<i", 1 if self.running else 0))
        if code == c["get_timestamp"]:
            return g.reply(code, 1, struct.pack("<Q", self._micros()))
        if code in (c["ping"], c["reset"], c["trigger"], c["get_encoder"]):
            return g.reply(code)
        return g.reply(code, -998)

    # data channel -------------------------------------------------------------------
    async def _data(self, reader, writer) -> None:
        self._data_writers.append(writer)

    def _micros(self) -> int:
        return int((time.monotonic() - self._start) * 1e6)

    async def _stream(self) -> None:
        period = 1.0 / self.rate
        next_time = time.monotonic()
        while True:
            next_time += period
            await asyncio.sleep(max(0.0, next_time - time.monotonic()))
            if next_time < time.monotonic() - 0.1:
                next_time = time.monotonic()  # fell far behind: do not burst
            if not self.running or not self._data_writers:
                continue
            self.frame += 1
            f = self.faults
            if (
                f.lose_every and self.frame % f.lose_every == 0
            ) or time.monotonic() < f.silent_until:
                continue
            # one moment for the profile and its stamp (rendering takes a while under load)
            moment = time.monotonic() - self._start
            # a source may tell when its profile was ready (monotonic): it may have waited
            x, z, *ready = self.source(moment)
            moment = ready[0] - self._start if ready else moment
            row = resample(x, z, self.x_start, self.x_step, self.width)
            profile = g.profile_message(self.x_start, self.x_step, row)
            if f.bad_size_every and self.frame % f.bad_size_every == 0:
                profile = struct.pack("<I", 8 << 20) + profile[4:]
            message = g.stamp_message(self.frame, int(moment * 1e6)) + profile
            for writer in list(self._data_writers):
                if writer.is_closing():
                    self._data_writers.remove(writer)
                    continue
                writer.write(message)
            self.sent += 1
            if f.drop_data_after is not None and self.sent == f.drop_data_after:
                for writer in self._data_writers:
                    writer.close()
                self._data_writers.clear()
