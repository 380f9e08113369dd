"""What every sensor driver shares: samples to subscribers, a health state, counters,
reconnecting with backoff, and stale-stream detection; and the registry that maps the
``kind`` of the cell YAML to a driver class, imported only when used.

A driver subclass implements ``_connect`` (open and configure the device), ``_stream``
(deliver samples with ``self.publish`` until the connection ends) and ``_disconnect``.
Nothing here blocks the event loop. A driver whose reads bring many scalar values at once
publishes them as one ``Batch`` (``publish_batch``): a subscriber that asks for batches
(``subscribe(callback, batches=True)``, the signal hub) handles them with array operations;
any other subscriber still gets one ``Sample`` per value.

Time stamps (``SampleClock``): a sample's ``received`` is the best estimate of when the
device had it ready, not when our read returned. A device's samples lie on a time axis of
its own — its timestamp (Gocator, GigE) or its cadence (the n-th value of a serial stream
at a known rate comes n/rate after the first) — and reach us after a delay that load,
buffering and bursts can only lengthen. The least delayed arrivals of the last seconds tie
that axis to ours; every sample is stamped on it. A device that can tell its time when
asked (a GigE camera's timestamp latch) bounds that tie directly: a round trip that read the
device's time puts the offset between the two clocks inside an interval as wide as the
round trip, whatever the samples' own delays (``SampleClock.observe``).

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
import fcntl
import importlib
import logging
import math
import struct
import termios
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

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


@dataclass(frozen=True)
class Batch:
    """Scalar values of one sensor that arrived together, oldest first."""

    sensor: str
    received: np.ndarray  # monotonic seconds, one per value (as in ``Sample``)
    values: np.ndarray  # mm; NaN where missing
    errors: dict[str, np.ndarray] = field(default_factory=dict)  # reason → indices it made missing

    def __len__(self) -> int:
        return len(self.values)

    def reason_at(self, index: int) -> str | None:
        return next((why for why, at in self.errors.items() if index in at), None)

    def last_reason(self) -> str | None:
        """The reason of the newest missing value."""
        newest = {int(at[-1]): why for why, at in self.errors.items() if len(at)}
        return newest[max(newest)] if newest else None

    def samples(self) -> list[Sample]:
        reasons = {int(k): why for why, at in self.errors.items() for k in at}
        return [
            Sample(self.sensor, t, v, reasons.get(k))
            for k, (t, v) in enumerate(
                zip(self.received.tolist(), self.values.tolist(), strict=True)
            )
        ]


DRIFT = 200e-6  # the most a device's clock and ours drift apart: ±100 ppm crystals, NTP slews


class SampleClock:
    """When a device had each sample ready, on our monotonic clock.

    ``stamp(device_times, arrival)``: the device times (s, on the device's own axis, oldest
    first) of the samples of one read, and when that read returned. Each arrival is the
    newest sample's device time plus a delay: a fixed least part (the wire, the device's
    output) and whatever a busy machine, a buffering adapter or a sensor that sends in
    bursts adds — never less than the least part. So the lowest ``arrival − device time``
    of the last ``window`` seconds (the lower envelope) is the offset from the device's
    axis to ours, and a sample's stamp is its device time plus that offset: the time it
    would have arrived with the least delay seen. A stamp is never later than the arrival
    that brought it, and stamps never go backwards.

    The envelope only sees the offset if some arrival of the window came with the least
    delay. A device that answers "what is your time now" does better (``observe``): a
    round trip sent at ``sent`` and answered at ``received`` (our clock) that read the
    device time ``d`` puts the offset in ``[sent − d, received − d]``, whatever the
    samples' delays. Round trips no longer than ``max_round_trip`` of the last
    ``bound_window`` seconds, each widened by ``drift`` × its age, are intersected (the
    bound, ``bound()``); one that does not narrow it is not kept. While there is a bound,
    the offset is the middle of what the bound and the envelope (an upper limit: no
    sample arrives before it was ready) leave open. An observation outside the bound, or
    a bound the arrivals contradict (a sample that would have been ready after it
    arrived), means the device's time jumped: the axis starts afresh. Without
    observations (a device without the feature, a bound that expired) the envelope alone
    ties the axes, as before.

    The clocks drift apart by a few ppm: the window bounds what that costs (drift ×
    window). The axis starts afresh (``reset``) when the device time goes backwards (the
    device restarted) or stands still (a device that does not fill it in: each sample is
    then stamped at its arrival) and, with ``gap``, when samples that the axis counts were
    lost (a serial stream's cadence cannot tell otherwise, a sensor that fell silent): the
    old envelope would stamp the rest too early by the loss. One arrival cannot tell a loss
    from a late delivery: both bring a newest sample more than ``gap`` seconds older,
    against the arrival before, than their device times say. A late delivery (a sender
    that held its values, a buffering adapter) is followed by arrivals on time again;
    after a loss every arrival stays that much later. So a suspected gap restarts the axis
    only once the arrivals of ``confirm`` seconds after it all stayed above the old
    envelope by more than ``gap`` (meanwhile the old envelope stamps: too early by the loss
    if it was one, the safe side). Restarting at once, at a late arrival, would stamp the
    next values late by its delay. A shorter loss costs at most its duration, for at most
    one window.
    """

    def __init__(
        self,
        window: float = 1.0,
        gap: float | None = None,
        *,
        bound_window: float = 30.0,
        drift: float = DRIFT,
        max_round_trip: float = 0.02,
        confirm: float = 1.0,
    ):
        if not (window > 0 and math.isfinite(window)):
            raise ValueError(f"the clock window must be a positive number of seconds, not {window}")
        if gap is not None and not gap > 0:
            raise ValueError(f"the gap must be > 0 s, not {gap}")
        if not (bound_window > 0 and math.isfinite(bound_window)):
            raise ValueError(
                f"the bound window must be a positive number of seconds, not {bound_window}"
            )
        if not (0 <= drift < 0.01):
            raise ValueError(f"the drift is a rate (0 ≤ drift < 0.01), not {drift}")
        if not (max_round_trip > 0 and math.isfinite(max_round_trip)):
            raise ValueError(f"the longest round trip must be > 0 s, not {max_round_trip}")
        if not (confirm > 0 and math.isfinite(confirm)):
            raise ValueError(f"a gap's confirmation must take > 0 s, not {confirm}")
        self.max_round_trip = float(max_round_trip)
        self.confirm = float(confirm)
        self.window, self.gap = float(window), gap
        self.bound_window, self.drift = float(bound_window), float(drift)
        self.resets = 0  # times the axis started afresh (a gap, a device time backwards)
        self.observed = 0  # round trips given to ``observe``
        self.kept = 0  # … that narrowed the bound
        self.jumps = 0  # … or the arrivals that contradicted it (the device's time jumped)
        self.reset()

    def reset(self) -> None:
        """Forget the envelope and the bound: the next arrival starts a new axis."""
        # (arrival, offset) with offsets rising from the front: the front is the minimum
        self._envelope: deque[tuple[float, float]] = deque()
        self._last: tuple[float, float] | None = None  # (arrival, newest device time)
        self._last_stamp = -math.inf
        # a suspected gap: (its arrival, the offset above which later arrivals confirm it)
        self._suspected: tuple[float, float] | None = None
        # round trips that read the device's time: (sent, received, low, high) offsets
        self._observations: deque[tuple[float, float, float, float]] = deque(maxlen=64)

    def offset(self) -> float | None:
        """Our time minus the device's, as the envelope has it (None before any arrival)."""
        return self._envelope[0][1] if self._envelope else None

    def observe(self, sent: float, received: float, device_time: float) -> bool:
        """A round trip that read the device's time: asked at ``sent``, answered at
        ``received`` (our clock), the device's time ``device_time`` (s, on the axis of
        its samples) at some moment between. True when it narrowed the bound (kept)."""
        if not all(math.isfinite(t) for t in (sent, received, device_time)):
            raise ValueError("a round trip needs finite times")
        if received < sent:
            raise ValueError(f"a round trip answered ({received}) before it was sent ({sent})")
        self.observed += 1
        if received - sent > self.max_round_trip:
            return False  # too long to say much: a busy machine or network
        low, high = sent - device_time, received - device_time
        self._expire(received)
        bound = self.bound(received)
        upper = self._upper()
        if (bound is not None and (high < bound[0] or low > bound[1])) or low > upper:
            self._jumped()  # the device's time is not where the bound or arrivals say
            bound = None
        if bound is not None and low <= bound[0] and high >= bound[1]:
            return False  # it does not narrow what is known
        self._observations.append((sent, received, low, high))
        self.kept += 1
        return True

    def bound(self, at: float) -> tuple[float, float] | None:
        """The interval the offset (our time − the device's) lies in at ``at``, by the
        round trips of the last ``bound_window`` seconds (None without one)."""
        low, high = -math.inf, math.inf
        for sent, received, lo, hi in self._observations:
            if received < at - self.bound_window:
                continue
            widen = self.drift * max(abs(at - sent), abs(at - received))
            low, high = max(low, lo - widen), min(high, hi + widen)
        if low > high:  # drift beyond ``drift``: the newest alone
            sent, received, lo, hi = self._observations[-1]
            widen = self.drift * max(abs(at - sent), abs(at - received))
            low, high = lo - widen, hi + widen
        return None if low == -math.inf else (low, high)

    def _upper(self) -> float:
        """The most the offset can be by the arrivals of the window (none arrives before
        it was ready), allowing for the drift over the window."""
        if not self._envelope:
            return math.inf
        return self._envelope[0][1] + self.drift * self.window

    def _expire(self, now: float) -> None:
        while self._observations and self._observations[0][1] < now - self.bound_window:
            self._observations.popleft()

    def _jumped(self) -> None:
        self.jumps += 1
        self._restart()

    def stamp(self, device_times: np.ndarray, arrival: float) -> np.ndarray:
        times = np.asarray(device_times, dtype=float)
        if not len(times):
            return times.copy()
        newest = float(times[-1])
        if not (math.isfinite(newest) and math.isfinite(arrival)):
            raise ValueError("a sample clock needs finite device and arrival times")
        offset = arrival - newest
        if self._last is not None and newest <= self._last[1]:
            self._restart()  # the device's time went backwards (it restarted) or stands still
        elif self._suspected is None and self._envelope and self._lost(newest, arrival):
            self._suspected = (arrival, self._envelope[0][1] + float(self.gap or 0.0))
        self._last = (arrival, newest)
        self._confirm_gap(arrival, offset)
        envelope = self._envelope
        while envelope and envelope[-1][1] >= offset:
            envelope.pop()
        envelope.append((arrival, offset))
        while envelope[0][0] < arrival - self.window:
            envelope.popleft()
        self._expire(arrival)
        bound = self.bound(arrival) if self._observations else None
        if bound is not None and bound[0] > self._upper():
            # samples ready after they arrived, by the bound: the device's time jumped
            self._jumped()
            self._last = (arrival, newest)
            self._envelope.append((arrival, offset))
            bound = None
        tie = envelope_tie = self._envelope[0][1]
        if bound is not None:  # the middle of what the bound and the arrivals leave open
            tie = (bound[0] + max(bound[0], min(bound[1], envelope_tie))) / 2
        stamps = np.minimum(times + tie, arrival)
        stamps = np.maximum.accumulate(np.maximum(stamps, self._last_stamp))
        self._last_stamp = float(stamps[-1])
        return stamps

    def _lost(self, newest: float, arrival: float) -> bool:
        """More time since the last arrival than between their newest samples, by more
        than the gap: samples lost, or this read delivered late."""
        if self._last is None:
            return False
        last_arrival, last_newest = self._last
        lost = (arrival - last_arrival) - (newest - last_newest)
        return self.gap is not None and lost > self.gap

    def _confirm_gap(self, arrival: float, offset: float) -> None:
        """A suspected gap is forgotten at an arrival back near the old envelope (it was a
        late delivery), and confirmed once the arrivals of ``confirm`` seconds all stayed
        above it (samples were lost): the envelope then keeps only the arrivals since."""
        if self._suspected is None:
            return
        since, above = self._suspected
        if offset <= above:
            self._suspected = None
        elif arrival - since >= self.confirm:
            self._suspected = None
            self.resets += 1
            while self._envelope and self._envelope[0][0] < since:
                self._envelope.popleft()

    def _restart(self) -> None:
        self.resets += 1
        last_stamp = self._last_stamp
        self.reset()
        self._last_stamp = last_stamp  # stamps still never go backwards


Subscriber = Callable[["Sample | Batch"], object]  # gets Samples, and Batches if it asked


@dataclass
class SensorCounters:
    samples: int = 0
    missing: int = 0  # samples carrying a device error code
    framing_errors: int = 0
    reconnects: int = 0
    lost: int = 0  # frames the device counted but we never got
    last_error: str = ""
    errors: dict[str, int] = field(default_factory=dict)  # device error reason → count
    failures: dict[str, int] = field(
        default_factory=dict
    )  # exception kind that ended a connection → count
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


def cancel_if_asked() -> None:
    """End the task if it was cancelled although no CancelledError reached us: Python
    3.11's ``asyncio.wait_for`` can turn a cancel into the operation's own result or error
    when both happen at once, and a driver that went on reconnecting would hang a stop."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


class SensorDriver:
    kind = "sensor"

    def __init__(
        self,
        name: str,
        rate: float,
        *,
        stale_after_periods: float = 20.0,
        backoff: tuple[float, float] = (0.2, 5.0),
    ):
        if rate <= 0:
            raise ValueError(f"sensor {name!r}: the expected rate must be > 0 Hz")
        self.name, self.rate = name, rate
        # a stream is stale after this many periods without a sample, but never sooner than
        # 0.1 s: a busy machine delays reads by tens of milliseconds without anything wrong
        self.stale_after = max(stale_after_periods / rate, 0.1)
        self.backoff = backoff
        self._health = Health.CONNECTING
        self._reason = ""  # why health is not STREAMING ("" while it is)
        self.counters = SensorCounters()
        self.last_sample: Sample | None = None
        self._subscribers: list[tuple[Subscriber, bool]] = []  # (callback, wants batches)
        self._last_time = -float("inf")
        self._logged: set[str] = set()  # kinds of failure already logged once
        # a device's time axis on ours (drivers with a device timestamp or a cadence): the
        # envelope holds a second, or 50 samples of a slow device
        self.clock = SampleClock(window=max(1.0, 50 / rate))

    @property
    def health(self) -> Health:
        """STALE is read off the clock when asked (a streaming sensor silent for longer than
        ``stale_after``): no timer wakes the loop for it."""
        if self._health == Health.STREAMING and self._silent() > self.stale_after:
            return Health.STALE
        return self._health

    @health.setter
    def health(self, value: Health) -> None:
        self._health = Health(value)

    @property
    def health_reason(self) -> str:
        """Why health is not STREAMING ("" while it is)."""
        if self.health == Health.STALE:
            return f"no sample for {self._silent():.2f} s"
        return self._reason

    @health_reason.setter
    def health_reason(self, text: str) -> None:
        self._reason = text

    def _silent(self) -> float:
        return time.monotonic() - self._last_time

    def subscribe(self, callback: Subscriber, *, batches: bool = False) -> None:
        """``callback(Sample)`` for every value; with ``batches``, ``callback(Batch)`` for
        what ``publish_batch`` sends (and ``callback(Sample)`` for the rest)."""
        self._subscribers.append((callback, batches))

    def pace(self, working: bool) -> None:
        """The daemon's hint: ``working`` while a job runs (its data is wanted at once),
        not while the cell waits (a driver may then read less often, costing less). Stale
        detection does not change. This base class reads as it always does."""

    def publish(self, sample: Sample) -> None:
        self.counters.samples += 1
        if sample.error is not None:
            self._count_error(sample.error)
        self._arrived(sample)
        for callback, _ in self._subscribers:
            self._deliver(callback, sample)

    def publish_batch(self, batch: Batch) -> None:
        if not len(batch):
            return
        self.counters.samples += len(batch)
        for why, at in batch.errors.items():
            self._count_error(why, len(at))
        last = len(batch) - 1
        reason = batch.reason_at(last)
        self._arrived(
            Sample(batch.sensor, float(batch.received[last]), float(batch.values[last]), reason)
        )
        samples = None
        for callback, batches in self._subscribers:
            if batches:
                self._deliver(callback, batch)
                continue
            samples = samples if samples is not None else batch.samples()
            for sample in samples:
                self._deliver(callback, sample)

    def _count_error(self, reason: str, count: int = 1) -> None:
        self.counters.missing += count
        self.counters.errors[reason] = self.counters.errors.get(reason, 0) + count

    def _arrived(self, sample: Sample) -> None:
        self.last_sample = sample
        self._last_time = time.monotonic()
        self._health, self._reason = Health.STREAMING, ""

    def _deliver(self, callback: Subscriber, data: Sample | Batch) -> None:
        try:
            callback(data)
        except Exception as exc:
            self.counters.subscriber_errors += 1
            self._log_once(f"subscriber {type(exc).__name__}", exc, "a subscriber failed")

    async def run(self) -> None:
        """Connect, stream, and on any failure reconnect with growing pauses, until
        cancelled."""
        pause = self.backoff[0]
        while True:
            if self._health != Health.FAILED:  # FAILED stays until a sample arrives
                self._health = Health.CONNECTING
            samples = self.counters.samples
            self.clock.reset()  # a reconnected device may have restarted its time
            try:
                await self._connect()
                await self._stream()
                raise DriverError(f"sensor {self.name}: the stream ended")
            except Exception as exc:
                self._failed(exc)
            finally:
                await self._disconnect_quietly()
            cancel_if_asked()
            if self.counters.samples > samples:  # it streamed: retry soon
                pause = self.backoff[0]
            self.counters.reconnects += 1
            await asyncio.sleep(pause)
            pause = min(pause * 2, self.backoff[1])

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
        text = describe(exc)
        if not text.startswith(f"sensor {self.name}"):
            text = f"sensor {self.name}: {text}"
        log.warning(
            "%s: %s (further %s are counted, not logged)",
            event,
            text,
            kind,
            exc_info=None if isinstance(exc, _EXPECTED) else exc,
        )

    async def _connect(self) -> None:
        raise NotImplementedError

    async def _stream(self) -> None:
        raise NotImplementedError

    async def _disconnect(self) -> None:
        pass


def bytes_waiting(fd: int) -> int:
    """Bytes waiting to be read on a tty, pipe or socket (0 when the descriptor cannot say):
    a driver whose read waits for its tick counts what came meanwhile as heard."""
    try:
        return int(struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0])
    except OSError:
        return 0


def next_tick(now: float, period: float) -> float:
    """The first multiple of ``period`` after ``now`` (on the loop's clock): what reads or
    looks at one period do at the same instants, in one wake-up of the loop. At a tick (to
    rounding: a millionth of the period) it is the one after."""
    tick = (math.floor(now / period) + 1.0) * period
    return tick + period if tick - now < 1e-6 * period else tick


class TickPause:
    """A wait until the next tick of a period on the loop's clock (``next_tick``) that
    ``end`` cuts short: idle reads and looks at one period share the loop's wake-ups, and
    whoever needs them sooner (a job starting, the robot's request) ends the wait."""

    def __init__(self) -> None:
        self._future: asyncio.Future[None] | None = None

    @property
    def waiting(self) -> bool:
        return self._future is not None

    def end(self) -> None:
        """The wait, if one runs, ends now."""
        if self._future is not None and not self._future.done():
            self._future.set_result(None)

    async def until_tick(self, period: float) -> None:
        loop = asyncio.get_running_loop()
        self._future = future = loop.create_future()
        tick = loop.call_at(next_tick(loop.time(), period), self.end)
        try:
            await future
        finally:
            tick.cancel()
            self._future = None


def driver_class(kind: str) -> type[SensorDriver]:
    """The driver for a YAML ``kind``, imported on first use."""
    try:
        module, _, name = REGISTRY[kind].partition(":")
    except KeyError:
        raise KeyError(
            f"unknown sensor kind {kind!r}; known: {', '.join(sorted(REGISTRY))}"
        ) from None
    found: type[SensorDriver] = getattr(importlib.import_module(module), name)
    return found
