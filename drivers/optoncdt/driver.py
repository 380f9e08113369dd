"""The optoNCDT driver: configures RS422 output and the rate, then streams distances.

``model`` picks the family: ``ild1402`` (2-byte values, binary commands; also ILD1401 mode)
or ``ild1320`` (3-byte values, ASCII commands; also ILD1420). The port is opened with
``serial.serial_for_url`` in an executor, for this driver alone (an exclusive lock: a
second reader would split the bytes). A tty or pty is then read by the event loop
(``add_reader``), a URL port without a descriptor by a thread; either way at most every
``READ_AHEAD`` seconds, each read decoded (the decoder is sans-IO) and published as one
batch. The loop's reads come at the ticks of the read-ahead on the loop's clock: after a
read the next one waits for the next tick and then reads what came meanwhile, so five
sensors wake the loop once per tick together, not once per value or per sensor.

Time stamps: the stream carries no timestamp, but the sensor measures at its rate, so the
n-th value of a connection is n/rate after the first on the sensor's axis; a
``SampleClock`` ties that axis to ours by the least delayed reads (see drivers/sensor.py).
A read that a busy machine, a buffering USB adapter or a sensor that sends in bursts
delays does not make its values look younger than they are. A pause of more than ``GAP``
between reads beyond what the values account for (values lost, a silent sensor) starts
the axis afresh.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time

import numpy as np
import serial

from drivers.optoncdt import protocol as p
from drivers.sensor import (
    Batch,
    DriverError,
    SampleClock,
    SensorDriver,
    bytes_waiting,
    next_tick,
)
from drivers.serial_port import PortInUseError, open_exclusive

MODELS = ("ild1402", "ild1320")
READ_AHEAD = 0.004  # s of values a read waits for (the serial timeout caps the wait)
# the same while the cell waits for a job (pace): 25× fewer wake-ups. A read-ahead longer
# than the stale time does not make a streaming sensor look stale: between two reads the
# values waiting in the port count as heard (``_silent``)
IDLE_READ_AHEAD = 0.1
GAP = 0.1  # s between two reads that their values do not account for: the axis restarts
# s of reads whose least delayed one ties the axis to ours: long enough that a busy second
# still holds a prompt read (a sensor's crystal drifts 0.3 ms in it at 100 ppm)
WINDOW = 3.0


class OptoNcdtDriver(SensorDriver):
    kind = "optoncdt"
    read_in_loop = True  # a port with a descriptor is read by the event loop, not a thread

    def __init__(
        self,
        name: str,
        url: str,
        *,
        model: str = "ild1402",
        measuring_range: float = 50.0,
        start_of_range: float = 0.0,
        rate: float = 1500.0,
        baudrate: int = 115200,
        reply_timeout: float = 1.0,
        **kw,
    ):
        if model not in MODELS:
            raise ValueError(f"sensor {name!r}: model must be one of {MODELS}, not {model!r}")
        if model == "ild1402" and int(rate) not in p.SCANRATES_1402:
            raise ValueError(
                f"sensor {name!r}: an ILD1402 measures at one of "
                f"{sorted(p.SCANRATES_1402)} Hz, not {rate}"
            )
        if measuring_range <= 0:
            raise ValueError(f"sensor {name!r}: the measuring range must be > 0 mm")
        super().__init__(name, rate, **kw)
        self.url, self.model, self.measuring_range = url, model, measuring_range
        self.start_of_range = start_of_range  # added: distances from the sensor's front
        self.baudrate, self.reply_timeout = baudrate, reply_timeout
        self._serial = None
        self._reader: threading.Thread | None = None
        self._running = threading.Event()
        self._replies: asyncio.Queue = asyncio.Queue()
        self._decoder = None
        self._lock = threading.Lock()  # the decoder: fed by the reader, told of commands here
        self._closed: asyncio.Future | None = None  # set when the port goes away
        self._fd: int | None = None  # the port's descriptor while the loop reads it
        self._loop: asyncio.AbstractEventLoop | None = None
        self._rearm: asyncio.Handle | None = None  # the next tick's read
        self.info = ""
        self.clock = SampleClock(window=WINDOW, gap=GAP)
        self._count = 0  # values of this connection so far: the sensor's own time axis
        self._width = 2 if self.model == "ild1402" else 3  # bytes a value
        self.pace(True)  # until the daemon says the cell waits

    def pace(self, working: bool) -> None:
        """Idle, a read waits for IDLE_READ_AHEAD of values instead of READ_AHEAD: the
        values are time-stamped the same, only handed on later. Back to work, a read that
        waits for its tick is done at once."""
        self._read_ahead = READ_AHEAD if working else IDLE_READ_AHEAD
        # bytes a read waits for: that many seconds of values, at least one value
        self._read_size = max(1, int(self.rate * self._read_ahead)) * self._width
        if working and self._rearm is not None:  # a job wants its values now
            self._rearm.cancel()
            self._rearm = self._loop.call_soon(self._listen)

    # connection -----------------------------------------------------------------------
    async def _connect(self) -> None:
        loop = asyncio.get_running_loop()
        self._serial = await loop.run_in_executor(None, self._open)
        self._decoder = p.Ild1402Decoder() if self.model == "ild1402" else p.Ild1320Decoder()
        self._count = 0
        self._replies, self._closed = asyncio.Queue(), loop.create_future()
        self._fd = self._descriptor() if self.read_in_loop else None
        if self._fd is not None:  # a tty or pty: the loop itself waits for its bytes
            os.set_blocking(self._fd, False)
            self._loop = loop
            loop.add_reader(self._fd, self._readable)
        else:  # a URL port (socket://, rfc2217:// …): a thread blocks in its reads
            self._running.set()
            self._reader = threading.Thread(
                target=self._read_forever, args=(loop,), daemon=True, name=f"optoncdt-{self.name}"
            )
            self._reader.start()
        if self.model == "ild1402":
            self.info = (await self._command(p.ild1402_command("GET_INFO"))).decode("latin-1")
            await self._command(p.ild1402_command("SET_OUTPUT_CHANNEL", 1))  # RS422
            await self._command(p.ild1402_command("SET_SCANRATE", p.SCANRATES_1402[int(self.rate)]))
            await self._command(p.ild1402_command("DAT_OUT_ON"))
        else:
            self.info = (await self._command(p.ild1320_command("GETINFO"))).decode("latin-1")
            await self._command(p.ild1320_command(f"MEASRATE {self.rate / 1000:g}"))
            await self._command(p.ild1320_command("OUTPUT RS422"))

    def _open(self) -> serial.SerialBase:
        """The port, for this driver alone (``drivers.serial_port``: a second reader of a
        serial line splits its bytes); refused by name while another reader holds it."""
        try:
            port: serial.SerialBase = open_exclusive(
                self.url, baudrate=self.baudrate, timeout=0.02, write_timeout=1.0
            )
        except PortInUseError as exc:
            raise DriverError(f"sensor {self.name}: {exc}") from None
        return port

    async def _command(self, packet: bytes) -> bytes:
        if self.model == "ild1320":
            with self._lock:
                self._decoder.expect_reply()
        await asyncio.get_running_loop().run_in_executor(None, self._write, packet)
        try:
            reply = await asyncio.wait_for(self._replies.get(), self.reply_timeout)
        except TimeoutError:
            raise DriverError(f"sensor {self.name}: no answer to {packet[:24]!r}") from None
        if self.model == "ild1320" and reply.lstrip().startswith(b"E"):
            raise DriverError(f"sensor {self.name}: {reply.strip().decode('latin-1')}")
        return reply

    def _write(self, data: bytes) -> None:
        self._serial.write(data)
        self._serial.flush()

    async def _disconnect(self) -> None:
        self._stop_listening()
        self._running.clear()
        if self._reader is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._reader.join, 1.0)
            self._reader = None
        if self._serial is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                await asyncio.get_running_loop().run_in_executor(None, self._serial.close)
            self._serial = None

    def _silent(self) -> float:
        """Seconds without a value. While a read waits for its tick, the values waiting in
        the port were measured after the last one read, one per period: a streaming sensor
        is not silent however long the read-ahead, and one that stopped is silent since its
        last value, read or waiting (as a read at once would tell)."""
        silent = super()._silent()
        if silent > self.stale_after and self._rearm is not None and self._fd is not None:
            silent = max(0.0, silent - bytes_waiting(self._fd) // self._width / self.rate)
        return silent

    # streaming ------------------------------------------------------------------------
    def _descriptor(self) -> int | None:
        try:
            return self._serial.fileno()
        except (AttributeError, OSError, ValueError, serial.SerialException):
            return None

    def _readable(self) -> None:
        """The loop's reader: whatever arrived, decoded and published; then the next read
        waits for the next tick of ``_read_ahead`` on the loop's clock (``next_tick``), so
        that a streaming sensor wakes the loop once per read-ahead, not per byte, and the
        sensors read at one tick wake it once together."""
        if self._read():
            self._loop.remove_reader(self._fd)
            self._wait()

    def _read(self) -> bool:
        """One read of what arrived: True when there was some (False: nothing yet, or the
        device went away)."""
        try:
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return False
        except OSError:
            data = b""
        if not data:  # the device went away
            self._stop_listening()
            self._port_closed()
            return False
        self._arrived_in_loop(*self._decode(time.monotonic(), data))
        return True

    def _wait(self) -> None:
        now = self._loop.time()
        self._rearm = self._loop.call_at(next_tick(now, self._read_ahead), self._listen)

    def _listen(self) -> None:
        """The tick: read what came meanwhile at once (no loop iteration to learn that it
        is there), or listen until something comes. (Only the reader's call tells a device
        gone from one silent: a tty read without a wait returns nothing either way.)"""
        self._rearm = None
        if self._fd is None:
            return
        if bytes_waiting(self._fd) and self._read():
            self._wait()
        elif self._fd is not None:
            self._loop.add_reader(self._fd, self._readable)

    def _stop_listening(self) -> None:
        if self._rearm is not None:
            self._rearm.cancel()
            self._rearm = None
        if self._fd is not None:
            self._loop.remove_reader(self._fd)
            self._fd = None

    def _read_forever(self, loop) -> None:
        """The reader thread: bytes in, one decoded batch per read out to the loop."""
        while self._running.is_set():
            try:
                data = self._serial.read(self._read_size)
                if data and self._serial.in_waiting:  # and whatever came with it, so that
                    data += self._serial.read(self._serial.in_waiting)  # the stamps hold
            except (serial.SerialException, OSError, TypeError):
                loop.call_soon_threadsafe(self._port_closed)
                return
            if data:
                decoded = self._decode(time.monotonic(), data)
                loop.call_soon_threadsafe(self._arrived_in_loop, *decoded)

    def _decode(self, received: float, data: bytes) -> tuple:
        with self._lock:
            before = self._decoder.framing_errors
            values, replies = self._decoder.feed(data)
            framing = self._decoder.framing_errors - before
        return (self._batch(received, values) if values else None), replies, framing

    def _batch(self, received: float, values: list[int]) -> Batch:
        convert = p.ild1402_distances if self.model == "ild1402" else p.ild1320_distances
        distances, errors = convert(values, self.measuring_range)
        # on the sensor's axis (its cadence), tied to ours by the least delayed reads
        counts = self._count + np.arange(1, len(values) + 1)
        self._count += len(values)
        stamps = self.clock.stamp(counts / self.rate, received)
        return Batch(self.name, stamps, self.start_of_range + distances, errors)

    def _arrived_in_loop(self, batch: Batch | None, replies: list[bytes], framing: int) -> None:
        self.counters.framing_errors += framing
        for reply in replies:
            self._replies.put_nowait(reply)
        if batch is not None:
            self.publish_batch(batch)

    def _port_closed(self) -> None:
        if self._closed is not None and not self._closed.done():
            self._closed.set_result(None)

    async def _stream(self) -> None:
        await self._closed  # set when the port goes away
        raise DriverError(f"sensor {self.name}: the serial port closed")
