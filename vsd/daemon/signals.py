"""Sensor samples in, sensor signals out: every configured signal evaluated as its sensor's
samples arrive, kept with its own timestamps in a ring, so the daemon can ask for the
newest value of every signal (control) or for every signal at a robot sample's instant
(training: interpolated on each signal's own time axis, shifted by its sample delay).

A signal's time is when its raw data was taken: the receive time minus the configured
sample delay of the signal (what the hysteresis analysis measures, thesis 6.3.3).

Distance sensors publish batches (``drivers.sensor.Batch``, hundreds of values a second):
their signals are evaluated and stored a batch at a time with array operations; profiles
and images one sample at a time. While the cell waits for a job (``pace(False)``) a
profile or image sensor's samples are evaluated at most every ``IDLE_PERIOD`` seconds:
an edge search costs a tenth of a millisecond, a stripe sensor sends a hundred profiles a
second, and nothing but the status and the health look at the signals then.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from drivers.sensor import Batch, Sample
from vsd.config import SignalConfig
from vsd.daemon.triggers import software_triggered
from vsd.evaluation.distance import median_distances
from vsd.evaluation.profile import Evaluation
from vsd.evaluation.registry import DISTANCE_EVALUATIONS, evaluator

CAPACITY = 1 << 15  # samples kept per signal: 20 s at 1.5 kHz
# s: a ring's tail reaches this far before the window asked for (time stamps of a burst
# are back-dated at the sensor's rate: not strictly in order across bursts)
TAIL_MARGIN = 0.5
IDLE_PERIOD = 0.05  # s between a profile or image sensor's evaluated samples while idle


@dataclass
class SignalCounters:
    values: int = 0
    missing: int = 0  # evaluations without a value (device error code, no edge found …)
    last_problem: str = ""


class SignalRing:
    """One signal's recent values and their times, oldest overwritten first."""

    def __init__(self, name: str, capacity: int = CAPACITY):
        self.name = name
        self.times = np.full(capacity, np.nan)
        self.values = np.full(capacity, np.nan)
        self.count = 0
        self.counters = SignalCounters()

    def add(self, time: float, value: float) -> None:
        slot = self.count % len(self.times)
        self.times[slot], self.values[slot] = time, value
        self.count += 1
        self.counters.values += 1

    def extend(self, times: np.ndarray, values: np.ndarray) -> None:
        """Many values at once, oldest first (what ``add`` does for each, in two slices)."""
        n, capacity = len(values), len(self.times)
        self.counters.values += n
        if n > capacity:  # only the newest fit
            self.count += n - capacity
            times, values, n = times[-capacity:], values[-capacity:], capacity
        start = self.count % capacity
        first = min(n, capacity - start)
        self.times[start : start + first], self.values[start : start + first] = (
            times[:first],
            values[:first],
        )
        self.times[: n - first], self.values[: n - first] = times[first:], values[first:]
        self.count += n

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        n, capacity = self.count, len(self.times)
        if n <= capacity:
            return self.times[:n], self.values[:n]
        start = n % capacity
        order = np.r_[start:capacity, 0:start]
        return self.times[order], self.values[order]

    def tail(self, start: float) -> tuple[np.ndarray, np.ndarray]:
        """The newest values, oldest first, back to the first one at or before ``start``
        minus ``TAIL_MARGIN`` (all kept when there is none): what a window from ``start``
        needs, read without ordering the whole ring (the async loop asks at every look)."""
        n, capacity = self.count, len(self.times)
        kept = min(n, capacity)
        k = min(64, kept)
        while True:
            slots = np.arange(n - k, n) % capacity
            times = self.times[slots]
            if k == kept or times[0] <= start - TAIL_MARGIN:
                return times, self.values[slots]
            k = min(4 * k, kept)

    def latest(self) -> tuple[float, float]:
        """(time, value) of the newest valid value; (−inf, NaN) when there is none."""
        n, capacity = self.count, len(self.times)
        for k in range(min(n, 64)):  # a few missing values in a row are common
            slot = (n - 1 - k) % capacity
            if np.isfinite(self.values[slot]):
                return float(self.times[slot]), float(self.values[slot])
        return -np.inf, np.nan


