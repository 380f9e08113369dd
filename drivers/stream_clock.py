"""Time stamps of sensor data on our monotonic clock, from the sensor's own time: a device
time stamp (Gocator, GigE camera: :class:`DeviceClock`) or, for a sensor that streams at a
fixed rate without a clock (an optoNCDT laser: :class:`RateClock`), its sample count — tied
to our clock by the least-delayed read, as the RSI link ties the robot's IPOC to it.

A read's time is late by however long the read waited (the pty or socket, the reader's
wake-up, the event loop under load). Back-dating every batch from its read time carries
that wait into the stamps — on a busy machine tens of milliseconds, which the training then
takes for a sample delay of the sensor. The sensor itself sends at its rate: the sample
count over the rate is its clock, and the read whose values were least late fixes the
offset. The least over a sliding window follows a drifting rate; a shift that lasts (values
lost, the sensor silent for a while) starts the window afresh. Sans-IO: reads come in with
their time (tests feed a manual clock).
"""

from __future__ import annotations

from collections import deque

import numpy as np

WINDOW = 2.0  # s of reads the least-delayed one is taken from
GAP = 0.1  # s: reads this much later than the clock says …
HOLD = 0.5  # s: … for this long: values were lost (or the clock jumped), start afresh;
# shorter, it is a stall of the reader, and the backlog it reads keeps its true times


class _LeastDelay:
    """The least offset (read time − device time) over the last ``window`` seconds of reads;
    offsets ``gap`` above it for ``HOLD`` seconds start afresh (the device's clock
    restarted, values lost)."""

    def __init__(self, window: float = WINDOW, gap: float = GAP):
        self.window, self.gap = float(window), float(gap)
        self._reads: deque[tuple[float, float]] = deque()  # (read time, offset it implies)
        self._high_since: float | None = None  # reads late by more than the gap since then

    def clear(self) -> None:
        self._reads.clear()
        self._high_since = None

    def fresh(self, received: float, offset: float) -> bool:
        """Whether this read's offset says the clock must start afresh."""
        if not self._reads or offset <= min(o for _, o in self._reads) + self.gap:
            self._high_since = None
            return False
        if self._high_since is None:
            self._high_since = received
        return received - self._high_since >= HOLD

    def add(self, received: float, offset: float) -> float:
        reads = self._reads
        reads.append((received, offset))
        while reads[0][0] < received - self.window:
            reads.popleft()
        return min(o for _, o in reads)


class RateClock:
    """Stamps from the sample count of a sensor without a clock (see the module)."""

    def __init__(self, rate: float, window: float = WINDOW, gap: float = GAP):
        if not rate > 0:
            raise ValueError(f"the rate must be > 0 Hz, got {rate}")
        self.rate = float(rate)
        self._least = _LeastDelay(window, gap)
        self.restart()

    def restart(self) -> None:
        """A new stream (a reconnect): nothing known about its clock."""
        self._count = 0
        self._least.clear()
        self._last = -np.inf

    def stamps(self, received: float, count: int) -> np.ndarray:
        """The times of ``count`` values that a read at ``received`` brought, oldest first:
        never after the read, never before the previous stamps."""
        first = self._count
        self._count += count
        offset = received - (self._count - 1) / self.rate  # this read's, if it was not late
        if self._least.fresh(received, offset):
            self._least.clear()
            self._count, first = count, 0  # the clock starts at this read
            offset = received - (count - 1) / self.rate
        best = self._least.add(received, offset)
        stamps = best + np.arange(first, first + count) / self.rate
        stamps = np.minimum(np.maximum(stamps, self._last), received)
        if count:
            self._last = float(stamps[-1])
        return stamps


class DeviceClock:
    """Stamps of a sensor that sends its own time stamp (a Gocator's, a GigE camera's):
    the device's time on our clock, by the least-delayed read."""

    def __init__(self, window: float = WINDOW, gap: float = GAP):
        self._least = _LeastDelay(window, gap)
        self._last = -np.inf
        self._device = -np.inf

    def stamp(self, received: float, device_time: float) -> float:
        """The value's time: its device time on our clock; the read time itself when the
        device time is not a clock (not finite, not advancing)."""
        if not (np.isfinite(device_time) and device_time > self._device):
            return received
        self._device = device_time
        offset = received - device_time
        if self._least.fresh(received, offset):
            self._least.clear()
        best = self._least.add(received, offset)
        stamp = min(max(device_time + best, self._last), received)
        self._last = stamp
        return stamp
