"""What every job shares: how it fails, and the checks it makes while it waits."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from vsd.config import CellConfig

POLL = 0.004  # s between looks at the link and the signals while a job waits


class JobFailedError(RuntimeError):
    """A job ended without its result. ``event`` is the state machine's event for it;
    ``job`` the job's name when the state does not tell it, ``figures`` what it found."""

    def __init__(
        self,
        event: str,
        reason: str,
        *,
        job: str | None = None,
        figures: dict[str, Any] | None = None,
    ):
        self.event, self.reason = event, reason
        self.job, self.figures = job, dict(figures or {})
        super().__init__(reason)


def control_signals(sensor_values: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Control signals (thesis 3.3) from sensor signal values: rows of s times C. A
    control signal is missing (NaN) only where a signal it is made of is missing: a plain
    product would spread one sensor's NaN into every control signal (NaN · 0 is NaN)."""
    values = np.asarray(sensor_values, float)
    missing = ~np.isfinite(values)
    out = np.where(missing, 0.0, values) @ C
    spoiled = missing.astype(float) @ (np.asarray(C) != 0).astype(float) > 0
    return np.where(spoiled, np.nan, out)


class Ticking(Protocol):
    """What waits a little and checks (a ``Watch``, or the control job's ``Looks``)."""

    async def tick(self, seconds: float = ...) -> None: ...


class Watch:
    """The checks between two waits: the link is up, the job has time left. A link silent
    for longer than ``grace`` (the cell's ``control.link_timeout``) ends the job: nothing
    more is sent, and the endpoint holds still on its own meanwhile (no fresh target: no
    motion)."""

    def __init__(self, robot: Any, timeout: float, what: str, grace: float = 0.1):
        self.robot, self.what, self.grace = robot, what, grace
        self.deadline = time.monotonic() + timeout
        self.timeout = timeout

    def check(self) -> None:
        silent = self.robot.silent_for()
        if silent > self.grace:
            # a supervised link says why it is down (its process died), else the silence
            why = getattr(self.robot, "down_reason", "")
            raise JobFailedError(
                "link_lost",
                f"{self.what}: {why}"
                if why
                else f"{self.what}: the robot link was lost ({silent * 1e3:.0f} ms silent)",
            )
        if time.monotonic() > self.deadline:
            raise JobFailedError("timeout", f"{self.what}: not done within {self.timeout:g} s")

    async def tick(self, seconds: float = POLL) -> None:
        self.robot.hold()
        await asyncio.sleep(seconds)
        self.check()


MIN_VALUES = 2  # fresh values per signal before a measurement uses it
# s a healthy driver's values may come after they are due on a loaded machine: frames and
# reads arrive late and in bursts (camera frames up to 0.08 s late at load 4, bursts 0.4 s
# apart at load 15 on 2 cores); longer only delays the verdict on a sensor that is silent
LATE_MARGIN = 0.5


def sample_rate(config: CellConfig, signal: str) -> float:
    """The sample rate of the sensor behind a hub signal (NaN: not configured)."""
    spec = config.signals.get(signal)
    sensor = config.sensors.get(spec.sensor) if spec is not None else None
    rate = getattr(sensor, "rate", None)
    return float(rate) if rate else float("nan")


@dataclass(frozen=True)
class FreshWait:
    """What a measurement of a standing robot waits for, per hub signal: ``needed`` values
    taken after its start, for at most ``seconds`` from the start."""

    needed: np.ndarray
    seconds: np.ndarray

    @classmethod
    def of(cls, config: CellConfig, names: Sequence[str]) -> FreshWait:
        """From each signal's sensor rate and configured delay. One constant cannot fit
        both a 750 Hz laser and a 10 Hz camera: the camera's second fresh frame is taken up
        to two periods after the start and comes in its delay after that (0.22 s at 10 Hz,
        delay 0.02 s), more on a loaded machine (``LATE_MARGIN``). A software-triggered
        camera exposes one frame when the measurement asks for it: one value is due, after
        its delay. A signal without a known rate waits its delay and the margin."""
        needed, seconds = [], []
        for name in names:
            spec = config.signals.get(name)
            sensor = config.sensors.get(spec.sensor) if spec is not None else None
            delay = float(getattr(spec, "delay", 0.0))
            rate = float(getattr(sensor, "rate", None) or "nan")  # as ``sample_rate``
            if getattr(sensor, "trigger", None) == "software":
                needed.append(1)
                seconds.append(delay + LATE_MARGIN)
                continue
            period = 1.0 / rate if np.isfinite(rate) else 0.0
            needed.append(MIN_VALUES)
            seconds.append(MIN_VALUES * period + delay + LATE_MARGIN)
        return cls(np.array(needed, int), np.array(seconds, float))


async def values_after(
    hub: Any,
    tick: Callable[[], Awaitable[None]],
    after: float,
    needed: np.ndarray,
    seconds: np.ndarray,
) -> np.ndarray:
    """Wait until every signal has ``needed`` values taken after ``after``, or its
    ``seconds`` from ``after`` have passed; each signal's count then. ``tick()`` waits a
    little (and does the caller's checks)."""
    late_looks = 0
    while True:
        await tick()
        counts = np.asarray(hub.since(after))
        waiting = counts < needed
        if not waiting.any():
            return counts
        if time.monotonic() - after > float(seconds[waiting].max()):
            # look twice more after the deadline: after a stall of this loop the drivers'
            # samples are still queued, not missing
            late_looks += 1
            if late_looks > 2:
                return counts


async def fresh_values(
    hub: Any, tick: Callable[[], Awaitable[None]], wait: FreshWait
) -> tuple[np.ndarray, np.ndarray]:
    """(sensor signal values, counts) from values taken from now on (the robot stands
    still): each signal's mean over its fresh valid values (NaN: none), and how many values
    it brought (0: the signal was silent for its whole wait)."""
    start = time.monotonic()
    counts = await values_after(hub, tick, start, wait.needed, wait.seconds)
    return hub.mean_since(start), counts


async def fresh_control_signals(
    hub: Any, C: np.ndarray, tick: Callable[[], Awaitable[None]], wait: FreshWait
) -> np.ndarray:
    """Control signals from values taken from now on (the robot stands still): each sensor
    signal's mean over its fresh values, NaN for one that delivered none in time (failed)."""
    sensor, _ = await fresh_values(hub, tick, wait)
    return control_signals(sensor, C)


async def stand_for(tick: Callable[[], Awaitable[None]], seconds: float) -> None:
    """Look (``tick()``) for ``seconds``: a robot that says it stands (stop and go asks
    only then) has stood for that long before its data count as a standing robot's."""
    until = time.monotonic() + seconds
    while time.monotonic() < until:
        await tick()


async def settle(
    robot: Any, watch: Ticking, still_for: float, on_tick: Callable[[], None] | None = None
) -> None:
    """Until the robot has been told the whole target and its pose has not changed for
    ``still_for`` seconds; ``on_tick()`` runs at every look (training records meanwhile)."""
    still_since, last = None, None
    while True:
        await watch.tick()
        if on_tick is not None:
            on_tick()
        _, pose, _ = robot.pose()
        moving = last is None or np.abs(pose - last).max() > 1e-5
        last = pose
        if moving or not robot.told_all():
            still_since = None
        elif still_since is None:
            still_since = time.monotonic()
        elif time.monotonic() - still_since >= still_for:
            return