class SignalHub:
    """The configured signals (``config.signals``) fed by the sensor drivers."""

    def __init__(
        self,
        signals: Mapping[str, SignalConfig],
        delays: Mapping[str, float] | None = None,
        capacity: int = CAPACITY,
    ):
        self.names = list(signals)
        self.rings = {name: SignalRing(name, capacity) for name in self.names}
        self.delays = {name: float((delays or {}).get(name, 0.0)) for name in self.names}
        self._by_sensor: dict[str, list[tuple[str, Callable[..., Evaluation], bool]]] = {}
        self.triggered: list[Any] = []  # drivers with trigger: software
        self._windows: dict[str, int] = {}  # distance signal → its median window
        self._recent: dict[str, np.ndarray] = {}  # distance sensor → its last raw values
        self._keep: dict[str, int] = {}  # distance sensor → how many of them to keep
        self._period = 0.0  # s between evaluated profiles and images (0: every one)
        self._evaluated: dict[str, float] = {}  # such a sensor → its last evaluated sample
        for name, spec in signals.items():
            evaluate = evaluator(spec.evaluation, **spec.params)
            is_distance = spec.evaluation in DISTANCE_EVALUATIONS
            if is_distance:
                self._windows[name] = max(1, int(spec.params.get("window", 1)))
                keep = max(self._keep.get(spec.sensor, 0), self._windows[name] - 1)
                self._keep[spec.sensor] = keep
                self._recent[spec.sensor] = np.empty(0)
            self._by_sensor.setdefault(spec.sensor, []).append((name, evaluate, is_distance))

    def attach(self, driver: Any) -> None:
        driver.subscribe(self.on_data, batches=True)
        if software_triggered(driver):  # measurements trigger its frames (vsd.daemon.triggers)
            self.triggered = [d for d in self.triggered if d.name != driver.name] + [driver]

    def pace(self, working: bool) -> None:
        """Every profile and image evaluated while a job runs (``working``, the default);
        one per ``IDLE_PERIOD`` while the cell waits (distance batches always in full:
        vectorised, they cost little)."""
        self._period = 0.0 if working else IDLE_PERIOD

    def on_data(self, data: Sample | Batch) -> None:
        if isinstance(data, Batch):
            self.on_batch(data)
        else:
            self.on_sample(data)

    def on_batch(self, batch: Batch) -> None:
        """A distance sensor's values at once: each distance signal evaluated with array
        operations (any other signal of that sensor value by value)."""
        signals = self._by_sensor.get(batch.sensor)
        if not signals or not len(batch):
            return
        raw = np.asarray(batch.values, float)
        received = np.asarray(batch.received, float)
        previous = self._recent.get(batch.sensor, np.empty(0))
        # the usual batch has no missing value: raw·raw is finite only then (a NaN or an
        # infinity makes it NaN or infinite; so do values beyond 1e154, looked at singly)
        complete = raw.ndim == 1 and math.isfinite(float(raw @ raw))
        for name, evaluate, is_distance in signals:
            if not is_distance:
                for sample in batch.samples():
                    self._evaluate(name, evaluate, sample)
                continue
            window = self._windows[name]
            if window == 1 and complete:  # each value is its own median
                values, missing = raw, 0
            else:
                values = median_distances(previous, raw, window)
                missing = int(np.count_nonzero(~np.isfinite(values)))
            ring = self.rings[name]
            if missing:
                ring.counters.missing += missing
                ring.counters.last_problem = (
                    batch.last_reason() or f"no valid value among the last {window}"
                )
            delay = self.delays[name]
            ring.extend(received - delay if delay else received, values)
        keep = self._keep.get(batch.sensor, 0)
        if keep:
            self._recent[batch.sensor] = np.concatenate([previous, raw])[-keep:]

    def on_sample(self, sample: Sample) -> None:
        if sample.sensor in self._recent:  # a distance sensor: one value is a batch of one
            error = sample.error
            try:
                value = float(sample.value) if error is None else np.nan  # type: ignore[arg-type]
            except (TypeError, ValueError):  # not a distance at all: a missing value
                value, error = np.nan, f"not a distance: {type(sample.value).__name__}"
            errors = {error: np.array([0])} if error is not None else {}
            times, values = np.array([sample.received]), np.array([value])
            self.on_batch(Batch(sample.sensor, times, values, errors))
            return
        if self._period:  # idle: one sample per period is evaluated
            last = self._evaluated.get(sample.sensor, -math.inf)
            if 0.0 <= sample.received - last < self._period * (1 - 1e-9):  # rounding: due
                return
            self._evaluated[sample.sensor] = sample.received
        for name, evaluate, _ in self._by_sensor.get(sample.sensor, ()):
            self._evaluate(name, evaluate, sample)

    def _evaluate(self, name: str, evaluate: Callable[..., Evaluation], sample: Sample) -> None:
        ring = self.rings[name]
        if sample.error is not None:
            result = None
        else:
            try:
                result = evaluate(sample.value)
            except (ValueError, TypeError, IndexError) as exc:  # a malformed profile
                ring.counters.missing += 1
                ring.counters.last_problem = f"{type(exc).__name__}: {exc}"
                return
        value = np.nan if result is None or result.value is None else result.value
        if not np.isfinite(value):
            ring.counters.missing += 1
            ring.counters.last_problem = sample.error or getattr(result, "reason", "") or ""
        ring.add(sample.received - self.delays[name], value)

    # what the daemon asks ----------------------------------------------------------------
    def latest(self, now: float, max_age: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """The newest value of every signal, its time, and the signals with nothing newer
        than ``max_age`` seconds (stale: a failed or silent sensor)."""
        times, values, stale = np.empty(len(self.names)), np.empty(len(self.names)), []
        for k, name in enumerate(self.names):
            times[k], values[k] = self.rings[name].latest()
            if now - times[k] > max_age:
                stale.append(name)
        return values, times, stale

    def newest(self) -> np.ndarray:
        """Time of each signal's newest value, missing or not (−inf: none yet)."""
        out = np.full(len(self.names), -np.inf)
        for k, name in enumerate(self.names):
            ring = self.rings[name]
            if ring.count:
                out[k] = ring.times[(ring.count - 1) % len(ring.times)]
        return out

    def since(self, start: float) -> np.ndarray:
        """How many values each signal has received after ``start`` (time of the data)."""
        counts = np.zeros(len(self.names), int)
        for k, name in enumerate(self.names):
            times, _ = self.rings[name].tail(start)
            counts[k] = int(np.count_nonzero(times > start))
        return counts

    def first_since(self, start: float) -> np.ndarray:
        """Time of each signal's first value after ``start`` (inf: none yet)."""
        out = np.full(len(self.names), np.inf)
        for k, name in enumerate(self.names):
            times, _ = self.rings[name].tail(start)
            later = times[times > start]
            if len(later):
                out[k] = float(later.min())
        return out

    def mean_since(self, start: float) -> np.ndarray:
        """Each signal's mean over its values after ``start``: fresh values at standstill,
        averaged over sensor noise (a control step measures with this)."""
        out = np.full(len(self.names), np.nan)
        for k, name in enumerate(self.names):
            times, values = self.rings[name].tail(start)
            recent = values[(times > start) & np.isfinite(values)]
            if len(recent):
                out[k] = float(np.mean(recent))
        return out

    def at(self, instants: ArrayLike) -> np.ndarray:
        """Every signal at the given instants (rows), linearly interpolated between its own
        two neighbouring values; NaN where a neighbour is missing or the instant lies
        outside what the ring still holds."""
        instants = np.asarray(instants, float)
        out = np.full((len(instants), len(self.names)), np.nan)
        for k, name in enumerate(self.names):
            times, values = self.rings[name].ordered()
            if len(times) < 2:
                continue
            right = np.searchsorted(times, instants)
            inside = (right > 0) & (right < len(times))
            r = np.clip(right, 1, len(times) - 1)
            t0, t1, v0, v1 = times[r - 1], times[r], values[r - 1], values[r]
            span = np.where(t1 > t0, t1 - t0, np.inf)
            fraction = np.clip((instants - t0) / span, 0.0, 1.0)
            out[:, k] = np.where(inside, v0 + (v1 - v0) * fraction, np.nan)
        return out
