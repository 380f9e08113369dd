"""What every sensor driver shares: samples to subscribers, a health state, counters,
reconnecting with backoff, and a stale-stream watchdog; and the registry that maps the
``kind`` of the cell YAML to a driver class, imported only when used.

A driver subclass implements ``_connect`` (open and configure the device), ``_stream``
(deliver samples with ``self.publish`` until the connection ends) and ``_disconnect``.
Nothing here blocks the event loop.

Supervision: whatever a driver raises (a ``DriverError``, a parser's error, a bug's
``KeyError``) ends the connection, never ``run``. It is counted by kind
(``counters.failures``), logged the first time that kind occurs (with the traceback when
it is not a ``DriverError``, ``OSError`` or timeout: that one is a bug to fix), and followed
by a reconnect after a pause that grows while no sample arrives. Meanwhile ``health`` is
FAILED and ``health_reason`` says why. Only cancellation ends ``run``. A subscriber that
raises is counted and logged the same way; the stream goes on.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

REGISTRY = {
    "optoncdt": "drivers.optoncdt.driver:OptoNcdtDriver",
    "gocator": "drivers.gocator.driver:GocatorDriver",
    "gige": "drivers.gige.camera:GigECamera",
}

log = logging.getLogger("vsd.drivers")


class Health(StrEnum):
    CONNECTING = "connecting"
    STREAMING = "streaming"
    STALE = "stale"
    FAILED = "failed"


@dataclass(frozen=True)
class Sample:
    sensor: str
    received: float  # monotonic seconds when the value was (or would have been) received
    value: object  # a distance in mm (NaN when missing), a profile, an image
    error: str | None = None  # why the value is missing
    device_time: float | None = None  # the device's own timestamp, where it has one
    counter: int | None = None  # the device's frame/sample counter, where it has one


@dataclass
class SensorCounters:
    samples: int = 0
    missing: int = 0  # samples carrying a device error code
    framing_errors: int = 0
    reconnects: int = 0
    lost: int = 0  # frames the device counted but we never got
    last_error: str = ""
    errors: dict = field(default_factory=dict)  # device error reason → count
    failures: dict = field(default_factory=dict)  # exception kind that ended a connection → count
    subscriber_errors: int = 0  # a subscriber raised (its bug; the stream went on)


class DriverError(RuntimeError):
    """The device cannot be used (no answer to configuration, unknown model …)."""


# failures a device or a network causes; anything else is a bug and is logged with its stack
_EXPECTED = (DriverError, OSError, TimeoutError)


def describe(exc: BaseException) -> str:
    """An exception as one line that names it: a DriverError's text says enough itself."""
    text = str(exc)
    if isinstance(exc, DriverError) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class SensorDriver:
    kind = "sensor"

    def __init__(
        self,
        name: str,
        rate: float,
        *,
        stale_after_periods: float = 20.0,
        backoff: tuple = (0.2, 5.0),
    ):
        if rate <= 0:
            raise ValueError(f"sensor {name!r}: the expected rate must be > 0 Hz")
        self.name, self.rate = name, rate
        # a stream is stale after this many periods without a sample, but never sooner than
        # 0.1 s: a busy machine delays reads by tens of milliseconds without anything wrong
        self.stale_after = max(stale_after_periods / rate, 0.1)
        self.backoff = backoff
        self.health = Health.CONNECTING
        self.health_reason = ""  # why health is not STREAMING ("" while it is)
        self.counters = SensorCounters()
        self.last_sample: Sample | None = None
        self._subscribers: list[Callable[[Sample], None]] = []
        self._last_time = -float("inf")
        self._logged: set[str] = set()  # kinds of failure already logged once

    def subscribe(self, callback: Callable[[Sample], None]) -> None:
        self._subscribers.append(callback)

    def publish(self, sample: Sample) -> None:
        self.counters.samples += 1
        if sample.error is not None:
            self.counters.missing += 1
            self.counters.errors[sample.error] = self.counters.errors.get(sample.error, 0) + 1
        self.last_sample = sample
        self._last_time = time.monotonic()
        if self.health != Health.STREAMING:
            self.health, self.health_reason = Health.STREAMING, ""
        for callback in self._subscribers:
            try:
                callback(sample)
            except Exception as exc:
                self.counters.subscriber_errors += 1
                self._log_once(f"subscriber {type(exc).__name__}", exc, "a subscriber failed")

    async def run(self) -> None:
        """Connect, stream, and on any failure reconnect with growing pauses, until
        cancelled."""
        pause = self.backoff[0]
        watchdog = asyncio.create_task(self._watch())
        try:
            while True:
                if self.health != Health.FAILED:  # FAILED stays until a sample arrives
                    self.health = Health.CONNECTING
                samples = self.counters.samples
                try:
                    await self._connect()
                    await self._stream()
                    raise DriverError(f"sensor {self.name}: the stream ended")
                except Exception as exc:
                    self._failed(exc)
                finally:
                    await self._disconnect_quietly()
                if self.counters.samples > samples:  # it streamed: retry soon
                    pause = self.backoff[0]
                self.counters.reconnects += 1
                await asyncio.sleep(pause)
                pause = min(pause * 2, self.backoff[1])
        finally:
            watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watchdog

    def _failed(self, exc: Exception) -> None:
        kind = type(exc).__name__
        self.counters.failures[kind] = self.counters.failures.get(kind, 0) + 1
        self.counters.last_error = self.health_reason = describe(exc)
        self.health = Health.FAILED
        self._log_once(kind, exc, "sensor connection failed, reconnecting with back-off")

    async def _disconnect_quietly(self) -> None:
        try:
            await self._disconnect()
        except Exception as exc:  # a half-open device must not stop the reconnecting
            kind = f"disconnect {type(exc).__name__}"
            self.counters.failures[kind] = self.counters.failures.get(kind, 0) + 1
            self._log_once(kind, exc, "sensor disconnect failed")

    def _log_once(self, kind: str, exc: Exception, event: str) -> None:
        """The first failure of each kind is logged; the rest are only counted."""
        if kind in self._logged:
            return
        self._logged.add(kind)
        log.warning(
            "%s: sensor %s: %s (further %s are counted, not logged)",
            event,
            self.name,
            describe(exc),
            kind,
            exc_info=None if isinstance(exc, _EXPECTED) else exc,
        )

    async def _watch(self) -> None:
        while True:
            await asyncio.sleep(self.stale_after / 4)
            silent = time.monotonic() - self._last_time
            if self.health == Health.STREAMING and silent > self.stale_after:
                self.health = Health.STALE
                self.health_reason = f"no sample for {silent:.2f} s"

    async def _connect(self) -> None:
        raise NotImplementedError

    async def _stream(self) -> None:
        raise NotImplementedError

    async def _disconnect(self) -> None:
        pass


def driver_class(kind: str) -> type[SensorDriver]:
    """The driver for a YAML ``kind``, imported on first use."""
    try:
        module, _, name = REGISTRY[kind].partition(":")
    except KeyError:
        raise KeyError(
            f"unknown sensor kind {kind!r}; known: {', '.join(sorted(REGISTRY))}"
        ) from None
    return getattr(importlib.import_module(module), name)
