"""Sensor drivers never die: whatever a driver raises ends its connection, is counted by
kind and logged once, and is followed by a reconnect with back-off while health says why.
The devices are fakes on loopback TCP that misbehave in one way each."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
from typing import ClassVar

from drivers.gocator.driver import GocatorDriver
from drivers.sensor import DriverError, Health, Sample, SensorDriver


async def _server(handle):
    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


async def _close(*servers):
    for server in servers:
        server.close()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(server.wait_closed(), 2.0)


async def _run_for(driver: SensorDriver, seconds: float) -> tuple[bool, list]:
    """Run the driver; whether its task was still alive at the end, and its health over
    time."""
    task = asyncio.create_task(driver.run())
    health = []
    for _ in range(int(seconds / 0.05)):
        await asyncio.sleep(0.05)
        health.append((driver.health, driver.health_reason))
    alive = not task.done()
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return alive, health


def _warnings(caplog, text: str) -> list:
    return [r for r in caplog.records if r.levelno >= logging.WARNING and text in r.getMessage()]


async def _gocator_with_short_replies(seconds: float):
    """A Gocator whose control channel answers every command with a size field of 5."""
    writers = []

    async def control(reader, writer):
        writers.append(writer)
        with contextlib.suppress(ConnectionError):
            while data := await reader.read(65536):
                if len(data) >= 6:
                    (code,) = struct.unpack_from("<H", data, 4)
                    writer.write(struct.pack("<IHi", 5, code, 1))

    async def data(reader, writer):
        writers.append(writer)
        with contextlib.suppress(ConnectionError):
            await reader.read()

    control_server, control_port = await _server(control)
    data_server, data_port = await _server(data)
    driver = GocatorDriver(
        "g",
        "127.0.0.1",
        control_port=control_port,
        data_port=data_port,
        reply_timeout=0.5,
        backoff=(0.05, 0.1),
    )
    alive, health = await _run_for(driver, seconds)
    for writer in writers:
        writer.close()
    await _close(control_server, data_server)
    return driver, alive, health


def test_a_gocator_control_reply_with_size_5_is_a_failure_and_a_reconnect(caplog):
    caplog.set_level(logging.WARNING, "vsd.drivers")
    driver, alive, health = asyncio.run(_gocator_with_short_replies(0.8))
    c = driver.counters
    assert alive and c.reconnects >= 2 and sum(c.failures.values()) >= 2
    assert driver.health == Health.FAILED
    assert "size 5" in driver.health_reason and "control" in driver.health_reason
    assert all(h != Health.CONNECTING for h, _ in health[-5:])  # not stuck "connecting"
    assert len(_warnings(caplog, "size 5")) == 1  # logged once, counted every time


class _LineDriver(SensorDriver):
    """A minimal TCP driver with a bug: a line it cannot look up raises KeyError."""

    kind = "test-lines"
    UNITS: ClassVar[dict] = {b"mm": 1.0, b"cm": 10.0}

    def __init__(self, name, port, **kw):
        super().__init__(name, 100.0, **kw)
        self.port, self._channel = port, None

    async def _connect(self):
        self._channel = await asyncio.open_connection("127.0.0.1", self.port)

    async def _stream(self):
        reader, _ = self._channel
        while line := await reader.readline():
            number, unit = line.split()
            self.publish(Sample(self.name, 0.0, float(number) * self.UNITS[unit]))
        raise DriverError(f"sensor {self.name}: closed")

    async def _disconnect(self):
        if self._channel is not None:
            self._channel[1].close()
            with contextlib.suppress(OSError):
                await self._channel[1].wait_closed()
            self._channel = None


async def _lines(script, seconds: float, subscriber=None):
    """A device that sends ``script(connection_number)``'s bytes on each connection."""
    connections = []

    async def handle(reader, writer):
        connections.append(writer)
        writer.write(script(len(connections)))
        with contextlib.suppress(ConnectionError):
            await reader.read()
        writer.close()

    server, port = await _server(handle)
    driver = _LineDriver("lines", port, backoff=(0.05, 0.1))
    samples = []
    driver.subscribe(subscriber or samples.append)
    alive, health = await _run_for(driver, seconds)
    for writer in connections:
        writer.close()
    await _close(server)
    return driver, alive, health, samples, len(connections)


def test_an_unexpected_exception_type_is_counted_logged_once_and_reconnected(caplog):
    caplog.set_level(logging.WARNING, "vsd.drivers")
    driver, alive, _, samples, connections = asyncio.run(
        _lines(lambda n: b"1.5 mm\n2 furlong\n", 0.8)
    )
    c = driver.counters
    assert alive and connections >= 3 and c.failures["KeyError"] >= 2
    assert driver.health == Health.FAILED and "KeyError" in driver.health_reason
    assert "furlong" in c.last_error
    logged = _warnings(caplog, "KeyError")
    assert len(logged) == 1 and logged[0].exc_info is not None  # a bug: with its stack
    assert len(samples) >= 2  # every connection delivered its good line first


def test_streaming_again_once_the_device_is_fine():
    def script(n):  # garbage on the first two connections, then good lines
        return b"oops\n" if n <= 2 else b"".join(b"%d mm\n" % k for k in range(50))

    driver, alive, health, samples, _ = asyncio.run(_lines(script, 0.8))
    assert alive and driver.counters.failures == {"ValueError": 2}
    assert any(h == Health.FAILED and "ValueError" in why for h, why in health)
    assert Health.STREAMING in [h for h, _ in health[3:]]  # after two failures
    assert len(samples) == 50 and samples[49].value == 49.0


def test_a_subscriber_that_raises_does_not_stop_the_stream(caplog):
    caplog.set_level(logging.WARNING, "vsd.drivers")

    def broken(sample):
        raise ZeroDivisionError("a bug in a subscriber")

    driver, alive, _, _, connections = asyncio.run(
        _lines(lambda n: b"".join(b"%d mm\n" % k for k in range(20)), 0.4, subscriber=broken)
    )
    assert alive and connections == 1 and driver.counters.samples == 20
    assert driver.counters.subscriber_errors == 20
    assert len(_warnings(caplog, "a bug in a subscriber")) == 1


class _SwallowingDriver(SensorDriver):
    """A connect that turns a cancellation into an error, as Python 3.11's asyncio.wait_for
    can when the awaited operation ends at the same moment (the cancel is then lost)."""

    kind = "test-swallow"

    def __init__(self, name):
        super().__init__(name, 100.0, backoff=(5.0, 5.0))
        self.connecting = asyncio.Event()

    async def _connect(self):
        self.connecting.set()
        try:
            await asyncio.sleep(10)
        except asyncio.CancelledError:
            raise OSError("connection refused") from None

    async def _stream(self):
        await asyncio.sleep(10)

    async def _disconnect(self):
        pass


def test_a_driver_ends_on_cancel_even_when_its_connect_swallowed_the_cancellation():
    """The daemon's stop cancels every driver; a driver that went on reconnecting (its 5 s
    back-off) would hang the stop for good."""

    async def go():
        driver = _SwallowingDriver("swallow")
        task = asyncio.create_task(driver.run())
        await driver.connecting.wait()
        task.cancel()
        done, _ = await asyncio.wait({task}, timeout=2.0)
        if not done:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        return bool(done), task.cancelled()

    ended, cancelled = asyncio.run(go())
    assert ended and cancelled
